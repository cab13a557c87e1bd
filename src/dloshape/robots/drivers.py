"""The arm driver protocol and the two thin hardware adapters.

The adapters are not tested against hardware here (no robot is reachable from CI); what they do is
kept to one vendor call per method, so the safety layer above them — which is tested against the
simulated arms — carries the logic.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from dloshape.errors import ConfigError, DataError, first_line

__all__ = ["ArmDriver", "RB5Driver", "URDriver"]


@runtime_checkable
class ArmDriver(Protocol):
    """One 6-joint arm commanded by joint velocities (rad/s)."""

    def joint_positions(self) -> np.ndarray:
        """(6,) measured joint angles, rad."""
        ...

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        """Move at (6,) joint velocities for ``duration`` seconds (the arm stops by itself after it)."""
        ...

    def stop(self) -> None:
        """Decelerate to rest now."""
        ...


def _require(module: str, extra: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(f"this driver needs {module}: pip install 'dloshape[{extra}]'") from None


class URDriver:
    """UR5e through ur_rtde: ``speedJ`` for velocities, ``getActualQ`` for joint angles.

    ``watchdog_hz``: the robot-side watchdog (``setWatchdog``): the controller itself stops the arm
    when our commands come less often than this, so it stops within about 1 / watchdog_hz of our
    process dying (SIGKILL, a crash), which SafeArm's in-process watchdog cannot cover. Every command
    kicks it. ``build_real_cell`` ties it to the control period: 1 / (2 period).
    """

    def __init__(self, host: str, stop_acceleration: float = 2.0, watchdog_hz: float | None = None):
        control = _require("rtde_control", "ur")
        receive = _require("rtde_receive", "ur")
        try:
            self._control = control.RTDEControlInterface(host)
            self._receive = receive.RTDEReceiveInterface(host)
            if watchdog_hz is not None:
                self._control.setWatchdog(float(watchdog_hz))
        except Exception as exc:  # the vendor's connection errors (RuntimeError, boost errors) in one line
            raise DataError(f"UR5e at {host}: cannot connect ({first_line(exc)})") from None
        self._stop_acc = stop_acceleration
        self._watchdog = watchdog_hz is not None

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self._receive.getActualQ(), dtype=float)

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        if self._watchdog:
            self._control.kickWatchdog()
        self._control.speedJ([float(v) for v in velocities], acceleration, duration)

    def stop(self) -> None:
        self._control.speedStop(self._stop_acc)


class RB5Driver:
    """RB5-850E through rbpodo: ``move_speed_j`` (deg/s) for velocities, the data channel for angles.

    ``move_speed_j``'s ``t2`` is the robot side's own timeout: the controller holds a speed for at
    most ``t2`` (here at most 0.19 s) unless a new command arrives, then stops, so the RB5 stops by
    itself within 0.19 s of our process dying.
    """

    def __init__(self, host: str, gain: float = 1.0, alpha: float = 0.5):
        rb = _require("rbpodo", "rb5")
        self._rb = rb
        try:
            self._robot = rb.Cobot(host)
            self._data = rb.CobotData(host)
        except Exception as exc:  # the vendor's connection errors in one line
            raise DataError(f"RB5 at {host}: cannot connect ({first_line(exc)})") from None
        self._rc = rb.ResponseCollector()
        self._gain, self._alpha = gain, alpha

    def joint_positions(self) -> np.ndarray:
        state = self._data.request_data()
        return np.radians(np.asarray(state.sdata.jnt_ang[:6], dtype=float))

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        # t1: time to reach the speed, t2: how long it is held if no new command arrives.
        deg = np.degrees(np.asarray(velocities, dtype=float))
        self._robot.move_speed_j(self._rc, deg, max(0.002, duration / 4), min(0.19, max(0.021, duration)),
                                 self._gain, self._alpha)
        self._rc.error().throw_if_not_empty()

    def stop(self) -> None:
        self._robot.move_speed_j(self._rc, np.zeros(6), 0.002, 0.021, self._gain, self._alpha)
        self._rc.clear()


