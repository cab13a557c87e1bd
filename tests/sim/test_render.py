from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dloshape import ConfigError, DualArmCableEnv
from dloshape.sim.render import CellRenderer, write_video

pytestmark = pytest.mark.render


def test_named_cameras_render_the_cell(env: DualArmCableEnv) -> None:
    with CellRenderer(env.model, width=160, height=120) as renderer:
        assert {"front", "side", "top"} <= set(renderer.cameras)
        images = {cam: renderer.render(env.data, cam) for cam in ("front", "side", "top")}
        with pytest.raises(ConfigError, match="unknown camera"):
            renderer.render(env.data, "nowhere")
    for image in images.values():
        assert image.shape == (120, 160, 3) and image.dtype == np.uint8
        assert image.std() > 10  # not a blank frame
    assert np.abs(images["front"].astype(int) - images["top"].astype(int)).mean() > 5


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_write_video(tmp_path: Path, env: DualArmCableEnv, suffix: str) -> None:
    with CellRenderer(env.model, width=160, height=120) as renderer:
        frames = []
        for _ in range(5):
            env.step(np.full(12, 0.2))
            frames.append(renderer.render(env.data))
    path = write_video(frames, tmp_path / f"clip{suffix}", fps=20)
    assert path.exists() and path.stat().st_size > 1000
    assert not list(tmp_path.glob("*.partial*"))


def test_write_video_rejects_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"\.mp4 or \.gif"):
        write_video([np.zeros((8, 8, 3), np.uint8)], tmp_path / "clip.avi")
