"""The bundled model and demo target (``dloshape.pretrained``)."""

from __future__ import annotations


def test_bundled_model_loads_and_matches_its_card() -> None:
    import numpy as np
    import torch

    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint, demo_target

    model = load_model(default_checkpoint(), nodes=24, state="pos")
    assert model.spec.history == 5 and sum(p.numel() for p in model.parameters()) == 933672
    assert model.checkpoint is not None and model.checkpoint.fps == 20.0
    assert "optimizer" not in torch.load(default_checkpoint(), weights_only=True)
    assert np.load(demo_target()).shape == (24, 3)
