"""One pluck per preset for the whole test session: both rod referees compare against the same run."""

from __future__ import annotations

from functools import cache

from dloshape.sim.modal import PluckResult, pluck

RECORD = 3.0
"""Seconds recorded after the arms stop (the default of :func:`dloshape.sim.modal.pluck`)."""


@cache
def settled_pluck(name: str) -> PluckResult:
    """The pluck of preset ``name`` from its nominal start (cached: it is deterministic)."""
    return pluck(name, record=RECORD)
