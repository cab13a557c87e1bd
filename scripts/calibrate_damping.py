"""Retardation times of the cable presets for a first-mode damping ratio of ZETA (our choice).

The cable's bending damping is Kelvin-Voigt: each joint's damping is beta * its stiffness, so a
mode's damping ratio grows with beta. This script finds, per preset, the beta at which the pluck of
``dloshape.sim.modal`` measures zeta1 = ZETA (a few secant steps), and prints the table that
``dloshape/sim/cable.py`` holds. Run: .venv/bin/python scripts/calibrate_damping.py [preset ...]
"""

from __future__ import annotations

import dataclasses
import sys

from dloshape.sim.cable import CABLES
from dloshape.sim.modal import pluck

ZETA = 0.1


def zeta_at(name: str, beta: float) -> float:
    spec = dataclasses.replace(CABLES[name], bend_damping=CABLES[name].bend_stiffness * beta)
    return pluck(spec).zeta1


def main() -> None:
    for name in sys.argv[1:] or CABLES:
        b0, z0 = 1 / 3000, zeta_at(name, 1 / 3000)
        b1 = b0 * ZETA / z0
        z1 = zeta_at(name, b1)
        for _ in range(3):
            if abs(z1 - ZETA) < 0.005:
                break
            b0, z0, b1 = b1, z1, max(1e-6, b1 + (ZETA - z1) * (b1 - b0) / (z1 - z0 or 1e-9))
            z1 = zeta_at(name, b1)
        print(f'    "{name}": {b1:.3g},  # zeta1 = {z1:.3f}', flush=True)


if __name__ == "__main__":
    main()
