"""Issue 13: the MPC, the Jacobian servo and the online learner take a device and a dtype.

No GPU here: the switch is exercised on the CPU (float64 against float32, the same code path a CUDA
device takes: tensors made on the configured device, costs brought back), and a device the machine
lacks is refused in one line before anything runs.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from dloshape import ConfigError
from dloshape.control.loop import TrialConfig
from dloshape.control.mpc import MPC, MPCConfig
from dloshape.control.online import OnlineLearner
from dloshape.models import load_model
from dloshape.models.fast import EagerPredictor
from dloshape.pretrained import default_checkpoint


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return load_model(default_checkpoint())


def _inputs(model):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    m, n = model.spec.history, model.spec.nodes
    line = np.stack([np.linspace(-0.2, 0.2, n), np.full(n, -0.15), np.full(n, 0.35)], axis=1)
    states = np.repeat(line[None], m, axis=0) + rng.normal(0, 1e-3, (m, n, 3))
    return states, np.zeros((m - 1, 12)), line + np.array([0.0, 0.05, 0.0])


def test_the_mpc_in_float64_scores_candidates_as_float32_does(model) -> None:  # type: ignore[no-untyped-def]
    states, past, target = _inputs(model)
    m = model.spec.history
    double = copy.deepcopy(model).to(torch.float64)
    mpc32 = MPC(EagerPredictor(model), m, target, 0.47, MPCConfig())
    mpc64 = MPC(EagerPredictor(double), m, target, 0.47, MPCConfig(), device="cpu", dtype=torch.float64)
    candidates = np.random.default_rng(1).uniform(-0.3, 0.3, (16, mpc32.dim))
    costs = [mpc.evaluate(torch.as_tensor(states, dtype=mpc.dtype)[None], torch.as_tensor(past, dtype=mpc.dtype)[None],
                          candidates) for mpc in (mpc32, mpc64)]
    np.testing.assert_allclose(costs[1], costs[0], rtol=1e-4)
    u = mpc64.step(states, past)
    assert u.shape == (12,) and np.isfinite(u).all() and np.abs(u).max() <= MPCConfig().command_bound
    with pytest.raises(ConfigError, match="floating-point"):
        MPC(EagerPredictor(model), m, target, 0.47, dtype=torch.int32)


def test_the_online_learner_follows_its_models_device_and_dtype(model) -> None:  # type: ignore[no-untyped-def]
    states, past, _ = _inputs(model)
    double = copy.deepcopy(model).to(torch.float64)
    learner = OnlineLearner(double)
    assert learner.dtype == torch.float64 and learner.device.type == "cpu"
    commands = np.concatenate([past, np.zeros((1, 12))])
    before = [p.detach().clone() for p in double.head.parameters()]
    result = learner.update(states, commands, states[-1] + 1e-3)
    after = list(double.head.parameters())
    assert np.isfinite(result.loss) and any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    with pytest.raises(ConfigError, match="move it first"):
        OnlineLearner(copy.deepcopy(model), dtype=torch.float64)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_device_this_machine_lacks_is_refused_in_one_line(model) -> None:  # type: ignore[no-untyped-def]
    target = _inputs(model)[2]
    with pytest.raises(ConfigError, match="CUDA is not available"):
        TrialConfig(device="cuda")
    with pytest.raises(ConfigError, match="CUDA is not available"):
        MPC(EagerPredictor(model), model.spec.history, target, 0.47, device="cuda")
    with pytest.raises(ConfigError, match="unknown device"):
        TrialConfig(device="gpu")
    from dloshape.control.servo import JacobianServo

    states = _inputs(model)[0]
    with pytest.raises(ConfigError, match="CUDA is not available"):
        JacobianServo(EagerPredictor(model), model.spec.history, target, states, device="cuda")
