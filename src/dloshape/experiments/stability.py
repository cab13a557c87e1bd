"""The Appendix's stability check over a cable's target set (``dloshape stability``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.control.interpolate import resample_nodes
from dloshape.control.stability import target_stability
from dloshape.core import DEFAULT_COMMAND_BOUND
from dloshape.experiments.targets import TARGETS_PER_CABLE, make_target
from dloshape.models.base import DynamicsModel

__all__ = ["TargetStability", "target_set_stability"]


@dataclass(frozen=True)
class TargetStability:
    target: int
    spectral_radius: float  # the smallest max |lambda| over the searched commands (Eq. 9-10)
    stable: bool  # below 1: locally asymptotically stable at that target


def target_set_stability(model: DynamicsModel, cable: CableSpec, targets: int = TARGETS_PER_CABLE,
                         bound: float | None = None, seed: int = 0) -> Iterator[TargetStability]:
    """The check at each of the cable's first ``targets`` target shapes, one at a time (on the model's
    node count: a cable of another n is interpolated), at rest; ``bound``: epsilon (default: the MPC's)."""
    spec = model.spec
    for k in range(targets):
        target = make_target(cable, k).positions
        if cable.n_nodes != spec.nodes:
            target = resample_nodes(target, spec.nodes)
        state = target if spec.dim == 3 else np.concatenate([target, np.zeros_like(target)], axis=-1)
        result = target_stability(model, state, bound or DEFAULT_COMMAND_BOUND, seed=seed)
        yield TargetStability(k, result.spectral_radius, result.stable)
