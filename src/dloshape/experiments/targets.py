"""Reproducible feasible target shapes and start configurations per cable.

A target is made by moving the cable with the arms (the data collector's random waypoint motion)
to a random reachable configuration in the simulator and letting it settle with the arms still:
it is physically attainable by construction. Target k of a cable is a pure function of
(cable, seed, k); so is start configuration k.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.core import N_JOINTS, Observation
from dloshape.data.motion import WaypointMotion
from dloshape.errors import ConfigError, DataError, first_line
from dloshape.sim.env import DualArmCableEnv

__all__ = ["TARGETS_PER_CABLE", "Target", "dataset_targets", "make_target", "read_target_file", "rigid_target",
           "select_targets", "start_trial"]

TARGETS_PER_CABLE = 10  # a cable's target set: targets 0..9, as in the paper's Table III


@dataclass(frozen=True)
class Target:
    positions: np.ndarray  # (n, 3)
    joint_positions: np.ndarray  # (12,)
    index: int


def make_target(cable: CableSpec, index: int, seed: int = 0, max_attempts: int = 20,
                motion_seconds: tuple[float, float] = (2.0, 5.0)) -> Target:
    """Target ``index`` of ``cable``: random waypoint motion from a random start for a random time in
    ``motion_seconds`` (default 2-5 s), then 2 s with the arms still. Longer motions give targets
    further from the start configurations (a harder set)."""
    env = DualArmCableEnv(cable)
    fps = round(1 / env.control_period)
    lo, hi = (round(t * fps) for t in motion_seconds)
    if not 0 < lo <= hi:
        raise ConfigError(f"motion_seconds must be an increasing pair of positive times, got {motion_seconds}")
    for attempt in range(max_attempts):
        rng = np.random.default_rng([seed, index, attempt, 7])
        env.reset(seed=int(rng.integers(2**31)), perturb=1.0)
        motion = WaypointMotion(env, rng)
        ok = True
        for _ in range(int(rng.integers(lo, hi + 1))):
            if not env.step(motion.command()).status.ok:
                ok = False
                break
        if not ok:
            continue
        obs = None
        for _ in range(40):
            obs = env.step(np.zeros(N_JOINTS))
        if obs is not None and obs.status.ok and np.abs(obs.velocities).max() < 1e-2:
            return Target(obs.positions.copy(), obs.joint_positions.copy(), index)
    raise ConfigError(f"could not make a feasible target {index} for cable {cable.name!r}")


def read_target_file(path: str | Path, cable: CableSpec) -> np.ndarray:
    """A target shape saved with ``numpy.save``: (n, 3) node positions, m, for ``cable``'s n nodes.

    Raises:
        DataError: The file cannot be read.
        ConfigError: It holds no real numbers, the wrong shape for the cable, or NaN or inf.
    """
    try:
        target = np.load(path)
    except (OSError, ValueError, EOFError) as exc:  # EOFError: an empty file
        raise DataError(f"{path}: cannot read the target ({first_line(exc)})") from None
    if not np.issubdtype(target.dtype, np.number) or np.issubdtype(target.dtype, np.complexfloating):
        raise ConfigError(f"{path}: the target must hold real numbers (node positions, m), got {target.dtype} "
                          "values")
    if target.shape != (cable.n_nodes, 3):
        raise ConfigError(f"{path}: target has shape {target.shape}, the {cable.name!r} cable needs "
                          f"({cable.n_nodes}, 3)")
    if not np.isfinite(target).all():
        raise ConfigError(f"{path}: the target contains NaN or inf")
    return np.asarray(target)


def _yaw(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid_target(cable: CableSpec, index: int, seed: int = 0, max_attempts: int = 20,
                 shift: tuple[float, float, float] = (0.15, 0.15, 0.10), max_yaw: float = np.pi / 4,
                 seconds: float = 3.0) -> Target:
    """Target ``index`` of ``cable`` made another way than :func:`make_target`: the gripper pair,
    from the nominal home configuration, moves as one rigid body (a random shift within ``shift``
    metres per axis and a yaw about the vertical through its midpoint within ``max_yaw``) along a
    minimum-jerk path of ``seconds``, the grippers' orientations turning with it (resolved rate
    with feedback); then 2 s with the arms still. Gravity does not change under such a motion, so
    the settled shape is the home shape moved rigidly, up to the cable's hysteresis."""
    env = DualArmCableEnv(cable)
    period = env.control_period
    steps = round(seconds / period)
    for attempt in range(max_attempts):
        rng = np.random.default_rng([seed, index, attempt, 13])
        env.reset()
        d = rng.uniform(-1.0, 1.0, 3) * np.asarray(shift)
        yaw = float(rng.uniform(-max_yaw, max_yaw))
        p0 = env.grip_positions()
        centre = p0.mean(axis=0)
        r0 = [env.data.site_xmat[site].reshape(3, 3).copy() for site in env.index.grip_sites]
        ok = True
        for k in range(steps):
            t = (k + 1) / steps  # where the path is at the end of this control period
            s = 10 * t**3 - 15 * t**4 + 6 * t**5
            ds = (30 * t**2 - 60 * t**3 + 30 * t**4) / seconds
            rot = _yaw(s * yaw)
            omega = np.array([0.0, 0.0, ds * yaw])
            twists = np.zeros((2, 6))
            pos = env.grip_positions()
            for g in range(2):
                arm = rot @ (p0[g] - centre)
                want = centre + s * d + arm
                twists[g, :3] = ds * d + np.cross(omega, arm) + 10.0 * (want - pos[g])
                current = env.data.site_xmat[env.index.grip_sites[g]].reshape(3, 3)
                wanted = rot @ r0[g]
                twists[g, 3:] = omega + 10.0 * 0.5 * np.cross(current.T, wanted.T).sum(axis=0)
            if not env.step(env.twist_to_command(twists)).status.ok:
                ok = False
                break
        if not ok:
            continue
        obs = None
        for _ in range(round(2.0 / period)):
            obs = env.step(np.zeros(N_JOINTS))
        if obs is not None and obs.status.ok and np.abs(obs.velocities).max() < 1e-2:
            return Target(obs.positions.copy(), obs.joint_positions.copy(), index)
    raise ConfigError(f"could not make a feasible rigid-motion target {index} for cable {cable.name!r}")


