"""Shared fixtures: small, fast simulated cells."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from dloshape import CABLES
from dloshape.data.collect import CollectConfig, collect
from dloshape.sim import DualArmCableEnv


@pytest.fixture
def env() -> DualArmCableEnv:
    cell = DualArmCableEnv("original", seed=0)
    cell.reset()
    return cell


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """8 episodes of 2 s of the original cable (a few seconds to collect)."""
    path = tmp_path_factory.mktemp("data") / "tiny.h5"
    collect(CollectConfig(cable=CABLES["original"], episodes=8, duration=2.0, seed=1), path, workers=1,
            progress=False)
    return path


@pytest.fixture
def ctrl_c() -> Iterator[None]:
    """Ctrl-C as in a terminal: Python's own SIGINT handler for the test, whatever this process
    inherited (a job started in the background of a non-interactive shell ignores SIGINT, and
    Python then leaves it ignored), and the inherited one back afterwards."""
    import signal

    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, inherited)
