"""The objects the hand grasps: geometry, mass, friction, and how to load them into PyBullet.

Each object's frame has its origin on the table under its centre (the mug's: under the centre
of its cylindrical body), z up; a planar pose ``(x, y, theta)`` places that frame on the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pybullet_data

TABLE_HALF_EXTENT = 0.5  # the table top is a 1 m square centred on the world origin, at z = 0


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object.

    ``size`` is ``(x, y, z)`` full extents for a box, ``(radius, radius, height)`` for a
    cylinder, the bounding body for a mesh. ``grasp_height`` is the height of a side grasp's
    centre; ``char_length`` the torque scale (metres) used by the Ferrari-Canny epsilon;
    ``footprint_radius`` bounds the object's extent on the table (for the on-table check).
    ``symmetry`` is its rotational symmetry order about the vertical: it looks the same after a
    turn of ``2 pi / symmetry`` (box: 2; 0 for full symmetry, the cylinder; 1 for none); the
    learned models take the heading modulo it.
    """

    name: str
    shape: str  # "box", "cylinder" or "mesh"
    size: tuple[float, float, float]
    mass: float
    friction: float
    grasp_height: float
    char_length: float
    footprint_radius: float
    mesh_urdf: str | None = None  # pybullet_data-relative URDF for shape == "mesh"
    rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0)
    extras: dict = field(default_factory=dict)
    symmetry: int = 1

    @property
    def height(self) -> float:
        return self.size[2]


OBJECTS: dict[str, ObjectSpec] = {
    spec.name: spec
    for spec in (
        ObjectSpec("box", "box", (0.07, 0.05, 0.14), mass=0.30, friction=0.6, grasp_height=0.07, char_length=0.07, footprint_radius=0.043, rgba=(0.85, 0.55, 0.2, 1.0), symmetry=2),
        ObjectSpec("cylinder", "cylinder", (0.035, 0.035, 0.14), mass=0.30, friction=0.6, grasp_height=0.07, char_length=0.07, footprint_radius=0.035, rgba=(0.2, 0.6, 0.85, 1.0), symmetry=0),
        # pybullet_data's mug: body radius 41 mm, 100 mm tall, handle along +y out to 81 mm.
        # Bullet collides with the convex hull of its collision mesh, so the handle's hole is filled.
        ObjectSpec("mug", "mesh", (0.041, 0.081, 0.10), mass=0.25, friction=0.6, grasp_height=0.05, char_length=0.05, footprint_radius=0.081, mesh_urdf="objects/mug.urdf", rgba=(0.9, 0.2, 0.2, 1.0)),
    )
}


def get_object(name: str) -> ObjectSpec:
    """The registered object called ``name``; an unknown name lists the known ones."""
    try:
        return OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; known objects: {', '.join(sorted(OBJECTS))}") from None


def load_object(client: int, spec: ObjectSpec, position, orientation) -> int:
    """Create ``spec`` in PyBullet client ``client`` at a base position and xyzw quaternion."""
    import pybullet as p

    if spec.shape == "mesh":
        body = p.loadURDF(spec.mesh_urdf, position, orientation, physicsClientId=client)
    else:
        if spec.shape == "box":
            half = [s / 2 for s in spec.size]
            collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
            visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=spec.rgba, physicsClientId=client)
        else:
            radius, _, height = spec.size
            # A 32-sided convex prism: Bullet's implicit cylinder gives violent contacts
            # against box fingers (objects shot across the table).
            collision = p.createCollisionShape(p.GEOM_MESH, vertices=_prism_vertices(radius, height), physicsClientId=client)
            visual = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=spec.rgba, physicsClientId=client)
        # Primitive shapes are centred on their body frame: lift them by half their height.
        body = p.createMultiBody(spec.mass, collision, visual, basePosition=position, baseOrientation=orientation,
                                 baseInertialFramePosition=[0, 0, 0], physicsClientId=client)
    p.changeDynamics(body, -1, mass=spec.mass, lateralFriction=spec.friction, rollingFriction=0.0, spinningFriction=0.001,
                     physicsClientId=client)
    return body


def _prism_vertices(radius: float, height: float, sides: int = 32) -> list[list[float]]:
    angles = [2 * math.pi * k / sides for k in range(sides)]
    return [[radius * math.cos(a), radius * math.sin(a), z] for z in (-height / 2, height / 2) for a in angles]


def base_offset_z(spec: ObjectSpec) -> float:
    """Height of the PyBullet body origin above the object frame (primitives are centred)."""
    return 0.0 if spec.shape == "mesh" else spec.height / 2


DATA_PATH = pybullet_data.getDataPath()
