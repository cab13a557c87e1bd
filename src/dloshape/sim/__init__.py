"""The simulated dual-arm cable cell (MuJoCo)."""

from __future__ import annotations

import os

# MuJoCo chooses its OpenGL backend at import time. Without a display, default to EGL (Mesa's
# software EGL works on CPU-only machines); a user's own MUJOCO_GL always wins.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from dloshape.sim.cable import CABLES, CableSpec, cable_table
from dloshape.sim.env import DEFAULT_COMMAND_BOUND, N_JOINTS, DualArmCableEnv, EnvConfig, Observation, Status
from dloshape.sim.scene import SceneConfig

__all__ = ["CABLES", "DEFAULT_COMMAND_BOUND", "N_JOINTS", "CableSpec", "DualArmCableEnv", "EnvConfig", "Observation",
           "SceneConfig", "Status", "cable_table"]
