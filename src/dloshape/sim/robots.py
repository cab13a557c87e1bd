"""UR5e and RB5-850E: kinematic tree, limits, masses and capsule collision geometry as data, and
the MJCF builder that turns an :class:`ArmSpec` into a prefixed ``<body>`` tree.

Sources: the UR5e tree follows MuJoCo Menagerie's ``universal_robots_ur5e`` (checked against UR's
published DH table to 1.5 mm), with UR's published link masses; the RB5-850E tree, masses and
centres of mass follow Rainbow Robotics' ``rb5_850e.urdf``, with capsules fitted to its collision
meshes. Inertia tensors are those of a solid cylinder the size of each link's main capsule (the
published tensors were not at hand); the servos are stiff enough that this hardly matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RB5_850E", "UR5E", "ArmSpec", "Capsule", "LinkSpec", "arm_xml"]

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Capsule:
    """A collision capsule (or cylinder) in its link's frame, aligned with one axis of that frame."""

    radius: float
    half_length: float
    pos: tuple[float, float, float]
    axis: str  # "x", "y" or "z"
    kind: str = "capsule"


@dataclass(frozen=True)
class LinkSpec:
    """One moving link: its frame relative to the parent, its joint and its inertial data."""

    name: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] | None
    joint: str
    axis: str
    range: tuple[float, float]
    mass: float
    com: tuple[float, float, float] | None  # None: centre of the main (first) capsule
    capsules: tuple[Capsule, ...]
    big: bool  # shoulder/elbow class (stronger servo) or wrist class


@dataclass(frozen=True)
class ArmSpec:
    """A 6-DoF arm: base geometry, links, the flange frame and servo settings."""

    name: str
    base_quat: tuple[float, float, float, float]
    base_capsule: Capsule
    links: tuple[LinkSpec, ...]
    flange_pos: tuple[float, float, float]  # in the last link's frame
    flange_axis: tuple[float, float, float]  # outward normal, in the last link's frame
    max_speed: float = math.pi  # rad/s, 180 deg/s on every joint of both arms
    torque_big: float = 150.0
    torque_small: float = 28.0

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint for link in self.links)


_TWO_PI = 2 * math.pi
_Q_Y = (1.0, 0.0, 1.0, 0.0)  # 90 deg about y (Menagerie's "1 0 1 0")

UR5E = ArmSpec(
    name="ur5e",
    base_quat=(1.0, 0.0, 0.0, 1.0),
    base_capsule=Capsule(0.075, 0.045, (0.0, 0.0, 0.045), "z", "cylinder"),
    links=(
        LinkSpec("shoulder_link", (0, 0, 0.163), None, "shoulder_pan", "z", (-_TWO_PI, _TWO_PI), 3.761, None,
                 (Capsule(0.06, 0.06, (0, 0, -0.04), "z"),), True),
        LinkSpec("upper_arm_link", (0, 0.138, 0), _Q_Y, "shoulder_lift", "y", (-_TWO_PI, _TWO_PI), 8.058,
                 (0, 0, 0.2125),
                 (Capsule(0.05, 0.2, (0, 0, 0.2), "z"), Capsule(0.06, 0.06, (0, -0.04, 0), "y")), True),
        LinkSpec("forearm_link", (0, -0.131, 0.425), None, "elbow", "y", (-math.pi, math.pi), 2.846, (0, 0, 0.2),
                 (Capsule(0.038, 0.19, (0, 0, 0.2), "z"), Capsule(0.055, 0.06, (0, 0.08, 0), "y")), True),
        LinkSpec("wrist_1_link", (0, 0, 0.392), _Q_Y, "wrist_1", "y", (-_TWO_PI, _TWO_PI), 1.37, None,
                 (Capsule(0.04, 0.07, (0, 0.05, 0), "y"),), False),
        LinkSpec("wrist_2_link", (0, 0.127, 0), None, "wrist_2", "z", (-_TWO_PI, _TWO_PI), 1.3, None,
                 (Capsule(0.04, 0.06, (0, 0, 0.04), "z"), Capsule(0.04, 0.04, (0, 0.02, 0.1), "y")), False),
        LinkSpec("wrist_3_link", (0, 0, 0.1), None, "wrist_3", "y", (-_TWO_PI, _TWO_PI), 0.365, None,
                 (Capsule(0.04, 0.02, (0, 0.08, 0), "y", "cylinder"),), False),
    ),
    flange_pos=(0.0, 0.1, 0.0),
    flange_axis=(0.0, 1.0, 0.0),
)

