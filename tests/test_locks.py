"""Output locks: a second writer gets one line, and nothing is left behind."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dloshape import CABLES, DataError
from dloshape.data.collect import CollectConfig, collect
from dloshape.locks import lock_path, output_lock

HOLD = """
import sys, time
from dloshape.locks import output_lock
with output_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(30)
"""


def test_a_second_process_is_refused_and_the_lock_file_goes_with_the_holder(tmp_path: Path) -> None:
    out = tmp_path / "data.h5"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(DataError, match=rf"another dloshape process \(pid {holder.pid}\) is writing it"), \
                output_lock(out):
            pass
    finally:
        holder.kill()
        holder.wait()
    # A killed holder's lock is released by the kernel; its stale file does not block the next run.
    with output_lock(out):
        assert lock_path(out).exists()
    assert not lock_path(out).exists()


def test_collect_refuses_an_output_another_run_holds_and_overwrite_does_not_touch_it(tmp_path: Path) -> None:
    out = tmp_path / "data.h5"
    out.write_bytes(b"someone else's file")
    config = CollectConfig(cable=CABLES["original"], episodes=1, duration=0.2)
    with output_lock(out):
        for overwrite in (False, True):
            with pytest.raises(DataError, match="is writing it"):
                collect(config, out, workers=1, progress=False, overwrite=overwrite)
    assert out.read_bytes() == b"someone else's file"
    assert not out.with_name(out.name + ".parts").exists()


def test_a_symbolic_link_takes_its_target_s_lock_and_stays_a_link(tmp_path: Path) -> None:
    """Issue 29: collects to link.h5 -> real.h5 and to real.h5 ran at once; the link became a file."""
    real, link = tmp_path / "real.h5", tmp_path / "link.h5"
    link.symlink_to(real.name)
    config = CollectConfig(cable=CABLES["original"], episodes=1, duration=0.2)
    with output_lock(real), pytest.raises(DataError, match="is writing it"):
        collect(config, link, workers=1, progress=False)
    collect(config, link, workers=1, progress=False)
    assert link.is_symlink() and real.is_file() and not real.is_symlink()
