"""Shape control: DE-based MPC, online model updates, node-count interpolation."""

from __future__ import annotations

from dloshape.control.differential_evolution import DEConfig, differential_evolution
from dloshape.control.interpolate import interpolation_matrix, resample_nodes
from dloshape.control.mpc import MPC, MPCConfig, rollout
from dloshape.control.online import OnlineConfig, OnlineLearner

__all__ = ["MPC", "DEConfig", "MPCConfig", "OnlineConfig", "OnlineLearner", "differential_evolution",
           "interpolation_matrix", "resample_nodes", "rollout"]
