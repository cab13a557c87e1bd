"""The physical description of a cable (:class:`CableSpec`): the ground floor every layer may import.

The simulator builds its rod from it (:mod:`dloshape.sim.cable` holds the paper's presets and the
MJCF), and the controller, the cells and the data files describe a cable with it, so none of them
needs the simulator to name one.

Segments: the two end segments are stubs ``END_FRACTION`` as long as the others. The held ends are
clamps, and a chain clamps its whole end segment: with full-length end segments the cable would be
clamped a whole segment deep (about 4 cm at 12 segments) and its free length too short. Each ball
joint's stiffness is E*I over the distance between the centres of the two segments it joins.

Nodes: the observed state has ``nodes`` points. Node ``j`` (0-based) is the point of the cable's
centre line at arc length ``(j + 0.5) * length / nodes`` from the left (UR5e) gripper.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

from dloshape.errors import ConfigError

__all__ = ["END_FRACTION", "CableSpec"]

END_FRACTION = 0.2


@dataclass(frozen=True)
class CableSpec:
    """Physical description of one cable.

    Attributes:
        name: Short label used in file names and tables.
        length: Total length in metres.
        diameter: Outer diameter in metres (the capsule diameter).
        mass: Total mass in kilograms, spread over the segments in proportion to their lengths.
        segments: Number of rigid segments of the simulated rod (physical discretisation), the two
            end stubs included.
        bend_stiffness: Bending stiffness E*I in N*m^2 (see ``joint_stiffnesses``). A ball joint is
            isotropic, so the twist stiffness G*J equals E*I.
        bend_damping: Bending viscosity in N*m^2*s (Kelvin-Voigt: ``bend_damping / bend_stiffness``
            is the retardation time); each joint gets it over the same length as its stiffness.
        nodes: Number of observed nodes (markers); ``None`` means one per segment.
        source: Which table of the paper the preset comes from ("sim", "real" or "custom").
    """

    name: str = "custom"
    length: float = 0.50
    diameter: float = 0.0435
    mass: float = 0.03
    segments: int = 12
    bend_stiffness: float = 0.02
    bend_damping: float = 0.02 * 0.000598  # the original preset's retardation time (zeta1 = 0.1 for it)
    nodes: int | None = None
    source: str = "custom"

    def __post_init__(self) -> None:
        for field in ("length", "diameter", "mass", "bend_stiffness"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"CableSpec.{field} must be a positive finite number, got {value!r}")
        if not (isinstance(self.bend_damping, (int, float)) and math.isfinite(self.bend_damping)
                and self.bend_damping >= 0):
            raise ConfigError(f"CableSpec.bend_damping must be >= 0, got {self.bend_damping!r}")
        if not isinstance(self.segments, int) or isinstance(self.segments, bool) or self.segments < 3:
            raise ConfigError(f"CableSpec.segments must be an integer >= 3, got {self.segments!r}")
        if self.segments > 200:
            raise ConfigError(f"CableSpec.segments must be <= 200, got {self.segments}")
        if self.nodes is not None and (not isinstance(self.nodes, int) or isinstance(self.nodes, bool)
                                       or self.nodes < 2):
            raise ConfigError(f"CableSpec.nodes must be an integer >= 2 or None, got {self.nodes!r}")
        if self.diameter > self.length:
            raise ConfigError(f"CableSpec.diameter ({self.diameter}) must be smaller than its length ({self.length})")

    @property
    def n_nodes(self) -> int:
        """Number of observed nodes n (the paper's n)."""
        return self.segments if self.nodes is None else self.nodes

    @property
    def segment_length(self) -> float:
        """Length of one interior segment in metres (the two end stubs are ``END_FRACTION`` of it)."""
        return self.length / (self.segments - 2 + 2 * END_FRACTION)

    @property
    def segment_lengths(self) -> tuple[float, ...]:
        """(S,) lengths of the segments from the left gripper to the right, metres; they sum to ``length``."""
        inner = self.segment_length
        return (END_FRACTION * inner, *([inner] * (self.segments - 2)), END_FRACTION * inner)

    @property
    def segment_ends(self) -> tuple[float, ...]:
        """(S + 1,) arc length of each segment end point from the left gripper, metres (0 ... length)."""
        return (0.0, *itertools.accumulate(self.segment_lengths))

    @property
    def joint_stiffnesses(self) -> tuple[float, ...]:
        """(S - 1,) ball-joint stiffnesses, N*m/rad: E*I over the distance between the joined segments' centres."""
        lengths = self.segment_lengths
        return tuple(self.bend_stiffness / (0.5 * (a + b)) for a, b in itertools.pairwise(lengths))

    @property
    def joint_dampings(self) -> tuple[float, ...]:
        """(S - 1,) ball-joint dampings, N*m*s/rad (``bend_damping`` over the same distances)."""
        return tuple(k * self.bend_damping / self.bend_stiffness for k in self.joint_stiffnesses)

    def to_dict(self) -> dict[str, object]:
        """Plain-dict form, for file attributes and JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> CableSpec:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f"unknown CableSpec field(s): {', '.join(sorted(unknown))}")
        return cls(**data)  # type: ignore[arg-type]
