"""One contract over every registered model, plus the paper's parameter and FLOP counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from dloshape import ConfigError
from dloshape.experiments.presets import PAPER_TABLE1
from dloshape.models import MODELS, ModelSpec, Normalization, build_model
from dloshape.models.flops import count_flops, lstm_flops
from dloshape.models.timeseries import TimeSeriesBiLSTM


def _spec(name: str, state: str = "pos", nodes: int = 6) -> ModelSpec:
    return ModelSpec(name, state, 3 if name == "timeseries" else 1, nodes, hidden=16, layers=1)


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("state", ["pos", "pos-vel"])
def test_every_model_keeps_the_contract(name: str, state: str) -> None:
    torch.manual_seed(0)
    spec = _spec(name, state)
    model = build_model(spec)
    d = spec.dim
    states, commands = torch.randn(4, spec.history, 6, d), torch.randn(4, spec.history, 12)
    out = model(states, commands)
    assert out.shape == (4, 6, d) and torch.isfinite(out).all()
    assert isinstance(model.head, nn.Linear) and model.head.out_features in (d, 6 * d)
    # The output is the last state plus a change the network predicts (the head is last).
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    np.testing.assert_allclose(model(states, commands).detach(), states[:, -1].detach(), atol=1e-6)
    rollout = model.rollout(states, torch.randn(4, spec.history + 2, 12), 3)
    assert rollout.shape == (4, 3, 6, d)
    with pytest.raises(ConfigError, match="shape"):
        model.check_inputs(torch.randn(4, spec.history, 7, d), commands)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_gradients_reach_every_parameter(name: str) -> None:
    model = build_model(_spec(name))
    spec = model.spec
    loss = model(torch.randn(2, spec.history, 6, 3), torch.randn(2, spec.history, 12)).pow(2).sum()
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_normalization_is_applied_and_carried() -> None:
    model = build_model(_spec("timeseries"))
    rng = np.random.default_rng(0)
    states = rng.normal(size=(3, 10, 6, 3))
    norm = Normalization.fit(states, rng.normal(size=(3, 10, 12)))
    model.set_normalization(norm)
    back = model.normalization()
    np.testing.assert_allclose(back.state_mean, states.reshape(-1, 6, 3).mean(0), rtol=1e-5)
    np.testing.assert_allclose(back.delta_std, np.diff(states, axis=1).reshape(-1, 6, 3).std(0), rtol=1e-5)
    with pytest.raises(ConfigError, match=r"\(6, 3\)"):
        model.set_normalization(Normalization.identity(5, 3))


def test_chain_models_refuse_a_history() -> None:
    for name in ("chain-bilstm", "in-bilstm", "transformer"):
        with pytest.raises(ConfigError, match="single-step"):
            build_model(ModelSpec(name, "pos", 5, 24))


def test_unknown_model() -> None:
    with pytest.raises(ConfigError, match="unknown model"):
        build_model(ModelSpec("gru", "pos", 1, 24))


@pytest.mark.parametrize(("state", "history"), [k[1:] for k in PAPER_TABLE1 if k[0] == "timeseries"])
def test_timeseries_parameters_match_table1(state: str, history: int) -> None:
    model = build_model(ModelSpec("timeseries", state, history, 24))
    params = sum(p.numel() for p in model.parameters()) / 1e6
    paper = PAPER_TABLE1[("timeseries", state, history)].params_m
    assert abs(params - paper) / paper < 0.01, (params, paper)


def test_real_preset_architecture() -> None:
    model = build_model(ModelSpec("timeseries", "pos", 5, 7, hidden=128, layers=3))
    assert isinstance(model, TimeSeriesBiLSTM) and model.lstm.num_layers == 3 and model.lstm.hidden_size == 128


def _analytic_timeseries_flops(state: str, history: int, nodes: int = 24, hidden: int = 150) -> int:
    d = 3 if state == "pos" else 6
    inp = nodes * d + 12
    lstm = 2 * history * 2 * 4 * hidden * (inp + hidden) + 2 * history * 2 * 4 * hidden * (2 * hidden + hidden)
    return lstm + 2 * history * 2 * hidden * nodes * d


@pytest.mark.parametrize(("state", "history"), [("pos", 1), ("pos", 5), ("pos-vel", 3), ("pos-vel", 7)])
def test_flop_counter_matches_the_analytic_count(state: str, history: int) -> None:
    model = build_model(ModelSpec("timeseries", state, history, 24))
    assert count_flops(model) == _analytic_timeseries_flops(state, history)


def test_flops_match_the_paper_for_type2() -> None:
    for history, paper in ((1, 1.7e6), (5, 8.5e6)):
        flops = count_flops(build_model(ModelSpec("timeseries", "pos", history, 24)))
        assert abs(flops - paper) / paper < 0.02


def test_lstm_flops_formula() -> None:
    lstm = nn.LSTM(10, 20, num_layers=2, bidirectional=False, batch_first=True)
    assert lstm_flops(lstm, batch=3, steps=4) == 3 * 4 * 2 * 4 * 20 * ((10 + 20) + (20 + 20))


def test_linear_flops_are_counted() -> None:
    model = build_model(ModelSpec("chain-bilstm", "pos", 1, 24))
    # LSTM over 24 nodes, 2 layers, 196 units, both directions, plus the per-node head.
    lstm = 24 * 2 * 2 * 4 * 196 * ((15 + 196) + (392 + 196))
    assert count_flops(model) == lstm + 24 * 2 * 392 * 3


def test_flops_do_not_depend_on_train_or_eval_mode() -> None:
    model = build_model(ModelSpec("transformer", "pos", 1, 24))
    train_flops = count_flops(model)
    model.eval()
    assert count_flops(model) == train_flops > 100e6 and not model.training
