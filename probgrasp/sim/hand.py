"""The three-finger hand: dimensions, joint layout and its URDF.

A hand in the spirit of the Barrett BH8: a box palm; finger 3 fixed on one side, fingers 1 and
2 on the other side on a symmetric spread joint (0 to pi); each finger a proximal and a distal
link on revolute joints. As on the real hand one motor drives each finger: the distal joint
follows the proximal one at ``DISTAL_COUPLING`` (about 1/3) until the proximal link is stopped,
then it keeps closing alone (Barrett's TorqueSwitch). The coupling lives in the controller
(``probgrasp.sim.procedure``); the URDF holds independent joints so that both PyBullet and
pytorch-kinematics read the same file.

Hand frame (``palm``): origin at the palm's centre, +z the palm normal and approach direction,
+x from finger 3 towards fingers 1 and 2 (finger 3 closes along +x, fingers 1 and 2 along -x at
spread 0), +y completes the frame (fingers 1 and 2 sit at +y and -y).

``parts()`` is the one description of the hand, link by link; the committed
``models/hand/bh8.urdf`` is generated from it by ``python -m probgrasp.sim.hand`` (and the MuJoCo
model ``models/hand/bh8.xml`` by ``python -m probgrasp.sim.mjcf``); tests check that the files and
this module agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from probgrasp.io import atomic_write
from probgrasp.paths import shipped_models_dir

MODELS_DIR = shipped_models_dir()  # models/ in a checkout, the probgrasp._models package when installed
HAND_URDF = MODELS_DIR / "hand" / "bh8.urdf"

# Dimensions in metres, masses in kg (BH8-282: 1.2 kg, 125 mm fingers; palm widened so that the
# 82 mm mug fits between the fingers).
PALM_SIZE = (0.14, 0.09, 0.04)  # along x, y, z
PALM_MASS = 0.75
KNUCKLE_X = 0.06  # finger 3 at -x, fingers 1 and 2 at +x
SPREAD_Y = 0.025  # fingers 1 and 2 at +-y
KNUCKLE_HEIGHT = 0.025  # proximal joint above the palm face
KNUCKLE_SIZE = (0.025, 0.025, KNUCKLE_HEIGHT)
PROXIMAL_SIZE = (0.02, 0.025, 0.07)  # thickness (closing direction), width, length
DISTAL_SIZE = (0.018, 0.022, 0.058)
PROXIMAL_MASS = 0.08
DISTAL_MASS = 0.05
KNUCKLE_MASS = 0.05

PROXIMAL_LIMIT = math.radians(140.0)
DISTAL_LIMIT = math.radians(48.0)
SPREAD_LIMIT = math.pi
DISTAL_COUPLING = DISTAL_LIMIT / PROXIMAL_LIMIT  # ~0.34, the BH8's fixed link ratio
PROXIMAL_TORQUE = 2.0  # N m at the proximal joint (BH8 fingertip force about 15 N)
DISTAL_TORQUE = 1.0
SPREAD_TORQUE = 2.0

# The grasp centre: the point the closed fingers surround, 30 mm ahead of the palm face.
GRASP_CENTRE_Z = PALM_SIZE[2] / 2 + 0.03

FINGERS = ("f1", "f2", "f3")
# Pads in the order of GraspResult.pad_contacts.
PAD_LINKS = ("palm", "f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist")
# Finger flexion joints in the order of GraspResult.joint_angles.
FLEX_JOINTS = ("f1_j1", "f1_j2", "f2_j1", "f2_j2", "f3_j1", "f3_j2")
SPREAD_JOINTS = ("f1_spread", "f2_spread")
TIP_FRAMES = ("f1_tip", "f2_tip", "f3_tip")
PAD_FRAMES = tuple(f"{name}_pad" for name in PAD_LINKS)


@dataclass(frozen=True)
class _Box:
    size: tuple[float, float, float]
    mass: float
    centre: tuple[float, float, float]

    def inertia(self) -> tuple[float, float, float]:
        a, b, c = self.size
        k = self.mass / 12.0
        return k * (b * b + c * c), k * (a * a + c * c), k * (a * a + b * b)


@dataclass(frozen=True)
class Part:
    """One link of the hand and the joint that carries it (``parent`` None: the palm, the root).

    ``box`` None: a massless frame (a pad or a fingertip), no geometry. ``kind`` is
    ``"revolute"`` (about ``axis``, from ``lower`` to ``upper``, at most ``effort`` N m) or
    ``"fixed"``; ``xyz`` and ``rpy`` place the link's frame in its parent's at joint angle 0.
    """

    name: str
    parent: str | None = None
    box: _Box | None = None
    rgba: str = ""
    kind: str = "fixed"
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    joint_name: str | None = None  # None: ``<name>_fixed``

    @property
    def joint(self) -> str:
        return self.joint_name or f"{self.name}_fixed"


def parts() -> tuple[Part, ...]:
    """The hand, link by link, parents before children (the URDF's order)."""
    palm_face = PALM_SIZE[2] / 2
    out = [Part("palm", box=_Box(PALM_SIZE, PALM_MASS, (0, 0, 0)), rgba="0.3 0.3 0.3 1"),
           Part("palm_pad", "palm", xyz=(0, 0, palm_face)),
           Part("grasp_centre", "palm", xyz=(0, 0, GRASP_CENTRE_Z))]
    knuckle = _Box(KNUCKLE_SIZE, KNUCKLE_MASS, (0, 0, KNUCKLE_HEIGHT / 2))
    proximal = _Box(PROXIMAL_SIZE, PROXIMAL_MASS, (0, 0, PROXIMAL_SIZE[2] / 2))
    distal = _Box(DISTAL_SIZE, DISTAL_MASS, (0, 0, DISTAL_SIZE[2] / 2))
    for finger in FINGERS:
        mount = f"{finger}_knuckle"
        if finger == "f3":
            out.append(Part(mount, "palm", knuckle, "0.2 0.2 0.2 1", xyz=(-KNUCKLE_X, 0, palm_face), joint_name="f3_mount"))
        else:
            # Local +x of the knuckle points at finger 3 (rpy yaw pi); the two spread joints turn
            # their fingers in opposite senses so that one value opens both symmetrically.
            y = SPREAD_Y if finger == "f1" else -SPREAD_Y
            axis = (0, 0, 1) if finger == "f1" else (0, 0, -1)
            out.append(Part(mount, "palm", knuckle, "0.2 0.2 0.2 1", "revolute", (KNUCKLE_X, y, palm_face), (0, 0, math.pi), axis,
                            0.0, SPREAD_LIMIT, SPREAD_TORQUE, joint_name=f"{finger}_spread"))
        prox, dist = f"{finger}_prox", f"{finger}_dist"
        out += [Part(prox, mount, proximal, "0.75 0.75 0.8 1", "revolute", (0, 0, KNUCKLE_HEIGHT), upper=PROXIMAL_LIMIT,
                     effort=PROXIMAL_TORQUE, joint_name=f"{finger}_j1"),
                Part(f"{prox}_pad", prox, xyz=(PROXIMAL_SIZE[0] / 2, 0, PROXIMAL_SIZE[2] / 2)),
                Part(dist, prox, distal, "0.85 0.85 0.9 1", "revolute", (0, 0, PROXIMAL_SIZE[2]), upper=DISTAL_LIMIT,
                     effort=DISTAL_TORQUE, joint_name=f"{finger}_j2"),
                Part(f"{dist}_pad", dist, xyz=(DISTAL_SIZE[0] / 2, 0, DISTAL_SIZE[2] / 2)),
                Part(f"{finger}_tip", dist, xyz=(0, 0, DISTAL_SIZE[2]))]
    return tuple(out)


def fmt(values) -> str:
    """Numbers as a generated file writes them (6 significant digits)."""
    return " ".join(f"{v:.6g}" for v in values)


def _box_link(name: str, box: _Box, rgba: str) -> str:
    ixx, iyy, izz = box.inertia()
    return f"""  <link name="{name}">
    <inertial><origin xyz="{fmt(box.centre)}"/><mass value="{box.mass}"/>
      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>
    <visual><origin xyz="{fmt(box.centre)}"/><geometry><box size="{fmt(box.size)}"/></geometry>
      <material name="{name}_mat"><color rgba="{rgba}"/></material></visual>
    <collision><origin xyz="{fmt(box.centre)}"/><geometry><box size="{fmt(box.size)}"/></geometry></collision>
  </link>
"""


def _frame(name: str, parent: str, xyz) -> str:
    """A massless, collision-free frame (pad or fingertip) fixed to ``parent``."""
    # PyBullet gives a link without <inertial> a mass of 1 kg, so declare a negligible one.
    return f"""  <link name="{name}"><inertial><mass value="1e-4"/><inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial></link>
  <joint name="{name}_fixed" type="fixed"><parent link="{parent}"/><child link="{name}"/>
    <origin xyz="{fmt(xyz)}"/></joint>
"""


def _joint(part: Part) -> str:
    limit = f'\n    <limit lower="{part.lower:.6g}" upper="{part.upper:.6g}" effort="{part.effort}" velocity="2.0"/>' if part.kind == "revolute" else ""
    return f"""  <joint name="{part.joint}" type="{part.kind}"><parent link="{part.parent}"/><child link="{part.name}"/>
    <origin xyz="{fmt(part.xyz)}" rpy="{fmt(part.rpy)}"/><axis xyz="{fmt(part.axis)}"/>{limit}
  </joint>
"""


def build_urdf() -> str:
    """The hand's URDF text, from ``parts()``."""
    out = ['<?xml version="1.0"?>\n<!-- Generated by `python -m probgrasp.sim.hand`; do not edit. -->\n<robot name="bh8_like_hand">\n']
    for part in parts():
        if part.box is None:
            out.append(_frame(part.name, part.parent, part.xyz))
            continue
        out.append(_box_link(part.name, part.box, part.rgba))
        if part.parent is not None:
            out.append(_joint(part))
    out.append("</robot>\n")
    return "".join(out)


def write_urdf(path: Path = HAND_URDF) -> Path:
    return atomic_write(path, build_urdf())


if __name__ == "__main__":
    print(f"wrote {write_urdf()}")
