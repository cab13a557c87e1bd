"""The real cell's arm kinematics: the simulator's, at the measured joints, so the end servo runs there."""

from __future__ import annotations

import numpy as np
import pytest

from dloshape.cells.real import RealCell
from dloshape.cells.standin import SimArms
from dloshape.errors import ConfigError
from dloshape.robots.safety import SafeArm, SafetyConfig
from dloshape.sim import CABLES, DualArmCableEnv
from dloshape.sim.kinematics import ArmKinematics
from dloshape.sim.scene import build_scene


def _cell(arms: SimArms, kinematics: ArmKinematics | None) -> RealCell:
    env = arms.env
    left, right = (SafeArm(arms.driver(side), env.index.joint_range[6 * k: 6 * k + 6], SafetyConfig(), side)
                   for k, side in enumerate(("left", "right")))
    return RealCell(left, right, lambda: env.last_observation.positions if env.last_observation else None,
                    CABLES["original"], control_period=env.control_period, wait=lambda _dt: arms.tick(),
                    kinematics=kinematics)


def _kinematics() -> ArmKinematics:
    model, index = build_scene(CABLES["original"])
    margin = SafetyConfig().limit_margin
    return ArmKinematics(model, index, index.joint_range[:, 0] + margin, index.joint_range[:, 1] - margin)


def test_the_real_cells_kinematics_at_the_measured_joints_are_the_simulators() -> None:
    env = DualArmCableEnv("original")
    env.reset(seed=3)
    arms = SimArms(env)
    cell = _cell(arms, _kinematics())
    rng = np.random.default_rng(0)
    for _ in range(3):  # wherever the arms are: a few random moves
        cell.step(rng.uniform(-0.2, 0.2, 12))
        points, frames = cell.grip_frames()
        np.testing.assert_allclose(points, env.grip_positions_at(env.joint_positions())[0], atol=1e-12)
        # the simulator's own frames are those of its last physics substep's start (MuJoCo computes the
        # kinematics before it integrates): one physics substep old, a fraction of a millimetre
        np.testing.assert_allclose(frames, env.grip_frames()[1], atol=1e-3)
        twists = rng.normal(0, 0.05, (2, 6))
        np.testing.assert_allclose(cell.twist_to_command(twists), env.twist_to_command(twists), rtol=1e-2, atol=1e-3)
    cell.close()


def test_the_end_servo_holds_a_target_through_the_real_cells_safety_layer() -> None:
    from dloshape.control.loop import default_trial, run_trial
    from dloshape.experiments.targets import rigid_target
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint

    env = DualArmCableEnv("original")
    env.reset()
    arms = SimArms(env)
    cell = _cell(arms, _kinematics())
    target = rigid_target(CABLES["original"], 2).positions
    start = cell.observe()
    result = run_trial(cell, load_model(default_checkpoint()), target,
                       default_trial("ends", time_limit=20.0, tolerance=0.018, hold=1.0), start=start)
    assert result.success and result.failure is None, (result.failure, result.final_error_m)
    assert np.all(arms.pending == 0)  # the arms stopped at the end
    cell.close()


def test_a_real_cell_without_kinematics_says_what_to_run_instead() -> None:
    env = DualArmCableEnv("original")
    env.reset()
    cell = _cell(SimArms(env), None)
    cell.observe()
    with pytest.raises(ConfigError, match=r"without the arms' kinematics.*--method mpc"):
        cell.grip_frames()
    cell.close()
