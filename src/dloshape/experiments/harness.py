"""One closed-loop trial, end to end: what ``dloshape control``, ``dloshape demo`` and the campaigns run.

The harness builds the cell at the rate the model was trained at (a 5 fps model runs the paper's
5 Hz loop), simulated, seen through the stereo cameras, or real; resets a simulated cell to a start
configuration; runs Algorithm 1 (:func:`dloshape.control.loop.run_trial`); and keeps what was asked
for: a video, a Fig. 5-style plot, progress lines. Everything that can be refused (the outputs, the
renderer, the rates, the start) is refused before the arms move.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.control.loop import TrialConfig, TrialResult, run_trial
from dloshape.core import Cell, Observation
from dloshape.errors import ConfigError, DloShapeError
from dloshape.experiments.targets import start_trial
from dloshape.models.base import DynamicsModel
from dloshape.models.checkpoint import check_pairing, model_fps
from dloshape.sim.env import DualArmCableEnv, EnvConfig
from dloshape.sim.scene import SceneConfig

if TYPE_CHECKING:
    from dloshape.cells.real import RealCellConfig

__all__ = ["PerceptionLostError", "TrialOutputs", "TrialRun", "run_shape_trial", "trial_cell"]


class PerceptionLostError(DloShapeError):
    """At the start, the cameras do not see and match every marker: the controller would act blind."""


@dataclass(frozen=True)
class TrialOutputs:
    """What a trial keeps besides its result.

    Attributes:
        video: A video of the simulated cell (.mp4 or .gif), ``None``: none.
        plot: A Fig. 5-style picture (shapes over the trial and the error against time), ``None``: none.
        video_size: Width and height of the video, pixels.
        progress_every: Seconds of trial time between progress lines (``None``: no progress lines).
        rerun: A Rerun recording of the trial (.rrd: the nodes, the target, the grippers, the error,
            the commands and the events over time; :mod:`dloshape.experiments.rerun_recording`).
        rerun_spawn: Also stream the trial to a live Rerun viewer.
    """

    video: Path | None = None
    plot: Path | None = None
    video_size: tuple[int, int] = (480, 360)
    progress_every: float | None = None
    rerun: Path | None = None
    rerun_spawn: bool = False


@dataclass
class TrialRun:
    """A trial's result, its wall time and the files it wrote."""

    result: TrialResult
    cable: CableSpec
    control_period: float
    wall_s: float
    video: Path | None = None
    plot: Path | None = None
    rerun: Path | None = None

    def summary(self) -> dict[str, Any]:
        out = self.result.to_dict()
        out["wall_s"] = self.wall_s
        out["control_period_s"] = self.control_period
        if self.plot is not None:
            out["plot"] = str(self.plot)
        if self.video is not None:
            out["video"] = str(self.video)
        if self.rerun is not None:
            out["rerun"] = str(self.rerun)
        return out


def trial_cell(cable: CableSpec, fps: float, trial: int | None, perception: bool = False,
               seed: int = 0) -> tuple[DualArmCableEnv, Cell, Observation]:
    """The simulated cell of a trial, at ``fps`` (the model's rate), reset to start configuration
    ``trial`` (``None``: the nominal home configuration, unperturbed): the simulator, the cell the
    controller drives (the simulator itself, or with ``perception`` the simulator seen through its
    two stereo cameras, one marker per node) and the start observation as that cell sees it. With
    perception, check ``start.status.perception_lost``."""
    scene = SceneConfig(markers=cable.n_nodes if perception else 0)
    env = DualArmCableEnv(cable, config=EnvConfig(control_period=1.0 / fps, scene=scene))
    start = env.reset() if trial is None else start_trial(env, trial, seed)
    if not perception:
        return env, env, start
    from dloshape.cells.perceived import PerceivedCell

    perceived = PerceivedCell(env)
    return env, perceived, perceived.perceive(start)


def _check_outputs(outputs: TrialOutputs) -> None:
    if outputs.progress_every is not None and not 0 < outputs.progress_every < float("inf"):
        raise ConfigError(f"progress_every must be a positive number of seconds, got {outputs.progress_every}")
    if outputs.plot is not None:
        from dloshape.experiments.plots import check_plot_path

        check_plot_path(outputs.plot)
    if outputs.video is not None:
        from dloshape.sim.render import check_gl_backend, check_video_path

        check_video_path(outputs.video)
        check_gl_backend()
    if outputs.rerun is not None or outputs.rerun_spawn:
        from dloshape.experiments.rerun_recording import check_rerun

        check_rerun(outputs.rerun)


