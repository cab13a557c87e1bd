"""The online learner: it adapts the head only, and it guards against divergence (``dloshape.control.online``)."""

from __future__ import annotations

import numpy as np
import torch

from dloshape.control.online import OnlineConfig, OnlineLearner
from tests.control.toys import small_model


def test_online_learning_moves_only_the_head_and_resets() -> None:
    model = small_model()
    frozen = {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("head.")}
    learner = OnlineLearner(model, OnlineConfig(lr=1e-2))
    head0 = model.head.weight.detach().clone()
    rng = np.random.default_rng(0)
    for _ in range(3):
        r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), rng.normal(size=(6, 3)))
        assert not r.restored and np.isfinite(r.loss)
    assert (model.head.weight - head0).abs().max() > 0
    for k, v in model.state_dict().items():
        if not k.startswith("head."):
            assert torch.equal(v, frozen[k]), k
    learner.reset()
    assert torch.equal(model.head.weight, head0)


def test_online_learning_guards_against_divergence() -> None:
    model = small_model()
    learner = OnlineLearner(model, OnlineConfig(lr=1e-3))
    rng = np.random.default_rng(0)
    for _ in range(6):
        learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), rng.normal(size=(6, 3)))
    good = model.head.weight.detach().clone()
    r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), np.full((6, 3), 1e6))
    assert r.restored and r.reason == "exploding residual" and learner.restorations == 1
    assert torch.equal(model.head.weight, good)
    r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), np.full((6, 3), np.nan))
    assert r.restored and r.reason == "non-finite residual"
