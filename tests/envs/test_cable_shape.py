"""The Gymnasium environment: registration, spaces, the trial's rules, determinism, our MPC through it."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from dloshape import CABLES, ConfigError, DualArmCableEnv  # noqa: E402
from dloshape.envs import CABLE_SHAPE_ID, GymCell  # noqa: E402
from dloshape.envs.cable_shape import CableShapeEnv  # noqa: E402
from dloshape.experiments.targets import make_target, start_trial  # noqa: E402


@pytest.fixture(scope="module")
def target() -> np.ndarray:
    return make_target(CABLES["original"], 0).positions


def test_import_dloshape_registers_the_env_without_loading_mujoco() -> None:
    code = ("import sys, dloshape, gymnasium; "
            f"print({CABLE_SHAPE_ID!r} in gymnasium.registry, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.split() == ["True", "False"]


def test_gymnasium_make_imports_the_package_itself() -> None:
    # Gymnasium's own "module:id" form: gymnasium imports dloshape, then makes the env
    code = f"import gymnasium; env = gymnasium.make('dloshape:{CABLE_SHAPE_ID}', target=0); print(env.spec.id)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == CABLE_SHAPE_ID


def test_the_env_passes_gymnasiums_checker(target: np.ndarray) -> None:
    env = gym.make(CABLE_SHAPE_ID, target=target, start="random", render_mode="rgb_array", width=64, height=48)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # Unbounded node positions and velocities (as gymnasium-robotics' own goal envs) are the only remarks
    remarks = {str(w.message) for w in caught}
    assert all("infinity" in r for r in remarks), remarks
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8 and image.std() > 0
    env.close()


def test_spaces_follow_the_goal_conditioned_convention(target: np.ndarray) -> None:
    env = CableShapeEnv(target=target, command_bound=0.2)
    n = env.cell.n_nodes
    assert env.action_space.shape == (12,) and np.all(env.action_space.high == 0.2)
    assert np.all(env.action_space.low == -0.2)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (6 * n + 12,) and obs["achieved_goal"].shape == (3 * n,)
    np.testing.assert_array_equal(obs["desired_goal"], target.ravel())
    home = DualArmCableEnv("original").reset()
    np.testing.assert_allclose(obs["achieved_goal"].reshape(n, 3), home.positions)
    np.testing.assert_allclose(obs["observation"][-12:], home.joint_positions)
    rmse = float(np.sqrt(((home.positions - target) ** 2).sum(-1).mean()))
    assert info["error"] == pytest.approx(rmse) and not info["is_success"] and info["failure"] is None
    # an action beyond the box is clipped to it
    _, _, _, _, info = env.step(np.full(12, 5.0))
    assert np.abs(info["command"]).max() <= 0.2 + 1e-12


def test_compute_reward_is_vectorised_and_matches_the_step_reward(target: np.ndarray) -> None:
    for reward_type in ("dense", "sparse"):
        env = CableShapeEnv(target=target, reward_type=reward_type)
        env.reset(seed=0)
        env.action_space.seed(1)
        achieved, rewards = [], []
        for _ in range(5):
            obs, reward, _, _, info = env.step(env.action_space.sample())
            achieved.append(obs["achieved_goal"])
            rewards.append(reward)
            assert reward == (-info["error"] if reward_type == "dense" else -float(info["error"] >= env.tolerance))
        batch = env.compute_reward(np.stack(achieved), np.stack([obs["desired_goal"]] * 5), {})
        assert batch.shape == (5,)
        np.testing.assert_allclose(batch, rewards)
    # relabelled with its own achieved goal, a step is a success: sparse 0, dense 0
    goals = np.stack(achieved)
    np.testing.assert_array_equal(env.compute_reward(goals, goals, {}), np.zeros(5))
    far = goals + 1.0
    np.testing.assert_array_equal(env.compute_reward(goals, far, {}), -np.ones(5))


def test_reset_seed_makes_the_episode_repeat() -> None:
    def episode(seed: int) -> list[np.ndarray]:
        env = CableShapeEnv(target="random", start="random")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        seen = [obs["desired_goal"], obs["observation"]]
        for _ in range(5):
            obs, *_ = env.step(env.action_space.sample())
            seen.append(obs["observation"])
        return seen

    a, b, c = episode(3), episode(3), episode(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.allclose(a[0], c[0]) and not np.allclose(a[1], c[1])


def test_a_held_success_terminates_after_the_hold() -> None:
    start = DualArmCableEnv("original").reset()
    env = CableShapeEnv(target=start.positions + 0.001, hold=0.1)  # hold: 2 more observations below e
    _, info = env.reset(seed=0)
    assert not info["is_success"]
    flags = [env.step(np.zeros(12))[2] for _ in range(2)]
    assert flags == [False, True]
    with pytest.raises(ConfigError, match="ended"):
        env.step(np.zeros(12))


def test_time_limit_truncates_and_a_failure_terminates(target: np.ndarray) -> None:
    env = CableShapeEnv(target=target, time_limit=0.2)
    env.reset(seed=0)
    ends = [env.step(np.zeros(12))[2:4] for _ in range(4)]
    assert ends == [(False, False)] * 3 + [(False, True)]
    # the grippers driven apart along the cable: overextension (a failure) ends the episode
    env = CableShapeEnv(target=target, command_bound=1.0)
    env.reset(seed=0)
    cell = env.cell
    for _ in range(400):
        grips = cell.grip_positions()
        apart = (grips[1] - grips[0]) / np.linalg.norm(grips[1] - grips[0])
        u = cell.twist_to_command(np.array([[*(-0.3 * apart), 0, 0, 0], [*(0.3 * apart), 0, 0, 0]]))
        _, _, terminated, truncated, info = env.step(u)
        if terminated:
            break
    assert terminated and not truncated and not info["is_success"]
    assert info["failure"] in ("overextended", "joint_limit", "table_contact", "arm_contact")
    assert info["status"][info["failure"]]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"reward_type": "shaped"}, "reward_type"), ({"tolerance": 0}, "tolerance"), ({"hold": 80.0}, "hold"),
    ({"target": np.zeros((3, 3))}, "shape"), ({"target": "nearest"}, "target"), ({"target": -1}, "target"),
    ({"start": "far"}, "start"), ({"start": -2}, "start"),
    ({"render_mode": "human"}, "render_mode"), ({"command_bound": -1}, "command_bound")])
def test_bad_arguments_are_one_line_errors(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as err:
        CableShapeEnv(**kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_the_default_mpc_reaches_the_target_through_the_gym_interface_as_through_control() -> None:
    from dloshape.control.loop import TrialConfig, run_trial
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint, demo_target

    model = load_model(default_checkpoint())
    target = np.load(demo_target())
    config = TrialConfig(time_limit=30.0)  # the default controller (hold MPC, settle gate), the demo's limit
    cell = DualArmCableEnv("original")
    direct = run_trial(cell, model, target, config, start=start_trial(cell, 0))
    env = gym.make(CABLE_SHAPE_ID, target=target, start=0, time_limit=config.time_limit, tolerance=config.tolerance)
    gym_cell = GymCell(env)
    first = gym_cell.reset(seed=0)
    through_gym = run_trial(gym_cell, model, target, config, start=first)
    assert direct.success and through_gym.success
    assert through_gym.steps == direct.steps
    np.testing.assert_allclose(through_gym.errors, direct.errors, rtol=0, atol=1e-12)
    # the environment judged the same step a success: its episode ended there
    assert env.unwrapped._ended
    with pytest.raises(ConfigError, match="ended"):
        env.step(np.zeros(12))
