"""The physical description of a cable (``dloshape.cable_spec``): its segments, joints and checks."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from dloshape import CABLES, CableSpec, ConfigError


def test_derived_joint_properties_follow_the_spec() -> None:
    # Joint stiffness is E*I over the distance between the joined segment centres, and damping keeps
    # the preset's retardation time: both scale with E*I, for any segment layout.
    for spec in CABLES.values():
        lengths = np.asarray(spec.segment_lengths)
        assert lengths.sum() == pytest.approx(spec.length) and spec.segment_ends[-1] == pytest.approx(spec.length)
        centres = 0.5 * (lengths[1:] + lengths[:-1])
        np.testing.assert_allclose(np.asarray(spec.joint_stiffnesses) * centres, spec.bend_stiffness)
        stiffer = dataclasses.replace(spec, bend_stiffness=2 * spec.bend_stiffness,
                                      bend_damping=2 * spec.bend_damping)
        np.testing.assert_allclose(stiffer.joint_stiffnesses, 2 * np.asarray(spec.joint_stiffnesses))
        np.testing.assert_allclose(stiffer.joint_dampings, 2 * np.asarray(spec.joint_dampings))


@pytest.mark.parametrize(("field", "value"), [("length", -0.5), ("length", float("nan")), ("segments", 0),
                                              ("mass", 0.0), ("diameter", -1.0), ("bend_stiffness", 0.0),
                                              ("bend_damping", -1.0), ("nodes", 1), ("segments", 2.5)])
def test_bad_fields_name_the_field(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        dataclasses.replace(CABLES["original"], **{field: value})


def test_segments_sum_to_the_length_and_joints_follow_ei_over_their_spacing() -> None:
    spec = CableSpec(length=0.5, segments=12, bend_stiffness=0.1, bend_damping=0.002)
    lengths = spec.segment_lengths
    assert len(lengths) == 12 and sum(lengths) == pytest.approx(0.5)
    assert spec.segment_ends[0] == 0.0 and spec.segment_ends[-1] == pytest.approx(0.5)
    assert [b - a for a, b in itertools.pairwise(spec.segment_ends)] == pytest.approx(list(lengths))
    assert lengths[0] == lengths[-1] == pytest.approx(0.2 * lengths[1])  # the clamped end stubs
    spacing = [0.5 * (a + b) for a, b in itertools.pairwise(lengths)]
    assert spec.joint_stiffnesses == pytest.approx([0.1 / s for s in spacing])
    # Kelvin-Voigt: every joint's damping is the same retardation time (0.02 s) times its stiffness.
    ratios = [c / k for c, k in zip(spec.joint_dampings, spec.joint_stiffnesses, strict=True)]
    assert ratios == pytest.approx([0.02] * 11)


def test_dict_round_trip_and_unknown_keys() -> None:
    spec = CABLES["real_longer"]
    assert CableSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ConfigError, match="colour"):
        CableSpec.from_dict({**spec.to_dict(), "colour": "red"})
