"""MuJoCo's warnings kept in memory, not in ``MUJOCO_LOG.TXT`` in the user's current folder.

MuJoCo's default warning handler prints each warning and appends it to ``MUJOCO_LOG.TXT`` in the
current working directory: a collection where every attempt diverges left a 1.7 MB file there. The
environment detects divergence itself (NaN, runaway velocity, MuJoCo's warning counters in
``MjData.warning``), so the text is redundant; it is kept for the length of a ``with`` block.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import mujoco

__all__ = ["mujoco_warnings_kept"]


@contextlib.contextmanager
def mujoco_warnings_kept() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings into the yielded list inside the block; the handler found on entry
    (MuJoCo's own, which writes ``MUJOCO_LOG.TXT``) is restored on exit."""
    previous = mujoco.get_mju_user_warning()
    kept: list[str] = []
    mujoco.set_mju_user_warning(kept.append)
    try:
        yield kept
    finally:
        mujoco.set_mju_user_warning(previous)
