"""Cable specifications, the paper's cable presets, and the MJCF of the elastic rod.

The cable is modelled as a chain of ``segments`` rigid capsules joined by ball joints with
stiffness and damping (the reference sheet found this the most accurate and fastest choice in
MuJoCo 4.x, which has no ``composite`` cable). Length is exactly preserved by the kinematic tree.

Nodes: the observed state has ``nodes`` points. Node ``j`` (0-based) is the point of the cable's
centre line at arc length ``(j + 0.5) * length / nodes`` from the left (UR5e) gripper. When
``nodes == segments`` (the simulated cables) node ``j`` is exactly the centre of segment ``j``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from dloshape.errors import ConfigError

__all__ = ["CABLES", "CableSpec", "cable_table"]


@dataclass(frozen=True)
class CableSpec:
    """Physical description of one cable.

    Attributes:
        name: Short label used in file names and tables.
        length: Total length in metres.
        diameter: Outer diameter in metres (the capsule diameter).
        mass: Total mass in kilograms, spread evenly over the segments.
        segments: Number of rigid segments of the simulated rod (physical discretisation).
        bend_stiffness: Bending stiffness E*I in N*m^2. Each ball joint gets ``E*I / l_seg`` N*m/rad.
            A ball joint is isotropic, so the twist stiffness equals the bending one.
        bend_damping: Bending viscosity in N*m^2*s; each joint gets ``bend_damping / l_seg`` N*m*s/rad.
        nodes: Number of observed nodes (markers); ``None`` means one per segment.
        source: Which table of the paper the preset comes from ("sim", "real" or "custom").
    """

    name: str = "custom"
    length: float = 0.50
    diameter: float = 0.0435
    mass: float = 0.03
    segments: int = 24
    bend_stiffness: float = 0.02
    bend_damping: float = 0.0013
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
        if not isinstance(self.segments, int) or isinstance(self.segments, bool) or self.segments < 2:
            raise ConfigError(f"CableSpec.segments must be an integer >= 2, got {self.segments!r}")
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
        """Length of one rigid segment in metres."""
        return self.length / self.segments

    @property
    def joint_stiffness(self) -> float:
        """Ball-joint stiffness in N*m/rad (E*I / l_seg)."""
        return self.bend_stiffness / self.segment_length

    @property
    def joint_damping(self) -> float:
        """Ball-joint damping in N*m*s/rad."""
        return self.bend_damping / self.segment_length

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


def _sim(name: str, diameter_cm: float, length_cm: float, mass: float, n: int, ei: float) -> CableSpec:
    return CableSpec(name=name, length=length_cm / 100, diameter=diameter_cm / 100, mass=mass, segments=n,
                     bend_stiffness=ei, bend_damping=ei / 15, source="sim")


def _real(name: str, diameter_cm: float, length_cm: float, mass: float, n: int, ei: float,
          segments: int) -> CableSpec:
    return CableSpec(name=name, length=length_cm / 100, diameter=diameter_cm / 100, mass=mass, segments=segments,
                     bend_stiffness=ei, bend_damping=ei / 15, nodes=n, source="real")


# Table III (simulation) and Table IV (real world) of the paper. The paper gives no stiffness; the
# E*I values are our choice (documented in the README): the foam-like 4.35 cm cable of 30 g gets
# E*I = 0.02 N*m^2, so gravity and bending matter about equally over 50 cm (w*L^3/(E*I) ~ 3.7);
# the 5 cm cables scale with d^4 (0.035). With both ends clamped and slack, the shape is set mostly
# by the geometry: doubling the weight lowers the cable by about a millimetre, as a real one would. The 2.75 cm
# hydraulic hoses are stiff (0.8), the 1 cm coated steel cable less so (0.15) and the 1 cm
# multi-core cable soft (0.05). Damping is E*I / 15 s (bending modes die out in well under 1 s).
CABLES: dict[str, CableSpec] = {
    "original": _sim("original", 4.35, 50, 0.03, 24, 0.02),
    "heavier": _sim("heavier", 4.35, 50, 0.06, 24, 0.02),
    "longer": _sim("longer", 5.00, 60, 0.05, 24, 0.035),
    "more_nodes": _sim("more_nodes", 4.35, 50, 0.03, 28, 0.02),
    "shorter": _sim("shorter", 4.35, 25, 0.03, 24, 0.02),
    "less_nodes": _sim("less_nodes", 5.00, 60, 0.05, 12, 0.035),
    "real_original": _real("real_original", 2.75, 98, 0.435, 7, 0.8, 28),
    "real_lighter": _real("real_lighter", 1.00, 98, 0.298, 7, 0.15, 28),
    "real_longer": _real("real_longer", 1.00, 114, 0.205, 7, 0.05, 32),
    "real_less_nodes": _real("real_less_nodes", 2.75, 69, 0.310, 5, 0.8, 20),
}


def cable_table(cables: dict[str, CableSpec] | None = None,
                dynamics: dict[str, tuple[float, float, bool]] | None = None) -> str:
    """Render cable specs as a fixed-width text table (what ``dloshape cables`` prints).

    Args:
        cables: The specs to list (default: the presets).
        dynamics: Optional per-name (f1 Hz, zeta1, rings) measured by :func:`dloshape.sim.modal.pluck`,
            shown as extra columns.
    """
    cables = CABLES if cables is None else cables
    header: tuple[str, ...] = ("name", "table", "diam[cm]", "len[cm]", "mass[kg]", "n", "segments", "EI[Nm2]",
                               "damp[Nm2s]")
    if dynamics is not None:
        header += ("f1[Hz]", "zeta1", "rings")
    rows = [header]
    for spec in cables.values():
        row: tuple[str, ...] = (spec.name, {"sim": "III", "real": "IV"}.get(spec.source, "-"),
                                f"{spec.diameter * 100:.2f}", f"{spec.length * 100:.1f}", f"{spec.mass:.3f}",
                                str(spec.n_nodes), str(spec.segments), f"{spec.bend_stiffness:.3g}",
                                f"{spec.bend_damping:.3g}")
        if dynamics is not None:
            f1, zeta1, rings = dynamics[spec.name]
            row += (f"{f1:.2f}", f"{zeta1:.2f}", "yes" if rings else "no")
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
