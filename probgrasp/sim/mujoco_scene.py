"""The MuJoCo scene of an attempt: the table, the hand of ``models/hand/bh8.xml`` and one object on
free joints, compiled once per world.

The arm is a mocap body that the world moves; the palm hangs on it by a weld (as PyBullet's palm
hangs on a fixed constraint), gravity-compensated as an arm holds it. A palm that was itself the
mocap body would not carry the object: MuJoCo gives a mocap body no velocity, so friction would
hold the object where it is while the hand moved.

Collisions are what PyBullet collides, with its friction: every geom's own collision flags are
off and each colliding pair is declared (hand-object, hand-table, object-table), its friction
the product of the two bodies' coefficients as Bullet combines them (MuJoCo's own rule is the
larger of the two), its torsional friction the object's spinning friction in PyBullet.

Objects are built as PyBullet loads them: a box, a cylinder (MuJoCo's own, where PyBullet needs a
32-sided prism), a user mesh as the convex hulls of its collision parts, a URDF object (the mug)
as the convex hulls of the parts of each collision mesh of its base link (PyBullet's compound:
the mug's body and the pieces of its handle, the handle's hole open).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from probgrasp.sim import hand, meshes
from probgrasp.sim.mjcf import HAND_MJCF
from probgrasp.sim.objects import DATA_PATH, TABLE_HALF_EXTENT, ObjectSpec
from probgrasp.sim.procedure import DT, FINGER_FRICTION, TABLE_FRICTION

SUBSTEPS = 4  # MuJoCo steps per control step DT: the finger servos are stiff
SPINNING_FRICTION = 0.001  # m, the object's torsional friction (PyBullet's spinningFriction)
# Elliptic friction cones with a high impedance ratio: MuJoCo's default soft friction lets a held
# object creep out of the fingers during the lift (the box's and cylinder's top grasps dropped
# them; with these they hold, as in PyBullet).
IMPRATIO = 10.0
ARM_SOLREF = (0.01, 1.0)  # the weld's time constant (s) and damping ratio: about 1 mm of lag at the approach's speed
ARM_BODY = "arm"
OBJECT_BODY = "object"
TABLE_GEOM = "table"


def build_model(spec: ObjectSpec) -> mujoco.MjModel:
    """The compiled scene of ``spec`` (the object's body at the world origin: each attempt places it)."""
    scene = mujoco.MjSpec.from_file(str(HAND_MJCF))
    scene.option.timestep = DT / SUBSTEPS
    scene.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    scene.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    scene.option.impratio = IMPRATIO
    palm = scene.body("palm")
    palm.add_freejoint(name="palm")
    palm.gravcomp = 1.0
    scene.worldbody.add_body(name=ARM_BODY, mocap=True)
    scene.add_equality(type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY, name1="palm", name2=ARM_BODY, solref=list(ARM_SOLREF),
                       data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0])  # no offset: the palm sits on the arm's frame
    # A plane, whose colliders give a standing object several contacts; unlike PyBullet's 1 m
    # square table it has no edge (an object pushed past |x| or |y| = 0.5 m would not fall).
    scene.worldbody.add_geom(name=TABLE_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[TABLE_HALF_EXTENT, TABLE_HALF_EXTENT, 0.05],
                             rgba=[0.6, 0.5, 0.4, 1])
    body = scene.worldbody.add_body(name=OBJECT_BODY)
    body.add_freejoint()
    object_geoms = _add_object(scene, body, spec)
    hand_geoms = [part.name for part in hand.parts() if part.box is not None]
    for geom in scene.geoms:
        geom.contype = geom.conaffinity = 0
    for name in object_geoms:
        for other in hand_geoms:
            _pair(scene, other, name, FINGER_FRICTION * spec.friction, SPINNING_FRICTION)
        _pair(scene, TABLE_GEOM, name, TABLE_FRICTION * spec.friction, SPINNING_FRICTION)
    for other in hand_geoms:
        _pair(scene, other, TABLE_GEOM, FINGER_FRICTION * TABLE_FRICTION, 0.0)
    return scene.compile()


