"""The simulated dual-arm cable cell (MuJoCo)."""

from __future__ import annotations

import os
import platform

# MuJoCo chooses its OpenGL backend at import time. Without a display, default to EGL (Mesa's
# software EGL works on CPU-only machines); a user's own MUJOCO_GL always wins.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

# MuJoCo refuses to import at all under a MUJOCO_GL it does not know, which would break every command,
# rendering or not. Such a value is kept aside here (``dloshape.sim.render`` refuses to render with it, in
# one line) and MuJoCo is imported with OpenGL disabled; the variable itself is restored after.
_MUJOCO_GL_KNOWN = {"Linux": ("glx", "egl", "osmesa"), "Windows": ("wgl",), "Darwin": ("cgl",)}
_user_gl = os.environ.get("MUJOCO_GL")
_gl = (_user_gl or "").lower().strip()
BAD_MUJOCO_GL: str | None = None
BAD_MUJOCO_GL_REASON = ""  # why BAD_MUJOCO_GL cannot render: unknown, or its library failed to load
if _gl not in ("disable", "disabled", "off", "false", "0", "enable", "enabled", "on", "true", "1", "glfw", "",
               *_MUJOCO_GL_KNOWN.get(platform.system(), ())):
    BAD_MUJOCO_GL, BAD_MUJOCO_GL_REASON = _user_gl, "unknown"
    os.environ["MUJOCO_GL"] = "disable"
try:
    try:
        import mujoco  # imported here, under the checked MUJOCO_GL
    except Exception as exc:  # a known backend whose library is missing or broken (e.g. osmesa, no libOSMesa)
        import sys

        if BAD_MUJOCO_GL is not None:
            raise
        BAD_MUJOCO_GL = os.environ.get("MUJOCO_GL", "")
        BAD_MUJOCO_GL_REASON = f"its OpenGL library did not load ({type(exc).__name__}: {str(exc).splitlines()[0]})" \
            if str(exc) else f"its OpenGL library did not load ({type(exc).__name__})"
        for name in [m for m in sys.modules if m == "mujoco" or m.startswith(("mujoco.", "OpenGL"))]:
            del sys.modules[name]  # half-imported under the broken backend
        os.environ["MUJOCO_GL"] = "disable"
        import mujoco  # noqa: F401
finally:
    if BAD_MUJOCO_GL is not None:
        os.environ["MUJOCO_GL"] = BAD_MUJOCO_GL

from dloshape.sim.cable import CABLES, CableSpec, cable_table  # noqa: E402
from dloshape.sim.env import (  # noqa: E402
    DEFAULT_COMMAND_BOUND,
    N_JOINTS,
    DualArmCableEnv,
    EnvConfig,
    Observation,
    Status,
)
from dloshape.sim.scene import SceneConfig  # noqa: E402

__all__ = ["CABLES", "DEFAULT_COMMAND_BOUND", "N_JOINTS", "CableSpec", "DualArmCableEnv", "EnvConfig", "Observation",
           "SceneConfig", "Status", "cable_table"]
