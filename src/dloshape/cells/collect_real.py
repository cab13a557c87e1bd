"""``dloshape collect --real CONFIG``: the random-waypoint collection on the real cell.

The same motion as the simulator's collection (:class:`~dloshape.data.motion.WaypointMotion`,
planned on the cell's kinematic model from the measured joint angles), sent through the safety
layer (:class:`~dloshape.robots.safety.SafeArm`: velocity bound, joint-limit margin, watchdog),
with the nodes perceived by the stereo cameras at the cell's rate (the paper: 5 fps). Each episode:

1. the arms return to the home configuration along a checked joint-space path within epsilon,
   then hold still for ``settle`` seconds so that the cable comes to rest;
2. ``duration * fps`` frames of random waypoint motion are recorded.

An episode in which perception is lost, the cable is overstretched, a command had to be clipped or
a safety stop fires is dropped (the arms are stopped), counted by reason and retried with the next
attempt's seed, as the simulator's failures are. Finished episodes are journalled one file each,
as in :mod:`dloshape.data.collect`; an interrupted run (Ctrl-C) stops both arms, discards the
episode in progress and keeps the journal, and the same command resumes. The dataset is the same
HDF5 format as the simulator's.

``dry_run=True`` (``--dry-run``) runs all of it with the simulator standing in for the robots and
the cameras (:func:`dloshape.cells.standin.dry_run_cell`); that is what the tests run. Like the real
cell, the stand-in is not reset between episodes (each starts from the cable state the one before
left), so an interrupted and resumed dry run differs from an uninterrupted one after the
interruption (docs/real_world.md).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.core import N_JOINTS, Observation
from dloshape.data.collect import CollectConfig, CollectResult, EpisodeRecord, finish_dataset, open_journal
from dloshape.data.motion import MotionConfig, WaypointMotion
from dloshape.errors import ConfigError
from dloshape.locks import output_lock, resolved_output
from dloshape.robots.safety import SafetyStop

__all__ = ["HOME_TOLERANCE", "collect_real"]

HOME_TOLERANCE = 0.01
"""Largest joint error (rad) at which the arms count as home."""

HOME_PATH_STEP = 0.05
"""Spacing (rad, largest joint) of the collision checks along the path home, and how far the arms may
stray from that checked line."""


class _Dropped(Exception):
    """The episode in progress is dropped for ``reason`` (the arms are stopped)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def collect_real(config: CollectConfig, cell_config: Any, out: str | Path, *, dry_run: bool = False,
                 settle: float = 2.0, home_timeout: float = 60.0, progress: bool = True,
                 overwrite: bool = False) -> CollectResult:
    """Collect ``config.episodes`` episodes on the real cell of ``cell_config`` into ``out``.

    Args:
        config: What to collect; its ``fps`` must be the cell's rate (``1 / control_period``);
            ``perturb`` is not used (every episode starts from home).
        cell_config: The :class:`~dloshape.cells.real.RealCellConfig` (``real_cell.json``).
        out: Output file (``.h5``).
        dry_run: Simulated robots and cameras stand in for the hardware.
        settle: Seconds held still at home before an episode is recorded.
        home_timeout: Seconds allowed for the return home.
        progress: Show a progress bar.
        overwrite: Replace an existing dataset, and an unfinished collection with other settings.

    Raises:
        ConfigError: ``config.fps`` is not the cell's rate.
        DataError: ``out`` exists with other settings, or another process is writing it.
        SafetyStop: The arms cannot be brought home (they are stopped; a person must look).
    """
    if cell_config.safety.max_speed < config.motion.command_bound:
        raise ConfigError(f"the safety layer's max_speed ({cell_config.safety.max_speed:g} rad/s) is below the "
                          f"motion's epsilon ({config.motion.command_bound:g} rad/s): every episode would be "
                          "clipped and dropped; raise max_speed or lower the motion's command bound")
    rate = 1.0 / cell_config.control_period
    if abs(config.fps - rate) > 1e-9:
        raise ConfigError(f"the real cell runs at {rate:g} Hz (control_period {cell_config.control_period:g} s); "
                          f"collect at --fps {rate:g}, not {config.fps:g}")
    out = resolved_output(out)  # through a symbolic link, not over it
    with output_lock(out):
        return _collect_real(config, cell_config, out, dry_run, settle, home_timeout, progress, overwrite)


