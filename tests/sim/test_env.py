from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from dloshape import CABLES, ConfigError, DualArmCableEnv, EnvConfig, SimulationDivergedError
from dloshape.sim.scripted import GripperPathFollower, wave_path


def _segment_lengths(env: DualArmCableEnv) -> float:
    return float(np.linalg.norm(np.diff(env.cable_vertices(), axis=0), axis=1).sum())


def _run_path(env: DualArmCableEnv, path, steps: int):  # type: ignore[no-untyped-def]
    follower = GripperPathFollower(env, path)
    for _ in range(steps):
        yield env.step(follower.command())


@pytest.mark.parametrize("name", sorted(CABLES))
def test_every_preset_builds_and_steps(name: str) -> None:
    env = DualArmCableEnv(name, seed=1)
    obs = env.reset()
    n = CABLES[name].n_nodes
    assert obs.positions.shape == (n, 3) and obs.velocities.shape == (n, 3)
    assert obs.joint_positions.shape == (12,)
    assert obs.status.ok
    for obs in _run_path(env, wave_path(0.05, 0.5), 10):
        assert np.isfinite(obs.positions).all()
    assert obs.time == pytest.approx(0.5)


def test_fast_motion_keeps_length_and_holds_both_ends(env: DualArmCableEnv) -> None:
    # Grippers circle at 0.8 turns/s with 10 cm radius: about 0.5 m/s.
    length = env.cable.length
    worst_gap = 0.0
    for obs in _run_path(env, wave_path(0.10, 0.8), 60):
        assert obs.status.ok, obs.status.failures
        assert abs(_segment_lengths(env) - length) < 0.01 * length
        worst_gap = max(worst_gap, obs.end_gap)
        left = env.grip_positions()[0]
        assert np.linalg.norm(env.cable_vertices()[0] - left) < 0.005
    assert worst_gap < 0.005


def test_cable_sags_and_comes_to_rest(env: DualArmCableEnv) -> None:
    obs = env.step(np.zeros(12))
    for _ in range(40):
        obs = env.step(np.zeros(12))
    grips = env.grip_positions()
    assert obs.positions[:, 2].min() < grips[:, 2].min() - 0.05  # hangs below both grippers
    assert np.abs(obs.velocities).max() < 1e-3


def test_heavier_cable_sags_more() -> None:
    cfg = EnvConfig(start_chord=0.9)
    light = DualArmCableEnv(CABLES["original"], config=cfg).reset()
    heavy = DualArmCableEnv(dataclasses.replace(CABLES["original"], mass=0.06), config=cfg).reset()
    heaviest = DualArmCableEnv(dataclasses.replace(CABLES["original"], mass=0.3), config=cfg).reset()
    # Same gripper poses; the heavier cable's nodes hang lower on average. Nearly taut, with clamped
    # ends and this stiff (w L^3 / EI ~ 4), the shape is mostly geometry: doubling the weight lowers
    # it by about 0.1 mm, ten times the weight by about 1 mm.
    z = [obs.positions[:, 2].mean() for obs in (light, heavy, heaviest)]
    assert z[0] > z[1] > z[2]
    assert z[0] - z[2] > 5 * (z[0] - z[1]) > 0


def test_same_seed_same_commands_bit_identical() -> None:
    runs = []
    for _ in range(2):
        env = DualArmCableEnv("original", seed=7)
        env.reset(perturb=1.0)
        rng = np.random.default_rng(3)
        out = [env.step(rng.uniform(-0.3, 0.3, 12)).positions for _ in range(15)]
        runs.append(np.stack(out))
    assert np.array_equal(runs[0], runs[1])


def test_perturbed_starts_differ_by_seed() -> None:
    env = DualArmCableEnv("original")
    a = env.reset(seed=1, perturb=1.0).positions
    b = env.reset(seed=2, perturb=1.0).positions
    assert np.abs(a - b).max() > 0.01


def _node_points_on_segments(env: DualArmCableEnv) -> tuple[np.ndarray, np.ndarray]:
    """(N,) segment of each node and (N, 3) its offset from that segment's centre, world frame,
    from the geoms' own poses: node j sits at arc length (j + 0.5) L / N on the segment's axis."""
    n, lengths = env.cable.n_nodes, np.asarray(env.cable.segment_lengths)
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    arc = (np.arange(n) + 0.5) * env.cable.length / n
    k = np.array([int(np.flatnonzero(ends[1:] > a)[0]) for a in arc])
    axis = env.data.xmat[env.index.cable_bodies[k]].reshape(-1, 3, 3)[:, :, 0]  # segment k runs along its body's x
    along = (arc - 0.5 * (ends[k] + ends[k + 1]))[:, None]
    return k, along * axis


