"""Exclusive locks on output files and folders, held for a whole run.

Two runs writing the same output would interleave their results (a dataset labelled with one seed
holding the other's episodes), and ``--overwrite`` would delete files another run is writing. Every
long job therefore holds :func:`output_lock` on its output from before its first check until its
last write. The lock is a ``flock`` on a sidecar file, ``<name>.lock`` beside the output file or
folder, that exists only while it is held. On systems without ``fcntl`` (Windows) runs
are not locked.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from dloshape.errors import DataError

__all__ = ["lock_path", "output_lock", "resolved_output"]


def lock_path(output: str | Path) -> Path:
    """The sidecar lock file of ``output`` (a file or a folder): ``<output>.lock`` beside what it
    resolves to, so that every path to one output (``link.h5 -> real.h5``, a linked folder) takes
    the same lock."""
    output = Path(output).resolve()
    return output.with_name(output.name + ".lock")


def resolved_output(output: str | Path) -> Path:
    """The path to write ``output`` through: its target where ``output`` is a symbolic link (a
    rename into place would replace the link with a file), else ``output`` as given."""
    output = Path(output)
    return output.resolve() if output.is_symlink() else output


@contextlib.contextmanager
def output_lock(output: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``output`` for the ``with`` block.

    Raises:
        DataError: If another process holds it (one line naming that process).
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    path = lock_path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir():
        raise DataError(f"{path}: a folder where {output}'s lock file goes; move it away")
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DataError(f"{output}: another dloshape process (pid {holder}) is writing it; wait for it to "
                            "finish or choose another output") from None
        # The holder before us may have removed the file between our open and our lock: then we
        # hold a lock on a file nobody else can see, so start again on the current one.
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)
