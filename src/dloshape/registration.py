"""Registration of dloshape's Gymnasium environments (optional extra ``dloshape[gym]``).

``import dloshape`` calls :func:`register_envs` when Gymnasium is installed. It registers an
entry-point string, so it loads neither the environment nor MuJoCo: ``gymnasium.make`` imports
:mod:`dloshape.envs.cable_shape` on first use. Without ``import dloshape``, Gymnasium 1.x's own form
``gymnasium.make("dloshape:dloshape/CableShape-v0")`` imports the package first. The package also
declares a ``gymnasium.envs`` entry point naming :func:`register_envs` (Gymnasium 0.26 to
0.29 loaded that group when imported; Gymnasium 1.x no longer reads it).
"""

from __future__ import annotations

__all__ = ["CABLE_SHAPE_ID", "register_envs"]

CABLE_SHAPE_ID = "dloshape/CableShape-v0"
"""The registered id of :class:`~dloshape.envs.cable_shape.CableShapeEnv`."""


def register_envs() -> None:
    """Register ``dloshape/CableShape-v0`` with Gymnasium (once; a no-op without Gymnasium)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:
        return
    if CABLE_SHAPE_ID not in registry:
        register(id=CABLE_SHAPE_ID, entry_point="dloshape.envs.cable_shape:CableShapeEnv")
