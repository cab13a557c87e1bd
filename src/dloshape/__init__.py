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
    from dloshape.sim import CABLES, CableSpec, DualArmCableEnv, EnvConfig, Observation, SceneConfig, Status

# The simulator's names load MuJoCo: they are imported on first use, so that ``import dloshape.control``
# (or models, or train) does not load the simulator.
_FROM_SIM = ("CABLES", "CableSpec", "DualArmCableEnv", "EnvConfig", "Observation", "SceneConfig", "Status")


def __getattr__(name: str) -> Any:
    if name in _FROM_SIM:
        import dloshape.sim

        return getattr(dloshape.sim, name)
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
