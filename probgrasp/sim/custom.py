"""A researcher's own object, from a mesh (OBJ or STL) or a URDF, as a first-class object.

``create_object(name, path, directory, scale=..., mass=..., friction=...)`` measures the object,
writes what PyBullet loads into ``directory`` and describes it in ``directory/object.json``
(``probgrasp.sim.objects.write_object``), then registers it for this process.

A mesh is rotated so that its ``up`` axis points up, scaled by ``scale`` (mesh units to metres)
and moved into the object frame (origin on the table under the centre of its bounding box):
``visual.obj``. A non-convex mesh is decomposed with V-HACD into ``collision.obj`` (convex parts);
a convex one collides as its hull. A URDF is loaded as it is (its base frame is the object frame,
lifted so that it stands on the table); its meshes stay where the URDF points.

Derived as for the shipped objects: ``grasp_height`` and ``char_length`` half the height (a side
grasp no lower than ``MIN_GRASP_HEIGHT``, where the palm clears the table), ``footprint_radius``
the largest horizontal distance from the origin, ``size`` the bounding cylinder
``(footprint, footprint, height)``, canonical grasps along the footprint's principal axes
(``probgrasp.canonical.canonical_from_axes``; training reorders and extends them with
its stable grasps).
"""

from __future__ import annotations

import hashlib
import re
import shutil
from pathlib import Path

import numpy as np

from probgrasp import checks
from probgrasp.sim import meshes
from probgrasp.sim.objects import ObjectSpec, check_object_name, register_object, write_object

MIN_GRASP_HEIGHT = 0.05  # m: a side grasp's centre this high keeps the palm (9 cm wide) off the table
# What the hand can hold: fingers 13 cm long around a 14 x 9 cm palm.
MAX_FOOTPRINT_RADIUS = 0.12
MIN_HEIGHT = 0.02
MAX_HEIGHT = 0.40


def create_object(name: str, path, directory, scale: float = 1.0, mass: float = 0.3, friction: float = 0.6, up: str = "z",
                  symmetry: int = 1, rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.65, 1.0)) -> ObjectSpec:
    """Describe the mesh or URDF at ``path`` as object ``name`` in ``directory`` and register it.
    ``symmetry``: its rotational symmetry order about the vertical (``ObjectSpec.symmetry``:
    1 none, 2 a box, 0 a body of revolution); the models take the heading modulo it. Every
    argument and the mesh file itself are checked before anything is written; a failure leaves
    no directory that this call created."""
    check_object_name(name)
    if isinstance(symmetry, bool) or not isinstance(symmetry, int) or symmetry < 0:
        raise ValueError(f"symmetry must be a non-negative int (0: full rotational symmetry), got {symmetry!r}")
    scale = checks.positive(scale, "scale")
    mass = checks.positive(mass, "mass")
    friction = checks.positive(friction, "friction", allow_zero=True)
    if up not in meshes.UP_AXES:
        raise ValueError(f"up must be one of {', '.join(meshes.UP_AXES)}, got {up!r}")
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"no mesh or URDF at {path}")
    suffix = path.suffix.lower()
    if suffix not in meshes.MESH_SUFFIXES + (".urdf",):
        raise ValueError(f"{path} is not a mesh or URDF: give a .obj, .stl or .urdf file")
    if suffix == ".urdf" and (scale != 1.0 or up != "z"):
        raise ValueError("scale and up apply to meshes; a URDF carries its own mesh scale and orientation")
    mesh = None if suffix == ".urdf" else meshes.read_mesh(path)  # a file that is no mesh is refused before anything is written
    directory = Path(directory).resolve()
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"{directory} is a file, not a directory")
    created = not directory.exists()
    directory.mkdir(parents=True, exist_ok=True)
    try:
        return _describe(name, path, directory, mesh, scale, mass, friction, up, symmetry, rgba)
    except BaseException:
        if created:  # a failed description leaves no directory behind
            shutil.rmtree(directory, ignore_errors=True)
        raise


