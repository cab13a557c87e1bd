"""The job runner: every result arrives once, an interruption stops the workers, orphans exit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dloshape import ConfigError
from dloshape.jobs import run_jobs


def square(x: int) -> int:
    return x * x


def sleep_and_report(path: str) -> int:
    Path(path).write_text(str(os.getpid()))
    time.sleep(60)
    return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped) counts as gone.
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split()[2] == "Z")


def _wait_gone(pids: list[int], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("workers", [1, 2])
def test_every_result_arrives_once(workers: int) -> None:
    got: list[int] = []
    run_jobs(square, range(7), got.append, workers=workers)
    assert sorted(got) == [x * x for x in range(7)]


def test_bad_settings_are_one_line() -> None:
    with pytest.raises(ConfigError, match="workers must be an integer >= 1"):
        run_jobs(square, [1], print, workers=0)
    with pytest.raises(ConfigError, match="backend must be one of"):
        run_jobs(square, [1], print, backend="slurm")


@pytest.mark.usefixtures("ctrl_c")
def test_an_interruption_stops_the_running_workers_at_once(tmp_path: Path) -> None:
    files = [str(tmp_path / f"w{i}") for i in range(2)]
    started = time.monotonic()

    def never(_: int) -> None:  # the tasks sleep longer than the test
        raise AssertionError

    import threading

    def press_ctrl_c() -> None:
        while not all(Path(f).exists() and Path(f).read_text() for f in files):
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=press_ctrl_c, daemon=True).start()
    with pytest.raises(KeyboardInterrupt):
        run_jobs(sleep_and_report, files + files, never, workers=2)
    assert time.monotonic() - started < 30  # not the 60 s the running tasks would take
    assert _wait_gone([int(Path(f).read_text()) for f in files], 10)


ORPHAN_PARENT = """
import sys
sys.path[:0] = {path!r}
from tests.test_jobs import sleep_and_report
from dloshape.jobs import run_jobs
run_jobs(sleep_and_report, sys.argv[1:], print, workers=2)
"""


def test_workers_exit_when_their_parent_is_killed(tmp_path: Path) -> None:
    files = [str(tmp_path / f"w{i}") for i in range(2)]
    parent = subprocess.Popen([sys.executable, "-c", ORPHAN_PARENT.format(path=sys.path), *files])
    try:
        deadline = time.monotonic() + 60
        while not all(Path(f).exists() and Path(f).read_text() for f in files):
            assert time.monotonic() < deadline, "the workers never started"
            time.sleep(0.1)
        workers = [int(Path(f).read_text()) for f in files]
        parent.kill()
        parent.wait()
        assert _wait_gone(workers, 10), "orphaned workers kept running"
    finally:
        parent.kill()


def test_an_unreachable_ray_cluster_is_refused_within_the_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    from dloshape.jobs import check_backend

    with socket.socket() as probe:  # a local port nobody listens on: refused at once
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(ConfigError, match=rf"cannot reach the Ray cluster at 127\.0\.0\.1:{port} \(connection refused"):
        check_backend("ray", f"127.0.0.1:{port}")
    seen: list[float] = []

    def silent(address: tuple[str, int], timeout: float) -> socket.socket:  # a host that never answers
        seen.append(timeout)
        raise TimeoutError

    monkeypatch.setattr(socket, "create_connection", silent)
    with pytest.raises(ConfigError, match=r"ray://head:10001 \(no answer within 0\.3 s\)"):
        check_backend("ray", "ray://head:10001", timeout=0.3)
    assert seen == [0.3]
    for bad in ("nohost", "host:port", ":6379"):
        with pytest.raises(ConfigError, match="host:port"):
            check_backend("ray", bad)
    with pytest.raises(ConfigError, match="for the ray backend"):
        check_backend("processes", "127.0.0.1:1")
    check_backend("ray", "auto")  # Ray's own discovery: nothing to probe
    check_backend("processes")
