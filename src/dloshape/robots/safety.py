"""The safety layer around one arm driver: velocity bound, joint-limit margin, watchdog, stop on error."""

from __future__ import annotations

import contextlib
import math
import numbers
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dloshape.errors import ConfigError, DloShapeError
from dloshape.robots.drivers import ArmDriver

__all__ = ["SafeArm", "SafetyConfig", "SafetyStop"]


class SafetyStop(DloShapeError):
    """The safety layer stopped the arm (a bad command or a driver error); the arm is at rest."""


@dataclass(frozen=True)
class SafetyConfig:
    """Attributes:
        max_speed: Largest joint velocity passed on, rad/s (the controller's epsilon or less).
        limit_margin: Joints closer than this to a limit may only move away from it, rad.
        watchdog_timeout: Seconds without a command after which the arm is stopped.
        acceleration: Joint acceleration for velocity commands, rad/s^2.
        command_duration: How long each velocity command holds on the robot, s (one control period).
    """

    max_speed: float = 0.3
    limit_margin: float = 0.1
    watchdog_timeout: float = 0.5
    acceleration: float = 2.0
    command_duration: float = 0.2

    def __post_init__(self) -> None:
        for name in ("max_speed", "limit_margin", "watchdog_timeout", "acceleration", "command_duration"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {value!r}")
        if not 0 < self.max_speed <= np.pi:
            raise ConfigError(f"max_speed must be in (0, pi] rad/s, got {self.max_speed}")
        if self.limit_margin < 0 or self.watchdog_timeout <= 0 or self.acceleration <= 0 or self.command_duration <= 0:
            raise ConfigError("limit_margin must be >= 0; watchdog_timeout, acceleration, command_duration > 0")


class SafeArm:
    """An :class:`ArmDriver` that only ever receives safe commands.

    Args:
        driver: The arm.
        joint_range: (6, 2) joint limits, rad.
        config: Safety settings.
        name: For messages.
        clock: The watchdog's clock, seconds (``time.monotonic``; tests drive their own).
    """

    def __init__(self, driver: ArmDriver, joint_range: np.ndarray, config: SafetyConfig | None = None,
                 name: str = "arm", clock: Callable[[], float] = time.monotonic):
        self.driver = driver
        self.range = np.asarray(joint_range, dtype=float).reshape(6, 2)
        self.config = config or SafetyConfig()
        self.name = name
        self.watchdog_trips = 0
        self.last_clipped = False
        self._clock = clock
        self._last_command = clock()
        self._moving = False
        self._stops = 0  # counts stops, so that a command in flight learns that one came
        self._lock = threading.Lock()  # one driver command at a time (stops do not take it)
        self._trip = threading.Lock()  # one watchdog decision at a time
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._watch, name=f"{name}-watchdog", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------------------------------
    def command(self, velocities: np.ndarray) -> np.ndarray:
        """Send (6,) joint velocities after the safety checks; returns what was sent.

        Raises:
            SafetyStop: A non-finite or wrong-shaped command, or a driver error (the arm is stopped first).
        """
        cfg = self.config
        qd = np.asarray(velocities, dtype=float)
        if qd.shape != (6,) or not np.isfinite(qd).all():
            self.stop()
            raise SafetyStop(f"{self.name}: refused command {qd!r} (need 6 finite joint velocities); arm stopped")
        try:
            q = np.asarray(self.driver.joint_positions(), dtype=float)
            if q.shape != (6,) or not np.isfinite(q).all():
                raise SafetyStop(f"{self.name}: joint reading {q!r} is not 6 finite angles (a sensor or driver "
                                 "fault); arm stopped")
            safe = np.clip(qd, -cfg.max_speed, cfg.max_speed)
            low = q <= self.range[:, 0] + cfg.limit_margin
            high = q >= self.range[:, 1] - cfg.limit_margin
            safe = np.where((low & (safe < 0)) | (high & (safe > 0)), 0.0, safe)
            self.last_clipped = bool(np.any(safe != qd))
            with self._lock:
                stops = self._stops
                self._moving = self._moving or bool(np.any(safe != 0))  # the watchdog guards a hung call too
                self.driver.speed_joints(safe, cfg.acceleration, cfg.command_duration)
                if self._stops != stops:  # the watchdog (or another thread) stopped the arm meanwhile
                    raise SafetyStop(f"{self.name}: stopped while a command was in flight; arm stopped")
                self._last_command = self._clock()
                self._moving = bool(np.any(safe != 0))
        except SafetyStop:
            self.stop()
            raise
        except Exception as exc:
            self.stop()
            raise SafetyStop(f"{self.name}: driver error ({exc}); arm stopped") from exc
        return safe

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.driver.joint_positions(), dtype=float)

    def stop(self) -> None:
        """Stop the arm now. Never waits for a command in flight: a driver call that hangs holds the
        command lock, and the stop goes past it (drivers take ``stop`` from any thread, on its own
        connection where the vendor needs one)."""
        self._moving = False
        self._stops += 1
        with contextlib.suppress(Exception):  # stopping must never raise on top of what made us stop
            self.driver.stop()

    def close(self) -> None:
        """Stop the arm and the watchdog."""
        self.stop()
        self._closed.set()
        self._thread.join(timeout=1.0)

    def __enter__(self) -> SafeArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------------------------
    def check_watchdog(self) -> bool:
        """One watchdog check (its thread runs one every ``watchdog_timeout / 4``): stop the arm if it
        has moved without a new command for longer than ``watchdog_timeout``. Returns whether it did."""
        # Not the command lock: a hung driver call holds it, and that is exactly when the watchdog must act.
        with self._trip:
            if not (self._moving and self._clock() - self._last_command > self.config.watchdog_timeout):
                return False
            self.watchdog_trips += 1
            self.stop()
        return True

    def _watch(self) -> None:
        period = self.config.watchdog_timeout / 4
        while not self._closed.wait(period):
            self.check_watchdog()
