"""Shared fixtures: small, fast simulated cells."""

from __future__ import annotations

import pytest

from dloshape.sim import DualArmCableEnv


@pytest.fixture
def env() -> DualArmCableEnv:
    cell = DualArmCableEnv("original", seed=0)
    cell.reset()
    return cell