def _settings(config: CollectConfig, cell_config: Any, dry_run: bool, settle: float) -> dict[str, Any]:
    settings = config.settings()
    for key in ("perturb", "env", "physics_version"):  # the simulator's, not the real cell's
        settings.pop(key, None)
    settings["source"] = "dry run (simulated robots and cameras)" if dry_run else "real cell"
    settings["control_period"] = cell_config.control_period
    settings["safety"] = dataclasses.asdict(cell_config.safety)
    settings["settle"] = settle
    if dry_run:
        from dloshape.sim.scene import PHYSICS_VERSION

        settings["physics_version"] = PHYSICS_VERSION
    return settings


def _collect_real(config: CollectConfig, cell_config: Any, out: Path, dry_run: bool, settle: float,
                  home_timeout: float, progress: bool, overwrite: bool) -> CollectResult:
    from tqdm import tqdm

    from dloshape.sim.env import DualArmCableEnv, EnvConfig

    settings = _settings(config, cell_config, dry_run, settle)
    start = time.perf_counter()
    opened = open_journal(out, settings, config.episodes, overwrite)
    if isinstance(opened, CollectResult):
        return opened
    journal, todo = opened
    resumed = config.episodes - len(todo)

    cameras = None
    if dry_run:
        from dloshape.cells import standin

        cell, _, cameras = standin.dry_run_cell(cell_config, config.cable, seed=config.seed)
    else:
        from dloshape.cells.real import build_real_cell

        cell = build_real_cell(cell_config, config.cable)
    # The motion is planned on the cell's kinematic model (joint limits, collisions, grip distances).
    # Its joint-limit margin is at least the safety layer's, so that no planned waypoint gets clipped.
    margin = max(EnvConfig().joint_limit_margin, cell_config.safety.limit_margin)
    planner = DualArmCableEnv(config.cable, config=EnvConfig(control_period=cell_config.control_period,
                                                             joint_limit_margin=margin))
    home = planner.home_joints()
    bar = tqdm(total=config.episodes, initial=resumed, unit="ep", desc=f"collect {config.cable.name} (real)",
               disable=not progress)
    try:
        for index in todo:
            journal.save(_episode(cell, planner, home, config, index, settle, home_timeout))
            bar.update(1)
    finally:  # also on Ctrl-C: both arms stop, the episode in progress is not journalled
        cell.close()  # both arms stopped and closed, and the camera pair the cell opened
        bar.close()
        if cameras is not None:  # the dry run's simulated pair, which it passed in
            cameras.close()
    return finish_dataset(out, journal, config, settings, len(todo), resumed, start)


def _episode(cell: Any, planner: Any, home: np.ndarray, config: CollectConfig, index: int, settle: float,
             home_timeout: float) -> EpisodeRecord:
    reasons: list[str] = []
    for attempt in range(config.max_attempts):
        seq = np.random.SeedSequence([config.seed, index, attempt])
        rng = np.random.default_rng(seq)
        _go_home(cell, planner, home, config.motion, settle, home_timeout)
        try:
            arrays = _record(cell, planner, rng, config)
        except _Dropped as dropped:
            cell.stop()
            reasons.append(dropped.reason)
            continue
        return EpisodeRecord(index, arrays, attempt, int(seq.generate_state(1)[0]), reasons)
    return EpisodeRecord(index, None, dropped=reasons)


