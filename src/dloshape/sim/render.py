"""Headless images and videos of the cell (optional extra ``dloshape[render]``).

Rendering needs an OpenGL backend without a screen: EGL (Mesa's ``libegl-mesa0``) or OSMesa
(``libosmesa6``). MuJoCo picks it from ``MUJOCO_GL`` when it is first imported; ``dloshape.sim``
sets ``MUJOCO_GL=egl`` when the variable is unset and there is no display.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from pathlib import Path

import mujoco
import numpy as np

from dloshape.errors import ConfigError

__all__ = ["VIDEO_SUFFIXES", "CellRenderer", "check_gl_backend", "check_video_path", "write_video"]

VIDEO_SUFFIXES = (".mp4", ".gif")


def check_gl_backend() -> None:
    """Refuse, in one line, a ``MUJOCO_GL`` that MuJoCo does not know (``dloshape.sim`` imported MuJoCo
    without OpenGL then, so that the commands that do not render still work)."""
    from dloshape.sim import BAD_MUJOCO_GL, BAD_MUJOCO_GL_REASON

    if BAD_MUJOCO_GL is not None and BAD_MUJOCO_GL_REASON == "unknown":
        raise ConfigError(f"MUJOCO_GL={BAD_MUJOCO_GL!r} is not an OpenGL backend MuJoCo knows, so nothing can be "
                          "rendered; set MUJOCO_GL=egl or osmesa (or unset it)")
    if BAD_MUJOCO_GL is not None:
        package = {"osmesa": "libosmesa6", "egl": "libegl1", "glx": "libgl1"}.get(BAD_MUJOCO_GL.lower(), "its library")
        raise ConfigError(f"MUJOCO_GL={BAD_MUJOCO_GL}: {BAD_MUJOCO_GL_REASON}, so nothing can be rendered; install "
                          f"{package}, or unset MUJOCO_GL (EGL is the default)")
    # Values MuJoCo takes for no rendering, or for GLFW (a window system's), for which Mesa is no advice.
    gl = os.environ.get("MUJOCO_GL")
    name = (gl or "").lower().strip()
    if gl is not None and name in ("disable", "disabled", "off", "false", "0"):
        raise ConfigError(f"MUJOCO_GL={gl!r} turns MuJoCo's rendering off; unset it (EGL is the default) or set "
                          "MUJOCO_GL=egl or osmesa")
    if (gl is not None and name in ("", "enable", "enabled", "on", "true", "1", "glfw") and platform.system() == "Linux"
            and not os.environ.get("DISPLAY")):
        raise ConfigError(f"MUJOCO_GL={gl!r} renders through GLFW, which needs a display, and DISPLAY is not set; "
                          "unset MUJOCO_GL (EGL is the default) or set MUJOCO_GL=egl or osmesa")


def check_video_path(path: str | Path) -> Path:
    """``path`` as a Path if :func:`write_video` can write that kind of file (checked before a long run)."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"video path must end in .mp4 or .gif, got {path.name!r}")
    return path


class CellRenderer:
    """Renders RGB images of a model from its named cameras.

    Args:
        model: The compiled cell.
        width: Image width in pixels.
        height: Image height in pixels.
        shadows: Shadows cost about 5x the time on a CPU renderer; off by default.
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480, shadows: bool = False):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ConfigError(f"image size {width}x{height} exceeds the model's offscreen buffer "
                              f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        check_gl_backend()
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # the GL backend's own errors are long and varied
            raise ConfigError(f"cannot open a headless OpenGL context ({exc}); install libegl-mesa0 or "
                              "libosmesa6 and set MUJOCO_GL=egl or osmesa") from exc
        self._model = model
        self._shadows = shadows
        self.cameras = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or str(i)
                             for i in range(model.ncam))

    def render(self, data: mujoco.MjData, camera: str = "front") -> np.ndarray:
        """(H, W, 3) uint8 image of ``data`` seen from ``camera``."""
        if camera not in self.cameras:
            raise ConfigError(f"unknown camera {camera!r}; the cell has {', '.join(self.cameras)}")
        self._renderer.update_scene(data, camera=camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self._shadows)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> CellRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float = 20.0) -> Path:
    """Write RGB frames to ``path``: ``.mp4`` (H.264 via imageio-ffmpeg) or ``.gif``.

    Returns:
        The path written.
    """
    import imageio.v2 as imageio  # optional dependency, imported only when a video is written

    path = check_video_path(path)
    suffix = path.suffix.lower()
    path.parent.mkdir(parents=True, exist_ok=True)
    frame_list = list(frames)
    if not frame_list:
        raise ConfigError("no frames to write")
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    if suffix == ".mp4":
        writer = imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8,
                                    ffmpeg_log_level="error")
    else:
        writer = imageio.get_writer(tmp, mode="I", duration=1.0 / fps, loop=0)
    with writer:
        for frame in frame_list:
            writer.append_data(frame)
    tmp.replace(path)
    return path