def test_nodes_lie_on_the_segment_axes_by_arc_length(env: DualArmCableEnv) -> None:
    obs = env.step(np.zeros(12))
    k, offset = _node_points_on_segments(env)
    centres = env.data.geom_xpos[env.index.cable_geoms[k]]
    np.testing.assert_allclose(obs.positions, centres + offset, atol=1e-7)


def test_node_velocities_match_mujoco(env: DualArmCableEnv) -> None:
    obs = list(_run_path(env, wave_path(0.1, 0.5), 5))[-1]
    k, offset = _node_points_on_segments(env)
    res = np.zeros(6)
    for j in range(env.n_nodes):
        mujoco.mj_objectVelocity(env.model, env.data, mujoco.mjtObj.mjOBJ_GEOM, env.index.cable_geoms[k[j]], res, 0)
        np.testing.assert_allclose(obs.velocities[j], res[3:] + np.cross(res[:3], offset[j]), atol=1e-7)
    assert np.abs(obs.velocities).max() > 0.01


def test_observed_nodes_for_marker_cables() -> None:
    env = DualArmCableEnv("real_less_nodes")
    obs = env.reset()
    verts = env.cable_vertices()
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(verts, axis=0), axis=1))])
    target = 0.5 * env.cable.length / env.cable.n_nodes  # node 0 at arc length L / (2n)
    k = np.searchsorted(arc, target) - 1
    frac = (target - arc[k]) / (arc[k + 1] - arc[k])
    np.testing.assert_allclose(obs.positions[0], verts[k] + frac * (verts[k + 1] - verts[k]), atol=1e-9)
    assert obs.positions.shape == (5, 3)


@pytest.mark.parametrize(("command", "match"), [(np.zeros(11), "shape"), (np.full(12, np.nan), "NaN"),
                                                 (np.zeros((2, 6)), "shape")])
