"""The cells the controller drives, side by side, all behind :class:`dloshape.core.Cell`.

- the **simulated** cell, :class:`SimulatedCell` (``dloshape.sim.DualArmCableEnv``): the MuJoCo
  cell, observed through the simulator's ground truth;
- the **perceived** cell, :class:`PerceivedCell` (:mod:`dloshape.cells.perceived`): the simulated
  cell seen through its two stereo cameras and the cable's markers, as the real system sees;
- the **real** cell, :class:`RealCell` (:mod:`dloshape.cells.real`): two safe arms and stereo
  perception of the real cable, assembled from a JSON file by :func:`build_real_cell`.
"""

from __future__ import annotations

from dloshape.cells.perceived import PerceivedCell
from dloshape.cells.real import RealCell, RealCellConfig, build_real_cell, load_real_config
from dloshape.core import Cell
from dloshape.sim.env import DualArmCableEnv as SimulatedCell

__all__ = ["Cell", "PerceivedCell", "RealCell", "RealCellConfig", "SimulatedCell", "build_real_cell",
           "load_real_config"]