def run_shape_trial(model: DynamicsModel, cable: CableSpec, target: np.ndarray, config: TrialConfig, *,
                    start: int | None = 0, perception: bool = False, real: RealCellConfig | None = None,
                    outputs: TrialOutputs | None = None, target_joints: np.ndarray | None = None,
                    log: Callable[[str], None] = print) -> TrialRun:
    """Drive ``cable`` from start configuration ``start`` to ``target`` (n, 3) with ``model``.

    Args:
        model: The dynamics model; the cell runs at its training rate (:func:`model_fps`).
        cable: The cable in the cell.
        target: The target shape on the cable's own n nodes, metres.
        config: Method, time limit, tolerance, MPC and online-learning settings.
        start: The simulated cell's start configuration (:func:`start_trial`; ``None``: the nominal
            home configuration).
        perception: Observe the simulated cable through the stereo cameras and its markers.
        real: Drive the real cell of this configuration instead of the simulated one.
        outputs: Video, plot and progress lines.
        target_joints: The joint configuration recorded with the target (the oracle needs it).
        log: Where progress lines go.

    Raises:
        PerceptionLostError: The cameras do not see every marker at the start.
        DataError: The real cell runs at another rate than the model was trained at.
    """
    outputs = outputs or TrialOutputs()
    _check_outputs(outputs)
    fps = model_fps(model)
    if real is not None:
        if outputs.video is not None:
            raise ConfigError("a video films the simulated cell; the real cell has no renderer")
        label = model.checkpoint.path if model.checkpoint is not None else "the model"
        check_pairing(label, model.spec, fps, against="the real cell", data_fps=1 / real.control_period)
        from dloshape.cells.real import build_real_cell

        env = None
        real_cell = build_real_cell(real, cable)
        cell: Cell = real_cell
        try:
            first = real_cell.observe()
            return _run_on(cell, env, first, model, target, cable, config, outputs, target_joints, log)
        finally:  # also on an error or Ctrl-C: the arms stop, connections and cameras are closed
            real_cell.close()
    env, cell, first = trial_cell(cable, fps, start, perception=perception)
    return _run_on(cell, env, first, model, target, cable, config, outputs, target_joints, log)


def _run_on(cell: Cell, env: DualArmCableEnv | None, first: Observation, model: DynamicsModel, target: np.ndarray,
            cable: CableSpec, config: TrialConfig, outputs: TrialOutputs, target_joints: np.ndarray | None,
            log: Callable[[str], None]) -> TrialRun:
    """The trial on a built cell (simulated or real), with its video, plot and progress lines."""
    if first.status.perception_lost:
        result = getattr(cell, "last_result", None)
        detail = f" ({result.status})" if result is not None else ""
        raise PerceptionLostError(f"the cameras do not see all {cable.n_nodes} markers at the start{detail}; "
                                  "check lighting and markers")
    renderer = None
    frames: list[np.ndarray] = []
    if outputs.video is not None and env is not None:
        from dloshape.sim.render import CellRenderer

        renderer = CellRenderer(env.model, *outputs.video_size)
        frames.append(renderer.render(env.data))
    every = None if outputs.progress_every is None else max(1, round(outputs.progress_every / cell.control_period))
    recorder = None
    if outputs.rerun is not None or outputs.rerun_spawn:
        from dloshape.experiments.rerun_recording import RerunRecorder

        recorder = RerunRecorder(f"{cable.name} {config.method}", outputs.rerun, spawn=outputs.rerun_spawn)
        recorder.target(np.asarray(target, dtype=float), config.tolerance)
        recorder.frame(0, 0.0, first.positions, grippers=None if env is None else env.grip_positions(),
                       error=float(np.sqrt(((first.positions - np.asarray(target, dtype=float)) ** 2).sum(-1).mean())))

    def on_step(k: int, obs: Observation, error: float) -> None:
        if recorder is not None:  # the command applied during [k - 1, k) is logged at step k - 1, as in a dataset
            recorder.command(k - 1, (k - 1) * cell.control_period, obs.command)
            recorder.frame(k, k * cell.control_period, obs.positions,
                           grippers=None if env is None else env.grip_positions(), error=error, status=obs.status)
        if renderer is not None and env is not None:
            frames.append(renderer.render(env.data))
        if every is not None and k % every == 0:
            log(f"  t = {k * cell.control_period:6.2f} s   error {100 * error:6.2f} cm")

    if every is not None:
        error = float(np.sqrt(((first.positions - np.asarray(target, dtype=float)) ** 2).sum(-1).mean()))
        log(f"  t = {0.0:6.2f} s   error {100 * error:6.2f} cm (start)")
    wall = time.perf_counter()
    finished = False
    try:
        result = run_trial(cell, model, target, config, start=first, on_step=on_step, target_joints=target_joints)
        finished = True
        if recorder is not None:
            verdict = "success" if result.success else f"failed ({result.failure})"
            recorder.event(f"{verdict}: error {100 * result.final_error_m:.2f} cm after {result.time_s:.2f} s",
                           level="INFO" if result.success else "ERROR")
    finally:
        if renderer is not None:
            renderer.close()
        if recorder is not None:
            recorder.close(keep=finished)  # a trial refused or broken off leaves no recording
    run = TrialRun(result, cable, cell.control_period, time.perf_counter() - wall, rerun=outputs.rerun)
    if outputs.video is not None:
        from dloshape.sim.render import write_video

        run.video = write_video(frames, outputs.video, fps=1 / cell.control_period)
    if outputs.plot is not None:
        from dloshape.experiments.plots import plot_trial

        run.plot = plot_trial(result.shapes, target, result.errors, cell.control_period, outputs.plot,
                              title=f"{cable.name}, {config.method}", tolerance=config.tolerance)
    return run
