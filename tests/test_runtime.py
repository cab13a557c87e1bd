"""Library code leaves process-wide settings as it found them."""

from __future__ import annotations

import os

import pytest
import torch

from dloshape.runtime import one_core, torch_threads


def test_torch_threads_are_restored_even_after_an_error() -> None:
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError, match="boom"), torch_threads(1):
        assert torch.get_num_threads() == 1
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_one_core_pins_and_restores_the_affinity() -> None:
    before = os.sched_getaffinity(0)
    with one_core() as core:
        assert os.sched_getaffinity(0) == {core}
    assert os.sched_getaffinity(0) == before


def test_the_sim_benchmark_leaves_the_affinity_as_it_found_it() -> None:
    from dloshape.bench import bench_sim

    before = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None
    result = bench_sim(steps=3)
    assert result["steps_per_second"] > 0
    if before is not None:
        assert os.sched_getaffinity(0) == before
        assert result["core"] in before