def _go_home(cell: Any, planner: Any, home: np.ndarray, motion: MotionConfig, settle: float,
             timeout: float) -> None:
    """Servo to ``home`` along the straight joint path (all joints scaled together, so the arms stay
    on it) at most ``motion.command_bound`` rad/s, after checking the path every 0.05 rad; then hold still."""
    q = cell.observe().joint_positions
    if not np.isfinite(q).all():
        cell.stop()
        raise SafetyStop("non-finite joint readings before the return home; arms stopped")
    checker = WaypointMotion(planner, np.random.default_rng(0), motion)
    points = max(2, int(np.ceil(np.abs(home - q).max() / HOME_PATH_STEP)) + 1)
    if not all(checker.feasible(q + (home - q) * f) for f in np.linspace(0.0, 1.0, points)[1:]):
        cell.stop()
        raise SafetyStop("the straight joint path home is not collision-free from here; move the arms home "
                         "by hand (teach pendant) and run the same command again")
    period, bound = cell.control_period, motion.command_bound
    start, steps = q.copy(), 0
    while np.abs(home - q).max() > HOME_TOLERANCE:
        if steps * period > timeout:
            cell.stop()
            raise SafetyStop(f"the arms did not reach home within {timeout:g} s; arms stopped")
        delta = home - q
        u = delta * min(1.0, bound * period / float(np.abs(delta).max())) / period
        q = cell.step(u).joint_positions
        steps += 1
        # Off the checked line by more than the check spacing: stop rather than move on unchecked poses.
        along = start + np.clip(np.dot(q - start, home - start) / max(np.dot(home - start, home - start), 1e-12),
                                0.0, 1.0) * (home - start)
        if np.abs(q - along).max() > HOME_PATH_STEP:
            cell.stop()
            raise SafetyStop("the arms left the checked path home; arms stopped")
    for _ in range(max(1, round(settle / period))):
        cell.step(np.zeros(N_JOINTS))


def _record(cell: Any, planner: Any, rng: np.random.Generator, config: CollectConfig) -> dict[str, np.ndarray]:
    trips = cell.left.watchdog_trips + cell.right.watchdog_trips

    def step(u: np.ndarray) -> Observation:
        try:
            obs = cell.step(u)
        except SafetyStop:
            raise _Dropped("safety_stop") from None
        # A watchdog that stopped an arm within the period means the recorded U was not all applied.
        if cell.left.watchdog_trips + cell.right.watchdog_trips != trips:
            raise _Dropped("safety_stop")
        _check(obs)
        return obs

    obs = step(np.zeros(N_JOINTS))
    motion = WaypointMotion(planner, rng, config.motion)
    frames, n = config.frames, config.cable.n_nodes
    out = {"positions": np.empty((frames, n, 3)), "velocities": np.empty((frames, n, 3)),
           "joint_positions": np.empty((frames, N_JOINTS)), "joint_velocities": np.empty((frames, N_JOINTS)),
           "commands": np.empty((frames, N_JOINTS)), "time": np.empty(frames)}
    t0 = obs.time
    # The motion's setpoint integrates the commands from the measured start, as the simulated
    # servo's does; the recorded joint angles are the measured ones.
    setpoint = obs.joint_positions.copy()
    for t in range(frames):
        u = motion.command(setpoint=setpoint)
        setpoint = setpoint + u * cell.control_period
        out["positions"][t] = obs.positions
        out["velocities"][t] = obs.velocities
        out["joint_positions"][t] = obs.joint_positions
        out["joint_velocities"][t] = obs.joint_velocities
        out["time"][t] = obs.time - t0
        out["commands"][t] = u
        obs = step(u)
    return out


def _check(obs: Observation) -> None:
    if obs.status.perception_lost:
        raise _Dropped("perception_lost")
    if obs.status.overextended:
        raise _Dropped("overextended")
    if obs.status.speed_clipped or obs.status.limit_clipped:
        raise _Dropped("command_clipped")  # the recorded U must be what was applied
    if not (np.isfinite(obs.positions).all() and np.isfinite(obs.joint_positions).all()):
        raise _Dropped("non_finite")
