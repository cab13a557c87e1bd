"""Real arms behind one small protocol, each wrapped by a safety layer.

``ArmDriver`` is all a robot needs to provide; ``URDriver`` (ur_rtde, speedJ) and ``RB5Driver``
(rbpodo, move_speed_j) are thin adapters, imported only when used (optional extras
``dloshape[ur]`` and ``dloshape[rb5]``). ``SafeArm`` bounds every command, keeps a joint-limit
margin, stops the arm when commands stop arriving (watchdog) and on any exception. ``RealCell``
puts two safe arms and a node source together behind the same ``Cell`` interface as the simulator.
"""

from __future__ import annotations

from dloshape.robots.drivers import ArmDriver, RB5Driver, URDriver
from dloshape.robots.safety import SafeArm, SafetyConfig, SafetyStop

__all__ = ["ArmDriver", "RB5Driver", "SafeArm", "SafetyConfig", "SafetyStop", "URDriver"]