# RB5-850E: URDF joint origins (all rpy = 0, zero pose points straight up), elbow limited to
# +-165 deg as in Rainbow's specification; the URDF's "effort 10" is a placeholder, so the servo
# torque limits reuse the UR5e's (both are 5 kg-payload arms of the same size).
_ELBOW_RB = math.radians(165)
RB5_850E = ArmSpec(
    name="rb5_850e",
    base_quat=(1.0, 0.0, 0.0, 0.0),
    base_capsule=Capsule(0.0865, 0.045, (0.0, 0.0, 0.045), "z", "cylinder"),
    links=(
        LinkSpec("link1", (0, 0, 0.1692), None, "base", "z", (-_TWO_PI, _TWO_PI), 4.147,
                 (0.000057, -0.005795, -0.034516), (Capsule(0.06, 0.045, (0, 0, -0.02), "z"),), True),
        LinkSpec("link2", (0, 0, 0), None, "shoulder", "y", (-_TWO_PI, _TWO_PI), 9.633,
                 (-0.000037, -0.121603, 0.212933),
                 (Capsule(0.055, 0.2125, (0, -0.14, 0.2125), "z"), Capsule(0.06, 0.05, (0, -0.14, 0), "y"),
                  Capsule(0.06, 0.05, (0, -0.14, 0.425), "y")), True),
        LinkSpec("link3", (0, 0, 0.425), None, "elbow", "y", (-_ELBOW_RB, _ELBOW_RB), 3.915,
                 (0.000021, -0.015845, 0.202568), (Capsule(0.05, 0.196, (0, 0, 0.196), "z"),), True),
        LinkSpec("link4", (0, 0, 0.392), None, "wrist1", "y", (-_TWO_PI, _TWO_PI), 1.452,
                 (0.000057, -0.106332, 0.025881), (Capsule(0.041, 0.045, (0, -0.106, 0.008), "y"),), False),
        LinkSpec("link5", (0, -0.1107, 0.1107), None, "wrist2", "z", (-_TWO_PI, _TWO_PI), 1.454,
                 (-0.000028, -0.025911, -0.004363), (Capsule(0.041, 0.045, (0, 0, -0.005), "z"),), False),
        LinkSpec("link6", (0, 0, 0), None, "wrist3", "y", (-_TWO_PI, _TWO_PI), 0.243,
                 (-0.000002, -0.079964, -0.000494),
                 (Capsule(0.041, 0.018, (0, -0.0786, 0), "y", "cylinder"),), False),
    ),
    flange_pos=(0.0, -0.0967, 0.0),
    flange_axis=(0.0, -1.0, 0.0),
)


def _fmt(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _capsule_xml(c: Capsule, name: str, cls: str) -> str:
    a = _AXES[c.axis]
    p1 = [c.pos[i] - c.half_length * a[i] for i in range(3)]
    p2 = [c.pos[i] + c.half_length * a[i] for i in range(3)]
    return f'<geom name="{name}" class="{cls}" type="{c.kind}" size="{c.radius:.6g}" fromto="{_fmt(p1 + p2)}"/>'


def _inertial_xml(link: LinkSpec) -> str:
    c = link.capsules[0]
    com = link.com if link.com is not None else c.pos
    length = 2 * c.half_length + 2 * c.radius
    i_axial = 0.5 * link.mass * c.radius**2
    i_trans = link.mass * (3 * c.radius**2 + length**2) / 12
    diag = [i_axial if ax == c.axis else i_trans for ax in "xyz"]
    return f'<inertial pos="{_fmt(com)}" mass="{link.mass:.6g}" diaginertia="{_fmt(diag)}"/>'


def arm_xml(arm: ArmSpec, prefix: str, pos: tuple[float, float, float], quat: tuple[float, float, float, float],
            tool_xml: str, geom_class: str) -> str:
    """The ``<body>`` tree of one arm, all names prefixed ``"<prefix>/"``.

    Args:
        arm: The arm's data.
        prefix: Name prefix, ``"left"`` or ``"right"``.
        pos: Mount position of the base in the world.
        quat: Mount orientation (w, x, y, z), applied before the arm's own base rotation.
        tool_xml: Extra XML placed inside a ``<prefix>/flange`` body whose +z is the flange normal.
        geom_class: Default class of this arm's collision geoms (sets contype/conaffinity).
    """
    lines = [f'<body name="{prefix}/mount" pos="{_fmt(pos)}" quat="{_fmt(quat)}">',
             f'<body name="{prefix}/base" quat="{_fmt(arm.base_quat)}">',
             _capsule_xml(arm.base_capsule, f"{prefix}/base_geom", geom_class)]
    for k, link in enumerate(arm.links):
        quat_attr = f' quat="{_fmt(link.quat)}"' if link.quat is not None else ""
        servo = "big" if link.big else "small"
        lines.append(f'<body name="{prefix}/{link.name}" pos="{_fmt(link.pos)}"{quat_attr} gravcomp="1">')
        lines.append(_inertial_xml(link))
        lines.append(f'<joint name="{prefix}/{link.joint}" class="joint_{servo}" axis="{_fmt(_AXES[link.axis])}" '
                     f'range="{link.range[0]:.6g} {link.range[1]:.6g}"/>')
        for j, cap in enumerate(link.capsules):
            lines.append(_capsule_xml(cap, f"{prefix}/{link.name}_geom{j}", geom_class))
        if k == len(arm.links) - 1:
            lines.append(_flange_xml(arm, prefix, tool_xml))
    lines.extend(["</body>"] * (len(arm.links) + 2))
    return "\n".join(lines)


def _flange_xml(arm: ArmSpec, prefix: str, tool_xml: str) -> str:
    # A frame at the flange whose +z is the outward normal: rotate the link's flange axis onto z.
    ax = arm.flange_axis
    if ax == (0.0, 1.0, 0.0):
        quat = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)  # -90 deg about x maps +y to +z
    elif ax == (0.0, -1.0, 0.0):
        quat = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)  # +90 deg about x maps -y to +z
    else:
        raise ValueError(f"unsupported flange axis {ax}")
    return (f'<body name="{prefix}/flange" pos="{_fmt(arm.flange_pos)}" quat="{_fmt(quat)}" gravcomp="1">'
            f'<site name="{prefix}/flange_site" size="0.005"/>{tool_xml}</body>')
