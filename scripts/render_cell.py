"""Render docs/cell.png: the simulated cell at the original cable's nominal start, front and side views.

Run: MUJOCO_GL=egl .venv/bin/python scripts/render_cell.py [out.png]
"""

from __future__ import annotations

import sys

import numpy as np
from PIL import Image

from dloshape.sim import DualArmCableEnv
from dloshape.sim.render import CellRenderer


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "docs/cell.png"
    env = DualArmCableEnv("original")
    env.reset()
    with CellRenderer(env.model, width=480, height=300, shadows=True) as renderer:
        views = [renderer.render(env.data, camera) for camera in ("front", "side")]
    Image.fromarray(np.concatenate(views, axis=1)).save(out)
    print(out)


if __name__ == "__main__":
    main()
