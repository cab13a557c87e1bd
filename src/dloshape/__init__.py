"""dloshape: data-driven 3D shape control of deformable linear objects held by a dual-arm robot.

Quick use::

    from dloshape import CABLES, DualArmCableEnv
    env = DualArmCableEnv(CABLES["original"], seed=0)
    obs = env.reset()
    obs = env.step(u)  # u: (12,) joint velocities, left arm (UR5e) then right arm (RB5-850E)

With Gymnasium installed, ``import dloshape`` also registers ``dloshape/CableShape-v0``
(:mod:`dloshape.envs`) for ``gymnasium.make``, without loading MuJoCo.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from dloshape.errors import ConfigError, DataError, DloShapeError, SimulationDivergedError

if TYPE_CHECKING:
    from dloshape.cable_spec import CableSpec
    from dloshape.sim import CABLES, DualArmCableEnv, EnvConfig, Observation, SceneConfig, Status

# Every name but the errors is imported on first use (PEP 562), so that ``import dloshape.control``
# (or models, or train) loads no more than it needs: the simulator's names load MuJoCo.
_LAZY = {"CableSpec": "dloshape.cable_spec", **dict.fromkeys(
    ("CABLES", "DualArmCableEnv", "EnvConfig", "Observation", "SceneConfig", "Status"), "dloshape.sim")}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dloshape' has no attribute {name!r}")


def _register_gymnasium() -> None:
    # An entry-point string only: registering loads neither the environment nor MuJoCo.
    from dloshape.registration import register_envs

    register_envs()


_register_gymnasium()

try:
    __version__ = version("dloshape")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+local"

__all__ = ["CABLES", "CableSpec", "ConfigError", "DataError", "DloShapeError", "DualArmCableEnv", "EnvConfig",
           "Observation", "SceneConfig", "SimulationDivergedError", "Status", "__version__"]
