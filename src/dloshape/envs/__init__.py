"""Gymnasium environments of the simulated cell (optional extra ``dloshape[gym]``).

``import dloshape`` registers ``dloshape/CableShape-v0`` (:mod:`dloshape.registration`); this package
loads the environment's module (and MuJoCo) only when one of its names is used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dloshape.registration import CABLE_SHAPE_ID, register_envs

if TYPE_CHECKING:
    from dloshape.envs.cable_shape import CableShapeEnv
    from dloshape.envs.gym_cell import GymCell

__all__ = ["CABLE_SHAPE_ID", "CableShapeEnv", "GymCell", "register_envs"]


def __getattr__(name: str) -> Any:
    if name == "CableShapeEnv":
        from dloshape.envs.cable_shape import CableShapeEnv

        return CableShapeEnv
    if name == "GymCell":
        from dloshape.envs.gym_cell import GymCell

        return GymCell
    raise AttributeError(f"module 'dloshape.envs' has no attribute {name!r}")