def _pair(scene: mujoco.MjSpec, geom1: str, geom2: str, friction: float, spinning: float) -> None:
    scene.add_pair(geomname1=geom1, geomname2=geom2, condim=4 if spinning else 3, friction=[friction, friction, spinning, 0.0, 0.0])


def _add_object(scene: mujoco.MjSpec, body, spec: ObjectSpec) -> list[str]:
    """Add ``spec``'s geoms to ``body`` (its frame the object frame: origin on the table under
    its centre); returns their names. Their masses add up to ``spec.mass``."""
    rgba = list(spec.rgba)
    if spec.mesh_file is not None:
        hulls = [(v, np.zeros(3), np.eye(3)) for v in meshes.read_obj_parts(spec.collision_file)]
    elif spec.shape == "mesh":
        hulls = _urdf_hulls(spec)
    elif spec.shape == "box":
        body.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in spec.size], pos=[0, 0, spec.height / 2],
                      mass=spec.mass, rgba=rgba)
        return ["object"]
    else:
        radius, _, height = spec.size
        body.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, height / 2, 0], pos=[0, 0, height / 2],
                      mass=spec.mass, rgba=rgba)
        return ["object"]
    volumes = np.array([ConvexHull(v).volume for v, _, _ in hulls])
    names = []
    for k, ((vertices, offset, R), volume) in enumerate(zip(hulls, volumes)):
        name = f"object_{k}"
        scene.add_mesh(name=name, uservert=(vertices @ R.T + offset).ravel().tolist(), inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX)
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, mass=spec.mass * volume / volumes.sum(), rgba=rgba)
        names.append(name)
    return names


def _urdf_hulls(spec: ObjectSpec) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(vertices (V, 3), offset (3,), R (3, 3))`` of each convex part of the collision meshes of a
    URDF object's base link: ``vertices @ R.T + offset`` in the object frame (the URDF's base origin
    is ``spec.origin_height`` above the table)."""
    path = Path(spec.mesh_urdf)
    path = path if path.is_absolute() else Path(DATA_PATH) / path
    robot = ET.parse(path).getroot()
    if robot.find("joint") is not None:
        raise NotImplementedError(f"the MuJoCo world builds URDF objects of one link; {path} has joints")
    hulls = []
    for collision in robot.find("link").findall("collision"):
        mesh = collision.find("geometry/mesh")
        if mesh is None:
            raise NotImplementedError(f"the MuJoCo world builds a URDF object's collision meshes; {path} has another geometry")
        origin = collision.find("origin")
        xyz = _floats(origin, "xyz", 3) if origin is not None else np.zeros(3)
        rpy = _floats(origin, "rpy", 3) if origin is not None else np.zeros(3)
        scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
        file = path.parent / mesh.get("filename")
        parts = meshes.read_obj_parts(file) if file.suffix.lower() == ".obj" else [meshes.read_mesh(file)[0]]
        offset, R = xyz + np.array([0.0, 0.0, spec.origin_height]), Rotation.from_euler("xyz", rpy).as_matrix()
        hulls += [(vertices * scale, offset, R) for vertices in parts]
    if not hulls:
        raise ValueError(f"{path} has no collision geometry")
    return hulls


def _floats(element, attribute: str, size: int) -> np.ndarray:
    values = np.array([float(v) for v in element.get(attribute, " ".join(["0"] * size)).split()])
    if values.shape != (size,) or not np.isfinite(values).all():
        raise ValueError(f"URDF origin {attribute}={element.get(attribute)!r} is not {size} finite numbers")
    return values


def wxyz_to_xyzw(q) -> list[float]:
    """A MuJoCo quaternion (w first) in the package's (and PyBullet's) order, w last."""
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def xyzw_to_wxyz(q) -> list[float]:
    return [float(q[3]), float(q[0]), float(q[1]), float(q[2])]
