"""Process-wide settings (thread counts, CPU affinity), changed only for the length of a ``with`` block.

Library code never leaves them changed: a benchmark that pins itself to one core, or a trial that
runs PyTorch on one thread, restores what it found when it ends, however it ends.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

__all__ = ["one_core", "torch_threads"]


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run PyTorch's intra-op pool on ``threads`` threads inside the block (``None`` or 0: leave it)."""
    if not threads:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def one_core() -> Iterator[int | None]:
    """Pin this process to one of its cores inside the block; yields the core (``None`` where unsupported)."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)