def start_trial(env: DualArmCableEnv, trial: int, seed: int = 0) -> Observation:
    """Reset ``env`` to start configuration ``trial`` (a perturbed start, reproducible by seed)."""
    rng = np.random.default_rng([seed, trial, 11])
    return env.reset(seed=int(rng.integers(2**31)), perturb=0.5)


def select_targets(cable: CableSpec, count: int, motion_seconds: tuple[float, float] = (2.0, 5.0),
                   min_distance: float = 0.0, seed: int = 0, max_candidates: int = 1000) -> list[int]:
    """Indices of the first ``count`` targets of ``cable`` at least ``min_distance`` (RMS, m) from the
    nominal start (the unperturbed home configuration); with ``min_distance`` 0: ``0 .. count - 1``."""
    if min_distance <= 0:
        return list(range(count))
    home = DualArmCableEnv(cable).reset().positions
    chosen: list[int] = []
    for k in range(max_candidates):
        target = make_target(cable, k, seed, motion_seconds=motion_seconds).positions
        if float(np.sqrt(((target - home) ** 2).sum(-1).mean())) >= min_distance:
            chosen.append(k)
            if len(chosen) == count:
                return chosen
    raise ConfigError(f"only {len(chosen)} of the first {max_candidates} targets of {cable.name!r} are at least "
                      f"{100 * min_distance:g} cm from the start; lower min_distance or lengthen the target motion")


def dataset_targets(data: str | Path, count: int, seed: int = 0, val_fraction: float = 0.3, split_seed: int = 0,
                    max_speed: float = 0.01, min_time: float = 2.0) -> list[Target]:
    """The paper's targets, "randomly selected from the training dataset": ``count`` settled frames
    (every node slower than ``max_speed`` m/s) of the dataset's validation episodes (the split the
    model was not trained on: ``val_fraction``, ``split_seed`` as in training), each from another
    episode and stored with its joint configuration; the choice is a pure function of ``seed``.

    Only frames at least ``min_time`` seconds into an episode count: every episode starts settled
    (its first frames are the perturbed start, a few cm from home), so without it most targets
    would be start shapes, reached from home in a step or two.
    """
    from dloshape.data.store import load_episodes, read_info
    from dloshape.data.windows import split_episodes

    first = round(min_time * read_info(data).fps)
    episodes = load_episodes(data, ("positions", "velocities", "joint_positions"))
    _, val = split_episodes(len(episodes), val_fraction, split_seed)
    settled = []
    for e in val:
        speeds = np.linalg.norm(episodes[e]["velocities"], axis=-1).max(-1)
        frames = np.flatnonzero(speeds < max_speed)
        frames = frames[frames >= first]
        if frames.size:
            settled.append((int(e), frames))
    if len(settled) < count:
        raise ConfigError(f"{data}: only {len(settled)} validation episodes have a settled frame (nodes slower "
                          f"than {100 * max_speed:g} cm/s) {min_time:g} s or more into the episode; {count} targets "
                          "need as many: collect more episodes")
    rng = np.random.default_rng([seed, 13])
    chosen = rng.choice(len(settled), size=count, replace=False)
    targets = []
    for k, i in enumerate(chosen):
        e, frames = settled[i]
        f = int(rng.choice(frames))
        targets.append(Target(episodes[e]["positions"][f].astype(float).copy(),
                              episodes[e]["joint_positions"][f].astype(float).copy(), k))
    return targets