def test_bad_commands_raise(env: DualArmCableEnv, command: np.ndarray, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        env.step(command)


def test_step_before_reset_raises() -> None:
    with pytest.raises(ConfigError, match="reset"):
        DualArmCableEnv("original").step(np.zeros(12))


def test_unknown_preset_raises() -> None:
    with pytest.raises(ConfigError, match="unknown cable preset"):
        DualArmCableEnv("spaghetti")


def test_speed_bound_is_clipped_and_reported(env: DualArmCableEnv) -> None:
    u = np.zeros(12)
    u[0] = 10.0
    obs = env.step(u)
    assert obs.status.speed_clipped and not obs.status.limit_clipped
    assert obs.command[0] == pytest.approx(np.pi)
    assert env.step(np.zeros(12)).status.speed_clipped is False


def test_joint_limit_is_clipped_and_reported() -> None:
    env = DualArmCableEnv("original", config=EnvConfig(max_joint_speed=np.pi))
    env.reset()
    # Drive the right arm's last joint (wrist3, +-2 pi) to its upper limit; nothing else moves.
    u = np.zeros(12)
    u[11] = np.pi
    hit = None
    for _ in range(60):
        obs = env.step(u)
        assert env.data.act[11] <= env.index.joint_range[11, 1] - env.config.joint_limit_margin + 1e-9
        if obs.status.joint_limit:
            hit = obs
            break
    assert hit is not None and hit.status.limit_clipped
    assert hit.status.failure == "joint_limit"


def test_overextension_is_detected(env: DualArmCableEnv) -> None:
    twists = np.zeros((2, 6))
    twists[0, 0], twists[1, 0] = -0.3, 0.3  # grippers apart along x
    failures: set[str] = set()
    for _ in range(40):
        failures.update(env.step(env.twist_to_command(twists)).status.failures)
        if failures:
            break
    assert "overextended" in failures


def test_table_contact_is_detected(env: DualArmCableEnv) -> None:
    twists = np.zeros((2, 6))
    twists[:, 2] = -0.3  # both grippers straight down
    status = None
    for _ in range(60):
        status = env.step(env.twist_to_command(twists)).status
        if status.table_contact:
            break
    assert status is not None and status.table_contact and status.failure == "table_contact"


def test_arm_contact_is_detected(env: DualArmCableEnv) -> None:
    twists = np.zeros((2, 6))
    twists[0, 0], twists[1, 0] = 0.25, -0.25  # grippers towards each other
    status = None
    for _ in range(60):
        status = env.step(env.twist_to_command(twists)).status
        if status.arm_contact:
            break
    assert status is not None and status.arm_contact


def test_divergence_raises_and_is_kept_as_status(env: DualArmCableEnv) -> None:
    env.data.qvel[env.index.cable_dof] = 1e8
    with pytest.raises(SimulationDivergedError, match="diverged"):
        env.step(np.zeros(12))
    assert env.last_observation is not None and env.last_observation.status.diverged


def test_twist_command_moves_grippers_the_right_way(env: DualArmCableEnv) -> None:
    before = env.grip_positions()
    twists = np.zeros((2, 6))
    twists[:, 2] = 0.1
    for _ in range(4):
        env.step(env.twist_to_command(twists))
    moved = env.grip_positions() - before
    np.testing.assert_allclose(moved[:, 2], 0.02, atol=0.004)
    assert np.abs(moved[:, :2]).max() < 0.004


def test_env_config_validation() -> None:
    with pytest.raises(ConfigError, match="max_joint_speed"):
        EnvConfig(max_joint_speed=4.0)
    with pytest.raises(ConfigError, match="multiple"):
        EnvConfig(control_period=0.0512)


@pytest.mark.parametrize("name", sorted(CABLES))
def test_held_end_is_a_clamp_at_rest(name: str) -> None:
    # The weld holds the right end's tip site on the gripper's site, frames aligned: at rest the
    # error must be far below the 1 mm and 1 deg a clamp allows (issue 10).
    env = DualArmCableEnv(name)
    obs = env.reset()
    m, d = env.model, env.data
    tip = d.site_xmat[m.site("cable/tip").id].reshape(3, 3)
    grip = d.site_xmat[m.site("right/grip_site").id].reshape(3, 3)
    turn = np.degrees(np.arccos(np.clip((np.trace(tip.T @ grip) - 1) / 2, -1.0, 1.0)))
    assert obs.end_gap < 1e-3
    assert turn < 1.0


@pytest.mark.parametrize("name", ["original", "shorter", "real_original", "real_longer"])
def test_held_ends_stay_in_their_grippers_in_fast_motion(name: str) -> None:
    # Random joint velocities up to the 180 deg/s limit, re-drawn every 2 steps, until a failure.
    env = DualArmCableEnv(name)
    gaps = []
    for episode in range(3):
        env.reset(seed=episode, perturb=1.0)
        rng = np.random.default_rng(episode)
        for k in range(60):
            if k % 2 == 0:
                u = rng.uniform(-np.pi, np.pi, 12)
            obs = env.step(u)
            gaps.append(obs.end_gap)
            if not obs.status.ok:
                break
    assert len(gaps) >= 6  # at least two control periods of motion per episode on average
    assert max(gaps) < 0.005


@pytest.mark.parametrize("name", sorted(CABLES))
def test_full_speed_commands_never_diverge_before_a_failure(name: str) -> None:
    # Bang-bang commands at the 180 deg/s limit on every joint, re-drawn every 3 steps: the cell
    # ends such an episode quickly with a failure status (contact, overextension, limits), but
    # the physics must stay finite up to that point.
    env = DualArmCableEnv(name)
    for episode in range(3):
        env.reset(seed=episode, perturb=1.0)
        rng = np.random.default_rng(episode)
        for k in range(100):
            if k % 3 == 0:
                u = rng.choice([-1.0, 1.0], 12) * np.pi
            obs = env.step(u)  # raises SimulationDivergedError on divergence
            assert np.isfinite(obs.positions).all()
            if not obs.status.ok:
                break
        assert obs.status.failure in ("overextended", "table_contact", "arm_contact", "joint_limit")


def test_a_fast_cable_joint_runs_a_finer_step_and_everything_is_restored() -> None:
    from dloshape import SceneConfig

    ends = []
    for scene in (SceneConfig(), SceneConfig(taut_joint_speed=1e9)):  # the second never refines
        env = DualArmCableEnv("original", config=EnvConfig(scene=scene))
        env.reset()
        # reset's settling ran at ten times the damping; the physical damping is back
        assert env.model.dof_damping[env.index.cable_dof] == pytest.approx(np.repeat(env.cable.joint_dampings, 3))
        start = env.data.time
        env.data.qvel[env.index.cable_dof[3]] = 80.0  # a joint snapping round, above 40 rad/s
        obs = env.step(np.zeros(12))
        assert env.model.opt.timestep == scene.timestep
        assert env.data.time - start == pytest.approx(env.control_period, abs=0.5 * scene.timestep)
        assert np.isfinite(obs.positions).all()
        ends.append(obs.positions)
    assert np.abs(ends[0] - ends[1]).max() > 1e-9  # the finer step did run


def test_taut_timestep_must_divide_the_timestep() -> None:
    from dloshape import SceneConfig

    with pytest.raises(ConfigError, match="taut_timestep"):
        EnvConfig(scene=SceneConfig(taut_timestep=0.0003))
    with pytest.raises(ConfigError, match="taut_timestep"):
        EnvConfig(scene=SceneConfig(taut_timestep=0.0))


def test_grip_positions_at_joints_is_forward_kinematics_without_moving_the_cell(env: DualArmCableEnv) -> None:
    now = env.joint_positions()
    moved = now + 0.2
    track = env.grip_positions_at(np.stack([now, moved]))
    np.testing.assert_allclose(track[0], env.grip_positions(), atol=1e-9)
    assert np.linalg.norm(track[1] - track[0], axis=-1).min() > 0.01
    np.testing.assert_array_equal(env.joint_positions(), now)
