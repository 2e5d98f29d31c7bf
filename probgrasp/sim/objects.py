"""The objects the hand grasps: geometry, mass, friction, and how to load them into PyBullet.

Each object's frame has its origin on the table under its centre (the mug's: under the centre
of its cylindrical body), z up; a planar pose ``(x, y, theta)`` places that frame on the table.

Three objects ship with the package (``OBJECTS``). A researcher's own object (a mesh or a URDF,
made by ``probgrasp.sim.custom.create_object``) is described by ``<models dir>/<name>/object.json``;
``get_object(name, models_dir=...)`` reads it from there (or from ``$PROBGRASP_MODELS_DIR``) and
keeps it in this process's registry, so that ``GraspWorld(name)`` finds it afterwards.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from probgrasp.io import atomic_write
from probgrasp.paths import shipped_models_dir

TABLE_HALF_EXTENT = 0.5  # the table top is a 1 m square centred on the world origin, at z = 0
OBJECT_SIDECAR = "object.json"
OBJECT_KIND = "probgrasp-object"
OBJECT_FORMAT_VERSION = 1
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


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
    mesh_urdf: str | None = None  # URDF for shape == "mesh": relative to DATA_PATH (the mug) or absolute
    rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0)
    extras: dict = field(default_factory=dict)
    symmetry: int = 1
    # A user mesh object: its visual mesh and collision parts (OBJ, already in the object frame,
    # metres), their sha256, the centre of mass (object frame); a URDF object: the height of its
    # base origin above the table. Shipped objects leave them at their defaults.
    mesh_file: str | None = None
    collision_file: str | None = None
    files_sha256: str | None = None
    center_of_mass: tuple[float, float, float] | None = None
    origin_height: float = 0.0
    # Object-frame canonical grasps ``((psi, approach), ...)`` for the planners; None: the default set.
    canonical_grasps: tuple[tuple[float, str], ...] | None = None

    @property
    def height(self) -> float:
        return self.size[2]


OBJECTS: dict[str, ObjectSpec] = {
    spec.name: spec
    for spec in (
        ObjectSpec("box", "box", (0.07, 0.05, 0.14), mass=0.30, friction=0.6, grasp_height=0.07, char_length=0.07, footprint_radius=0.043, rgba=(0.85, 0.55, 0.2, 1.0), symmetry=2),
        ObjectSpec("cylinder", "cylinder", (0.035, 0.035, 0.14), mass=0.30, friction=0.6, grasp_height=0.07, char_length=0.07, footprint_radius=0.035, rgba=(0.2, 0.6, 0.85, 1.0), symmetry=0),
        # pybullet_data's mug: body radius 41 mm, 100 mm tall, handle along +y out to 81 mm.
        # Bullet collides with the convex hull of each part of its collision mesh: the body and the
        # pieces of the handle, whose hole stays open.
        ObjectSpec("mug", "mesh", (0.041, 0.081, 0.10), mass=0.25, friction=0.6, grasp_height=0.05, char_length=0.05, footprint_radius=0.081, mesh_urdf="objects/mug.urdf", rgba=(0.9, 0.2, 0.2, 1.0)),
    )
}


_USER_OBJECTS: dict[str, ObjectSpec] = {}  # this process's user objects, by name


def get_object(name, models_dir=None) -> ObjectSpec:
    """The object called ``name`` (an ``ObjectSpec`` is returned as it is).

    Shipped objects first; with ``models_dir``, ``<models_dir>/<name>/object.json`` (registered
    for this process); without, an object registered earlier in this process, else the
    description in the default models directory (``$PROBGRASP_MODELS_DIR``, else the user's data
    directory: ``probgrasp.paths``). An unknown name lists the known ones.
    """
    if isinstance(name, ObjectSpec):
        return name
    if not isinstance(name, str):
        raise TypeError(f"object must be a name or an ObjectSpec, got {type(name).__name__}")
    if name in OBJECTS:
        return OBJECTS[name]
    if models_dir is None and name in _USER_OBJECTS:
        return _USER_OBJECTS[name]
    from probgrasp.paths import user_models_dir

    directory = user_models_dir(models_dir)
    if (directory / name / OBJECT_SIDECAR).is_file():
        return register_object(read_object(directory / name / OBJECT_SIDECAR))
    theirs = [n for n in known_objects(models_dir) if n not in OBJECTS]
    raise ValueError(f"unknown object {name!r} (looked in {directory}); known objects: {', '.join(sorted(OBJECTS))}"
                     + (f"; user objects: {', '.join(theirs)}" if theirs else ""))


def registered_object(name: str) -> ObjectSpec | None:
    """The shipped or registered object called ``name``, or None (no files are read)."""
    return OBJECTS.get(name) or _USER_OBJECTS.get(name)


def known_objects(models_dir=None) -> list[str]:
    """Shipped, registered and (in the user's models directory) described objects, sorted."""
    from probgrasp.paths import user_models_dir

    directory = user_models_dir(models_dir)
    described = [p.parent.name for p in directory.glob(f"*/{OBJECT_SIDECAR}")] if directory.is_dir() else []
    return sorted({*OBJECTS, *_USER_OBJECTS, *described})


def register_object(spec: ObjectSpec) -> ObjectSpec:
    """Make a user object known to this process by its name (a shipped name is refused)."""
    if not isinstance(spec, ObjectSpec):
        raise TypeError(f"spec must be an ObjectSpec, got {type(spec).__name__}")
    check_object_name(spec.name)
    _USER_OBJECTS[spec.name] = spec
    return spec


def check_object_name(name: str) -> str:
    """A name a user object may take: letters, digits, ``_ . -``; not a shipped object's."""
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ValueError(f"object name {name!r} must be 1 to 64 letters, digits, '_', '.' or '-', starting with a letter or digit")
    if name in OBJECTS:
        raise ValueError(f"object name {name!r} is a shipped object's; choose another name")
    return name


_FILE_FIELDS = ("mesh_file", "collision_file")


def write_object(spec: ObjectSpec, directory, source: dict | None = None) -> Path:
    """Write ``spec`` as ``directory/object.json`` (atomically); file fields are stored relative to
    ``directory`` when they lie inside it, so the directory can be moved. ``source``: provenance."""
    directory = Path(directory)
    data = asdict(spec)
    for key in _FILE_FIELDS:
        if data[key] is not None and Path(data[key]).parent == directory.resolve():
            data[key] = Path(data[key]).name
    payload = {"kind": OBJECT_KIND, "format_version": OBJECT_FORMAT_VERSION, **data, "source": source or {}}
    return atomic_write(directory / OBJECT_SIDECAR, json.dumps(payload, indent=2))


def read_object(path) -> ObjectSpec:
    """The ``ObjectSpec`` described by an ``object.json`` (``write_object``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"object description {path} is missing or unreadable ({e})") from e
    if not isinstance(data, dict) or data.get("kind") != OBJECT_KIND:
        raise ValueError(f"{path} is not a probgrasp object description")
    if data.get("format_version") != OBJECT_FORMAT_VERSION:
        raise ValueError(f"object description {path} has format version {data.get('format_version')}, this probgrasp reads "
                         f"version {OBJECT_FORMAT_VERSION}")
    names = {f.name for f in fields(ObjectSpec)}
    values = {k: v for k, v in data.items() if k in names}
    for key in _FILE_FIELDS:
        if values.get(key) is not None:
            values[key] = str((path.parent / values[key]).resolve())
            if not Path(values[key]).is_file():
                raise ValueError(f"object description {path} names {key} {values[key]}, which does not exist")
    for key in ("size", "rgba", "center_of_mass"):
        if values.get(key) is not None:
            values[key] = tuple(values[key])
    if values.get("canonical_grasps") is not None:
        values["canonical_grasps"] = tuple((float(psi), str(approach)) for psi, approach in values["canonical_grasps"])
    return ObjectSpec(**values)


def load_object(client: int, spec: ObjectSpec, position, orientation) -> int:
    """Create ``spec`` in PyBullet client ``client`` at a base position and xyzw quaternion."""
    from probgrasp.sim.bullet import pybullet as p

    if spec.mesh_file is not None:
        # A user mesh, already in the object frame: the collision OBJ's parts become a compound
        # of convex hulls (one part: the mesh's hull).
        collision = p.createCollisionShape(p.GEOM_MESH, fileName=spec.collision_file, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_MESH, fileName=spec.mesh_file, rgbaColor=spec.rgba, physicsClientId=client)
        body = p.createMultiBody(spec.mass, collision, visual, basePosition=position, baseOrientation=orientation,
                                 baseInertialFramePosition=list(spec.center_of_mass or (0.0, 0.0, spec.height / 2)),
                                 physicsClientId=client)
    elif spec.shape == "mesh":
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
    return spec.origin_height if spec.shape == "mesh" else spec.height / 2


# Where a shipped object's relative ``mesh_urdf`` lies: the package's models (the mug's URDF and
# meshes, copied from pybullet_data, so that no world needs PyBullet to load it).
DATA_PATH = str(shipped_models_dir())
