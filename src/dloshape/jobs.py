"""One runner for resumable batch jobs (episodes, trials): in this process, on worker processes, or on Ray.

The caller keeps the journal (a :class:`Journal` of JSON records, or the collector's episode files);
the runner hands each result to ``on_result`` in the parent as soon as it exists, in completion
order, so an interruption loses only the tasks still running. Ctrl-C (or any
error in ``on_result``) cancels the queued tasks and terminates the running workers at once, and a
worker whose parent dies exits by itself within a second, so no orphan keeps a core busy.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TypeVar

from dloshape.errors import ConfigError, DataError

__all__ = ["BACKENDS", "Journal", "check_backend", "run_jobs", "run_journaled"]

RAY_CONNECT_TIMEOUT = 5.0  # seconds to reach a Ray cluster's address before giving up

BACKENDS = ("processes", "ray")
T = TypeVar("T")
R = TypeVar("R")


def _exit_with_parent(parent: int) -> None:
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:  # re-parented: the parent is gone
            os._exit(1)


def _worker_init(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C means
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def run_jobs(fn: Callable[[T], R], tasks: Iterable[T], on_result: Callable[[R], None], *, workers: int = 1,
             backend: str = "processes", address: str | None = None, in_flight: int = 4) -> None:
    """Run ``fn(task)`` for every task and pass each result to ``on_result`` (in the parent).

    Args:
        fn: A module-level function (or a ``functools.partial`` of one): workers are spawned, so it
            must pickle.
        tasks: The tasks, in the order they are submitted.
        on_result: Called with each result as it arrives (completion order).
        workers: Worker processes (``<= 1``: run in this process), or Ray CPUs for a local Ray.
        backend: ``"processes"`` or ``"ray"``.
        address: Ray cluster address (``None``: start a local instance).
        in_flight: Tasks queued per worker at a time (bounds the memory held by pending results).
    """
    check_backend(backend, address)
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "ray":
        _run_ray(fn, tasks, on_result, workers, address, in_flight)
    elif workers == 1:
        for task in tasks:
            on_result(fn(task))
    else:
        _run_pool(fn, tasks, on_result, workers, in_flight)


def check_backend(backend: str, address: str | None = None, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """Refuse, before any work, an unknown backend or a Ray cluster address that does not answer
    within ``timeout`` seconds (``ray.init`` would wait minutes and ignore Ctrl-C)."""
    import socket

    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is None:
        return
    if backend != "ray":
        raise ConfigError("an address is for the ray backend (--backend ray)")
    if address == "auto":
        return  # Ray finds the local cluster itself
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"Ray address must be host:port (or ray://host:port, or auto), got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__).lower()
        raise ConfigError(f"cannot reach the Ray cluster at {address} ({reason} within {timeout:g} s)") from None


def _run_pool(fn: Callable[[T], R], tasks: Iterable[T], on_result: Callable[[R], None], workers: int,
              in_flight: int) -> None:
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_worker_init,
                               initargs=(os.getpid(),))
    pending: set[Future[R]] = set()
    queue = iter(tasks)
    try:
        while True:
            pending.update(_submit_up_to(queue, in_flight * workers - len(pending), lambda t: pool.submit(fn, t)))
            if not pending:
                break
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                on_result(future.result())
    except BaseException:
        _terminate(pool)
        raise
    pool.shutdown(wait=True)


_END: Any = object()


def _submit_up_to(queue: Iterator[T], count: int, submit: Callable[[T], Any]) -> list[Any]:
    """Submit up to ``count`` more tasks from ``queue`` (fewer when it runs out); returns their handles."""
    handles = []
    for _ in range(count):
        task = next(queue, _END)
        if task is _END:
            break
        handles.append(submit(task))
    return handles


def _call(fn: Callable[[T], R], task: T) -> R:
    return fn(task)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Cancel the queue and stop the running workers now (they hold no result the journal needs)."""
    processes = list(getattr(pool, "_processes", {}).values())  # the executor has no public way to kill
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)


def _run_ray(fn: Callable[[T], R], tasks: Iterable[T], on_result: Callable[[R], None], workers: int,
             address: str | None, in_flight: int) -> None:
    try:
        import ray
    except ImportError:
        raise ConfigError("the ray backend needs Ray: pip install 'dloshape[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=False)
        started = True
    try:
        remote: Any = ray.remote(num_cpus=1)(_call)  # Ray decorates functions only, not partials
        fn_ref = ray.put(fn)
        queue = iter(tasks)
        pending: list[Any] = []
        try:
            while True:
                pending.extend(_submit_up_to(queue, in_flight * workers - len(pending),
                                             lambda t: remote.remote(fn_ref, t)))
                if not pending:
                    break
                ready, pending = ray.wait(pending, num_returns=1)
                on_result(ray.get(ready[0]))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


class Journal:
    """Finished jobs as an append-only JSON-lines file, one record (a dict with a ``key``) per line.

    A record is written as soon as its job ends, so a run resumes by skipping the keys already here.
    A torn last line (an interrupted write) is dropped with a warning and that job is redone; a
    corrupt line elsewhere is an error, never skipped in silence. Lines without a ``key`` (an older
    format's) are kept in the file and left out.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def load(self) -> dict[str, dict[str, Any]]:
        """The records by key (the last one wins)."""
        import warnings

        if not self.path.exists():
            return {}
        lines = [x for x in self.path.read_text().splitlines() if x.strip()]
        rows: dict[str, dict[str, Any]] = {}
        for i, line in enumerate(lines):
            try:
                row = json.loads(line)
                if isinstance(row, dict) and "key" not in row:
                    continue
                rows[str(row["key"])] = row
            except (json.JSONDecodeError, KeyError, TypeError):
                if i < len(lines) - 1:
                    raise DataError(f"{self.path}: line {i + 1} is not a journal entry; move the file away to start "
                                    "afresh") from None
                warnings.warn(f"{self.path}: dropped a torn last entry (an interrupted write); that job is redone",
                              stacklevel=2)
                self.path.write_text("".join(x + "\n" for x in lines[:-1]))
        return rows

    def append(self, record: dict[str, Any]) -> None:
        if "key" not in record:
            raise ConfigError("a journal record needs a 'key'")
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")


def run_journaled(fn: Callable[[T], dict[str, Any]], tasks: list[T], journal: Journal,
                  done: dict[str, dict[str, Any]], *, workers: int = 1, desc: str = "jobs", unit: str = "job") -> None:
    """Run ``tasks`` (those not yet in the journal: the caller filters) with a progress bar, appending
    each result (a record with a ``key``) to ``journal`` and to ``done`` as soon as it exists."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), unit=unit, desc=desc)

    def keep(row: dict[str, Any]) -> None:
        journal.append(row)
        done[row["key"]] = row
        bar.update(1)

    try:
        run_jobs(fn, tasks, keep, workers=workers, in_flight=1)
    finally:
        bar.close()