def _describe(name: str, path: Path, directory: Path, mesh, scale: float, mass: float, friction: float, up: str, symmetry: int,
              rgba) -> ObjectSpec:
    """``create_object``'s measuring and writing, its arguments checked: ``mesh`` the file's
    ``(vertices, faces)``, ``None`` for a URDF."""
    source = {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "scale": scale, "up": up}
    fields = _from_urdf(path) if mesh is None else _from_mesh(mesh, directory, scale, up, source)
    height, radius = fields.pop("height"), fields.pop("footprint_radius")
    if not MIN_HEIGHT <= height <= MAX_HEIGHT or radius > MAX_FOOTPRINT_RADIUS:
        raise ValueError(f"{path} at scale {scale} is {height * 100:.1f} cm tall with a footprint radius of {radius * 100:.1f} cm: "
                         f"the hand grasps objects {MIN_HEIGHT * 100:.0f} to {MAX_HEIGHT * 100:.0f} cm tall within "
                         f"{MAX_FOOTPRINT_RADIUS * 100:.0f} cm of their centre (is the mesh in millimetres? try --scale 0.001)")
    from probgrasp.canonical import canonical_from_axes

    axis = source["principal_axis"] = fields.pop("axis_angle")  # training re-derives the canonical grasps from it
    spec = ObjectSpec(name, "mesh", (radius, radius, height), mass=mass, friction=friction,
                      grasp_height=min(max(height / 2, MIN_GRASP_HEIGHT), height), char_length=height / 2,
                      footprint_radius=radius, rgba=tuple(rgba), symmetry=symmetry,
                      canonical_grasps=tuple(canonical_from_axes(axis)), **fields)
    write_object(spec, directory, source)
    return register_object(spec)


def _from_mesh(mesh: tuple[np.ndarray, np.ndarray], directory: Path, scale: float, up: str, source: dict) -> dict:
    vertices, faces = mesh
    vertices = vertices @ meshes.UP_AXES[up].T * scale
    low, high = vertices.min(0), vertices.max(0)
    vertices = vertices - np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
    volume, centroid = meshes.volume_and_centroid(vertices, faces)
    convex = meshes.is_convex(vertices, faces)
    if volume <= 0:  # open or inside-out: the hull's centroid stands in for the centre of mass
        from scipy.spatial import ConvexHull

        hull = ConvexHull(vertices)
        centroid = meshes.volume_and_centroid(vertices, hull.simplices)[1]
    visual = meshes.write_obj(directory / "visual.obj", vertices, faces)
    collision = visual if convex else meshes.decompose(visual, directory / "collision.obj", directory / "vhacd.log")
    source.update({"convex": bool(convex), "decomposition": None if convex else {"method": "V-HACD", **meshes.VHACD_OPTIONS}})
    return {"height": float(vertices[:, 2].max()), "footprint_radius": float(np.hypot(vertices[:, 0], vertices[:, 1]).max()),
            "axis_angle": _footprint_axis(vertices), "mesh_file": str(visual), "collision_file": str(collision),
            "files_sha256": hashlib.sha256(collision.read_bytes()).hexdigest(),
            "center_of_mass": tuple(float(c) for c in centroid)}


def _footprint_axis(vertices: np.ndarray) -> float:
    from probgrasp.canonical import principal_axis_angle
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices[:, :2])  # the footprint's outline, not the vertex density
    return principal_axis_angle(vertices[hull.vertices, :2])


def _from_urdf(path: Path) -> dict:
    from probgrasp.sim.installed import require

    require("pybullet", f"describing the URDF object {path} measures it in PyBullet")
    from probgrasp.sim.bullet import pybullet as p, quiet

    client = p.connect(p.DIRECT)
    try:
        with quiet():
            body = p.loadURDF(str(path), [0, 0, 0], [0, 0, 0, 1], physicsClientId=client)
        boxes = [p.getAABB(body, link, physicsClientId=client) for link in range(-1, p.getNumJoints(body, physicsClientId=client))]
    except p.error as e:
        raise ValueError(f"PyBullet cannot load the URDF {path}: {e}") from None
    finally:
        p.disconnect(client)
    low, high = np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)
    corners = np.array([[x, y] for x in (low[0], high[0]) for y in (low[1], high[1])])
    # The URDF and every mesh it names define the physics: hash them all.
    digest = hashlib.sha256(path.read_bytes())
    for name in sorted(set(re.findall(r'filename\s*=\s*"([^"]+)"', path.read_text()))):
        mesh = (path.parent / name).resolve()
        if mesh.is_file():
            digest.update(mesh.read_bytes())
    return {"height": float(high[2] - low[2]), "footprint_radius": float(np.hypot(corners[:, 0], corners[:, 1]).max()),
            "axis_angle": 0.0, "mesh_urdf": str(path), "origin_height": float(-low[2]), "files_sha256": digest.hexdigest()}
