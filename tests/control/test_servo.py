"""The baselines (Jacobian servo, oracle) and the protocol options of a trial (hold, latency, noise)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dloshape import CABLES, ConfigError, DualArmCableEnv
from dloshape.control.loop import Method, TrialConfig, run_trial
from dloshape.control.servo import JacobianConfig, JacobianServo, JointServo
from dloshape.core import Observation
from dloshape.experiments.targets import make_target, start_trial
from dloshape.models import load_model
from dloshape.models.fast import make_fast
from dloshape.pretrained import default_checkpoint


class Recording:
    """A cell that passes everything to the simulator and keeps the commands it was given."""

    def __init__(self, env: DualArmCableEnv):
        self.env, self.commands = env, []

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.env, name)

    def step(self, command: np.ndarray) -> Observation:
        self.commands.append(np.array(command))
        return self.env.step(command)


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return load_model(default_checkpoint())


def test_methods_include_the_baselines() -> None:
    assert Method.parse("jacobian") == Method(controller="jacobian")
    assert Method.parse("jacobian+i") == Method(interpolate=True, controller="jacobian")
    assert str(Method.parse("oracle")) == "oracle"
    for bad in ("oracle+ol", "jacobian+ol", "pid"):
        with pytest.raises(ConfigError, match="method must be one of"):
            Method.parse(bad)


def test_the_oracle_reaches_a_target_by_its_recorded_joints(model) -> None:  # type: ignore[no-untyped-def]
    env = DualArmCableEnv("original")
    start = start_trial(env, 0)
    target = make_target(CABLES["original"], 0)
    result = run_trial(env, model, target.positions, TrialConfig(method="oracle", time_limit=20.0, tolerance=0.02),
                       start=start, target_joints=target.joint_positions)
    assert result.success and result.errors[-1] < 0.02 < result.errors[0]
    assert result.time_to_threshold_s == pytest.approx(result.time_s)  # no hold: success at the first time below
    with pytest.raises(ConfigError, match="recorded with the target"):
        run_trial(env, model, target.positions, TrialConfig(method="oracle"), start=start)


def test_hold_needs_the_error_below_tolerance_for_that_long(model) -> None:  # type: ignore[no-untyped-def]
    env = DualArmCableEnv("original")
    target = make_target(CABLES["original"], 0)
    runs = [run_trial(env, model, target.positions, TrialConfig(method="oracle", time_limit=20.0, tolerance=0.02,
                                                               hold=hold),
                      start=start_trial(env, 0), target_joints=target.joint_positions) for hold in (0.0, 1.0)]
    assert runs[0].success and runs[1].success
    assert runs[1].time_to_threshold_s == runs[0].time_to_threshold_s  # the same motion reaches e at the same time
    assert runs[1].time_s >= runs[1].time_to_threshold_s + 1.0 - 1e-9  # then held it for 1 s
    last = round(1.0 / env.control_period) + 1
    assert max(runs[1].errors[-last:]) < 0.02


def test_latency_acts_on_measurements_k_steps_old(model) -> None:  # type: ignore[no-untyped-def]
    env = DualArmCableEnv("original")
    target = make_target(CABLES["original"], 0)
    cells = []
    for latency in (0, 3):
        cell = Recording(env)
        run_trial(cell, model, target.positions, TrialConfig(method="oracle", time_limit=0.5, latency=latency),
                  start=start_trial(env, 0), target_joints=target.joint_positions)
        cells.append(cell)
    fresh, stale = (np.stack(c.commands) for c in cells)
    # The oracle's command depends only on the joints it sees: with K = 3 the first four commands all
    # come from the start, and later ones are those of a controller three steps behind.
    assert np.allclose(stale[:4], fresh[0]) and not np.allclose(fresh[1], fresh[0])
    assert not np.allclose(stale, fresh)


def test_noise_reaches_the_controller_not_the_verdict(model) -> None:  # type: ignore[no-untyped-def]
    env = DualArmCableEnv("original")
    target = make_target(CABLES["original"], 0).positions
    start = start_trial(env, 0)
    true_error = float(np.sqrt(((start.positions - target) ** 2).sum(-1).mean()))
    runs = []
    for noise, seed in ((0.0, 0), (0.01, 0), (0.01, 0), (0.01, 1)):
        cell = Recording(env)
        result = run_trial(cell, model, target, TrialConfig(method="jacobian", time_limit=0.2, noise=noise,
                                                            noise_seed=seed), start=start_trial(env, 0))
        assert result.errors[0] == pytest.approx(true_error)  # judged on the cell's own observation
        runs.append(np.stack(cell.commands))
    assert not np.allclose(runs[0], runs[1])  # the controller saw the noise
    np.testing.assert_array_equal(runs[1], runs[2])  # seeded: reproducible
    assert not np.allclose(runs[1], runs[3])


def test_the_initial_jacobian_is_the_models_local_linearisation(model) -> None:  # type: ignore[no-untyped-def]
    env = DualArmCableEnv("original")
    start = start_trial(env, 0)
    m = model.spec.history
    states = np.repeat(start.positions[None], m, axis=0)
    predict = make_fast(model)
    servo = JacobianServo(predict, m, start.positions, states, JacobianConfig(probe=0.01))
    u = np.random.default_rng(0).uniform(-0.01, 0.01, 12)

    def predicted(command: np.ndarray) -> np.ndarray:
        commands = np.zeros((1, m, 12))
        commands[0, -1] = command
        with torch.no_grad():
            return predict(torch.as_tensor(states[None], dtype=torch.float32),
                           torch.as_tensor(commands, dtype=torch.float32)).numpy()[0].reshape(-1)

    linear = servo.jacobian @ u
    np.testing.assert_allclose(predicted(u) - predicted(np.zeros(12)), linear, atol=0.05 * np.abs(linear).max())
    # At the target the servo commands nothing; elsewhere its step lowers the linear model's error.
    assert np.allclose(servo.step(start.positions), 0)
    away = start.positions + 0.01
    step = servo.step(away)
    assert np.linalg.norm(away.reshape(-1) + servo.jacobian @ step - start.positions.reshape(-1)) \
        < np.linalg.norm(away - start.positions)


def test_broyden_makes_the_jacobian_explain_the_last_step() -> None:
    servo = JointServo(np.zeros(12))  # (the oracle needs only its target)
    assert np.allclose(servo.step(np.full(12, 1.0)), -0.3)  # clipped to epsilon
    jac = JacobianServo.__new__(JacobianServo)
    jac.config = dataclasses.replace(JacobianConfig(), broyden=1.0)
    jac.jacobian = np.random.default_rng(1).normal(size=(72, 12))
    jac.updates = 0
    before, after = np.zeros((24, 3)), np.random.default_rng(2).normal(size=(24, 3)) * 0.01
    u = np.random.default_rng(3).uniform(-0.3, 0.3, 12)
    jac.learn(before, u, after)
    np.testing.assert_allclose(jac.jacobian @ u, (after - before).reshape(-1))  # the secant condition
    jac.learn(before, np.full(12, 1e-4), after)  # too small a command to learn from
    assert jac.updates == 1
