"""The paper's cable presets, and how the simulator models a cable.

The cable is modelled as a chain of ``segments`` rigid capsules joined by ball joints with
stiffness and damping (the reference sheet found this the most accurate and fastest choice in
MuJoCo 4.x, which has no ``composite`` cable). Length is exactly preserved by the kinematic tree.

The spec itself (:class:`CableSpec`, its segments and nodes) lives on the ground floor,
:mod:`dloshape.cable_spec`, and is re-exported here.
"""

from __future__ import annotations

from dloshape.cable_spec import END_FRACTION, CableSpec

__all__ = ["CABLES", "END_FRACTION", "CableSpec", "cable_table"]


def _preset(source: str, name: str, diameter_cm: float, length_cm: float, mass: float, n: int,
            ei: float) -> CableSpec:
    return CableSpec(name=name, length=length_cm / 100, diameter=diameter_cm / 100, mass=mass, segments=12,
                     bend_stiffness=ei, bend_damping=ei * _RETARDATION[name], nodes=n, source=source)


# Table III (simulation) and Table IV (real world) of the paper. The paper gives no stiffness; the
# E*I values are our choice (documented in the README): the foam-like 4.35 cm cable of 30 g gets
# E*I = 0.02 N*m^2, so gravity and bending matter about equally over 50 cm (w*L^3/(E*I) ~ 3.7);
# the 5 cm cables scale with d^4 (0.035). With both ends clamped and slack, the shape is set mostly
# by the geometry: doubling the weight lowers the cable by a fraction of a millimetre. The 2.75 cm
# hydraulic hoses are stiff (0.8), the 1 cm coated steel cable less so (0.15) and the 1 cm
# multi-core cable soft (0.05).
# Bending damping is Kelvin-Voigt: each joint's damping is beta * its stiffness (beta, the material's
# retardation time, in seconds). We have no damping data for these cables, so beta is our choice: for
# every preset, the beta at which its first out-of-plane mode (the pluck of dloshape.sim.modal at the
# nominal start) has a damping ratio zeta1 = 0.1, computed by scripts/calibrate_damping.py. A
# stiffness-proportional beta damps the slack cable's gravity-driven first mode much more than
# beta * omega1 / 2 would suggest (bending resists it, gravity undoes most of that), which is why the
# old per-joint E*I / 15 s made every cable creep; the higher, mesh-scale modes get more damping, as
# they should.
_RETARDATION = {
    "original": 0.000598,  # zeta1 = 0.100
    "heavier": 0.0012,  # zeta1 = 0.100
    "longer": 0.000897,  # zeta1 = 0.100
    "more_nodes": 0.000598,  # zeta1 = 0.100
    "shorter": 0.000115,  # zeta1 = 0.103
    "less_nodes": 0.000897,  # zeta1 = 0.100
    "real_original": 0.000828,  # zeta1 = 0.099
    "real_lighter": 0.00307,  # zeta1 = 0.099
    "real_longer": 0.00856,  # zeta1 = 0.098
    "real_less_nodes": 0.000338,  # zeta1 = 0.100
}
CABLES: dict[str, CableSpec] = {
    "original": _preset("sim", "original", 4.35, 50, 0.03, 24, 0.02),
    "heavier": _preset("sim", "heavier", 4.35, 50, 0.06, 24, 0.02),
    "longer": _preset("sim", "longer", 5.00, 60, 0.05, 24, 0.035),
    "more_nodes": _preset("sim", "more_nodes", 4.35, 50, 0.03, 28, 0.02),
    "shorter": _preset("sim", "shorter", 4.35, 25, 0.03, 24, 0.02),
    "less_nodes": _preset("sim", "less_nodes", 5.00, 60, 0.05, 12, 0.035),
    "real_original": _preset("real", "real_original", 2.75, 98, 0.435, 7, 0.8),
    "real_lighter": _preset("real", "real_lighter", 1.00, 98, 0.298, 7, 0.15),
    "real_longer": _preset("real", "real_longer", 1.00, 114, 0.205, 7, 0.05),
    "real_less_nodes": _preset("real", "real_less_nodes", 2.75, 69, 0.310, 5, 0.8),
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
