"""``dloshape demo``: the project's main job on built-in defaults.

Until the controller exists, the demo runs a scripted motion of both arms holding the original
cable and writes a video and a picture of it into ``./dloshape-demo/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["run_demo"]


def run_demo(out: str | Path = "dloshape-demo", duration: float = 6.0, cable: str = "original",
             width: int = 640, height: int = 480, video: bool = True) -> dict[str, Any]:
    """Scripted motion of the cell, rendered; returns a summary (also printed by the CLI)."""
    from PIL import Image

    from dloshape.sim import DualArmCableEnv
    from dloshape.sim.render import CellRenderer, write_video
    from dloshape.sim.scripted import GripperPathFollower, wave_path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = DualArmCableEnv(cable, seed=0)
    obs = env.reset()
    follower = GripperPathFollower(env, wave_path(amplitude=0.08, frequency=0.4, spread=-0.1))
    frames, keyframes = [], []
    steps = round(duration / env.config.control_period)
    max_gap = 0.0
    failures: set[str] = set()
    with CellRenderer(env.model, width, height) as renderer:
        for k in range(steps):
            obs = env.step(follower.command())
            max_gap = max(max_gap, obs.end_gap)
            failures.update(obs.status.failures)
            if video or k % (steps // 4) == 0:
                frame = renderer.render(env.data, "front")
                frames.append(frame)
                if k % (steps // 4) == 0:
                    keyframes.append(frame)
        keyframes.append(renderer.render(env.data, "front"))
    picture = out / "scripted_motion.png"
    grid = np.vstack([np.hstack(keyframes[0:2]), np.hstack(keyframes[2:4])])
    Image.fromarray(grid).save(picture)
    result: dict[str, Any] = {"picture": str(picture), "steps": steps, "simulated_s": steps * env.config.control_period,
                              "max_end_gap_mm": 1000 * max_gap, "failures": sorted(failures)}
    if video:
        result["video"] = str(write_video(frames, out / "scripted_motion.mp4", fps=1 / env.config.control_period))
    return result
