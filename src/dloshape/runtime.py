"""Process-wide settings (thread counts, CPU affinity), changed only for the length of a ``with`` block.

Library code never leaves them changed: a benchmark that pins itself to one core, or a trial that
runs PyTorch on one thread, restores what it found when it ends, however it ends.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = ["available_memory", "check_device", "check_memory", "interrupts_deferred", "one_core", "torch_threads"]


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
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) for the block, so that a write in it is never cut short.

    A SIGINT that arrives meanwhile is passed to the handler found on entry when the block ends
    (Python's: a ``KeyboardInterrupt`` there): a second Ctrl-C during the save of the first one's
    checkpoint interrupts after the save, not inside it. Outside the main thread, where Python
    delivers no signals, the block just runs.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        if callable(previous):
            previous(signal.SIGINT, None)
        elif previous == signal.SIG_DFL:
            raise KeyboardInterrupt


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


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a torch device after checking it names one this machine has (cpu, cuda, cuda:N, mps)."""
    import torch

    from dloshape.errors import ConfigError

    try:
        d = torch.device(device)
    except (RuntimeError, TypeError):
        raise ConfigError(f"unknown device {str(device)!r}; use cpu, cuda or cuda:N") from None
    if d.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ConfigError(f"device {str(device)!r} requested but CUDA is not available")
        if d.index is not None and d.index >= count:
            raise ConfigError(f"device {str(device)!r} requested but this machine has {count} CUDA device(s)")
    elif d.type == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError(f"device {str(device)!r} requested but MPS is not available")
    elif d.type != "cpu":
        raise ConfigError(f"unsupported device {str(device)!r}; use cpu, cuda or cuda:N")
    return d


def available_memory() -> int | None:
    """Bytes this process may still allocate: the least of the memory the system has available
    (``MemAvailable``), the address-space and data limits (``ulimit -v``, ``-d``) and the cgroup's
    limit; ``None`` where none of them can be read."""
    bounds: list[int] = []
    with contextlib.suppress(OSError, ValueError), open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemAvailable:"):
                bounds.append(int(line.split()[1]) * 1024)
    with contextlib.suppress(ImportError, OSError, ValueError):
        import resource

        for limit in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
            soft = resource.getrlimit(limit)[0]
            if soft != resource.RLIM_INFINITY:
                bounds.append(int(soft))
    with contextlib.suppress(OSError, ValueError):
        with open("/sys/fs/cgroup/memory.max") as f:
            text = f.read().strip()
        if text != "max":
            bounds.append(int(text))
    return min(bounds) if bounds else None


def check_memory(needed: float, what: str, advice: str) -> None:
    """Refuse, before allocating, a job that needs more memory than :func:`available_memory`.

    Args:
        needed: Bytes the job would hold at once (an estimate).
        what: What needs it, for the message (``"the timeseries model's weights"``).
        advice: What to change, for the message.

    Raises:
        ConfigError: Naming both sizes.
    """
    from dloshape.errors import ConfigError

    available = available_memory()
    if available is not None and needed > available:
        raise ConfigError(f"{what} would need about {needed / 2**30:.1f} GiB of memory, more than the "
                          f"{available / 2**30:.1f} GiB available; {advice}")
