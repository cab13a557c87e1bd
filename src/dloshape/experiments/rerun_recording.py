"""Rerun recordings of trials and dataset episodes (optional extra ``dloshape[rerun]``: ``rerun-sdk``).

Entities, in Rerun's conventions (metres, the world frame with z up, a ``time`` timeline in seconds
and a ``step`` timeline of control steps):

- ``world/cable/nodes`` (Points3D) and ``world/cable/line`` (LineStrips3D): the N nodes, left to right.
- ``world/target/nodes`` and ``world/target/line``: the target shape (static), when there is one.
- ``world/grippers`` (Points3D, labelled ``left`` and ``right``): the gripper points.
- ``error/rmse_m`` (Scalars): RMSE(X_d, X_k), metres, with ``error/tolerance_m`` (static).
- ``commands`` (Scalars, 12 series ``left/<joint>`` then ``right/<joint>``): joint velocities, rad/s.
- ``events`` (TextLog): the success, the failure, and the flags of a clipped command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dloshape.core import JOINTS_PER_ARM, Status
from dloshape.errors import ConfigError

__all__ = ["RRD_SUFFIX", "RerunRecorder", "check_rerun", "check_rrd_path"]

RRD_SUFFIX = ".rrd"
_CABLE_COLOR = (230, 120, 30)
_TARGET_COLOR = (60, 160, 240)


def check_rrd_path(path: str | Path) -> Path:
    """``path`` as a Path if it names a Rerun recording (``.rrd``); checked before a long run."""
    path = Path(path)
    if path.suffix.lower() != RRD_SUFFIX:
        raise ConfigError(f"a Rerun recording's name ends in .rrd, got {path.name!r}")
    return path


def check_rerun(path: str | Path | None) -> None:
    """Refuse, before a long run, a recording that cannot be made: a name not ending in .rrd, or no rerun-sdk."""
    if path is not None:
        check_rrd_path(path)
    _rerun()


def _rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError("Rerun recordings need rerun-sdk: pip install 'dloshape[rerun]'") from None
    return rr


class RerunRecorder:
    """Logs a trial or an episode, frame by frame, to an ``.rrd`` file and/or a spawned viewer.

    The file is written under a ``.partial`` name and takes its own name on ``close()``.

    Args:
        name: The recording's name (shown by the viewer).
        path: The ``.rrd`` file to write (``None``: none).
        spawn: Also open the live viewer (where a display exists).
        joint_names: The 12 command series' names (default ``left/j1`` .. ``right/j6``).
    """

    def __init__(self, name: str, path: str | Path | None = None, spawn: bool = False,
                 joint_names: list[str] | None = None):
        if path is None and not spawn:
            raise ConfigError("a Rerun recording needs a file (.rrd) or the live viewer")
        rr = _rerun()
        self._rr = rr
        self.path = None if path is None else check_rrd_path(path)
        self.rec = rr.RecordingStream(application_id="dloshape", recording_id=name)
        sinks = []
        self._partial = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._partial = self.path.with_name(self.path.stem + ".partial" + RRD_SUFFIX)
            sinks.append(rr.FileSink(str(self._partial)))
        if spawn:
            rr.spawn(connect=False)  # the viewer listens on Rerun's default address
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks)
        self.rec.send_recording_name(name)
        names = joint_names or [f"{arm}/j{i + 1}" for arm in ("left", "right") for i in range(JOINTS_PER_ARM)]
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("commands", rr.SeriesLines(names=names), static=True)
        self._last_failure: str | None = None

    def target(self, positions: np.ndarray, tolerance: float | None = None) -> None:
        """Log the (N, 3) target shape (static) and the tolerance e, metres."""
        rr = self._rr
        self.rec.log("world/target/nodes", rr.Points3D(positions, radii=0.006, colors=_TARGET_COLOR), static=True)
        self.rec.log("world/target/line", rr.LineStrips3D([positions], colors=_TARGET_COLOR), static=True)
        if tolerance is not None:
            self.rec.log("error/tolerance_m", rr.Scalars(tolerance), static=True)

    def frame(self, step: int, time: float, positions: np.ndarray, *, grippers: np.ndarray | None = None,
              error: float | None = None, command: np.ndarray | None = None, status: Status | None = None) -> None:
        """Log frame ``step`` at ``time`` seconds: (N, 3) node positions, (2, 3) grippers, the RMSE,
        the (12,) command applied after it, and the status flags."""
        rr, rec = self._rr, self.rec
        rec.set_time("step", sequence=step)
        rec.set_time("time", duration=time)
        rec.log("world/cable/nodes", rr.Points3D(positions, radii=0.008, colors=_CABLE_COLOR))
        rec.log("world/cable/line", rr.LineStrips3D([positions], colors=_CABLE_COLOR))
        if grippers is not None:
            rec.log("world/grippers", rr.Points3D(grippers, radii=0.015, labels=["left", "right"]))
        if error is not None:
            rec.log("error/rmse_m", rr.Scalars(error))
        if command is not None:
            rec.log("commands", rr.Scalars(np.asarray(command, dtype=float)))
        if status is not None:
            failure = status.failure
            if failure is not None and failure != self._last_failure:
                rec.log("events", rr.TextLog(f"failure: {failure}", level=rr.TextLogLevel.ERROR))
            clipped = [name for name in ("speed_clipped", "limit_clipped") if getattr(status, name)]
            if clipped:
                rec.log("events", rr.TextLog(f"command {' and '.join(clipped).replace('_', ' ')}",
                                             level=rr.TextLogLevel.WARN))
            self._last_failure = failure

    def command(self, step: int, time: float, command: np.ndarray) -> None:
        """Log the (12,) command applied from frame ``step`` (at ``time`` seconds) on."""
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("time", duration=time)
        self.rec.log("commands", self._rr.Scalars(np.asarray(command, dtype=float)))

    def event(self, text: str, level: str = "INFO") -> None:
        """Log an event line (``INFO``, ``WARN`` or ``ERROR``) at the current time."""
        self.rec.log("events", self._rr.TextLog(text, level=level))

    def close(self, keep: bool = True) -> None:
        """Flush everything to the sinks and close them; the file takes its name (``keep``) or is removed."""
        self.rec.flush()
        self.rec.disconnect()
        if self._partial is not None and self.path is not None:
            if keep:
                self._partial.replace(self.path)
            else:
                self._partial.unlink(missing_ok=True)
            self._partial = None

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(keep=exc_type is None)
