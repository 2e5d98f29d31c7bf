"""Triangle meshes for user objects: reading OBJ and STL, writing OBJ, convexity, V-HACD.

Vertices are ``(V, 3)`` float64 arrays (metres once scaled), faces ``(F, 3)`` int arrays of
0-based vertex indices (polygons are fan-triangulated). An OBJ file may hold several parts
(``o`` groups); PyBullet collides with each part's convex hull, which is how a V-HACD
decomposition describes a non-convex object.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from probgrasp.io import atomic_write

MESH_SUFFIXES = (".obj", ".stl")
# A mesh is treated as convex when its volume is at least this fraction of its hull's.
CONVEX_VOLUME_RATIO = 0.97
# V-HACD settings (PyBullet's defaults except the voxel resolution, lowered from 1e6: about
# 1 s instead of 4 s for pybullet_data's duck, with the same handful of parts).
VHACD_OPTIONS = {"resolution": 300_000, "concavity": 0.0025, "maxNumVerticesPerCH": 64}
# Rotations taking the named mesh axis to +z (a mesh exported y-up, say).
UP_AXES = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # +y -> +z
    "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),  # +x -> +z
    "-z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
}


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` and triangles ``(F, 3)`` of an OBJ or STL file (ASCII or binary)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no mesh file at {path}")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        vertices, faces = _read_obj(path)
    elif suffix == ".stl":
        vertices, faces = _read_stl(path)
    else:
        raise ValueError(f"mesh {path} is neither OBJ nor STL (suffix {path.suffix!r}); give a .obj, .stl or .urdf file")
    if len(vertices) < 4 or len(faces) < 4:
        raise ValueError(f"mesh {path} has {len(vertices)} vertices and {len(faces)} faces: not a solid")
    if not np.isfinite(vertices).all():
        raise ValueError(f"mesh {path} has non-finite vertex coordinates")
    return vertices, faces


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An OBJ's vertices and fan-triangulated faces; ``ValueError`` naming the file and line of a
    vertex that is not three numbers or a face whose indices are not earlier vertices."""
    vertices, faces = [], []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        parts = line.split()
        if not parts or parts[0] not in ("v", "f"):
            continue
        try:
            if parts[0] == "v":
                if len(parts) < 4:
                    raise ValueError("a vertex needs three coordinates")
                vertices.append([float(v) for v in parts[1:4]])
                continue
            # "f 1 2 3", "f 1/1/1 2/2/2 3/3/3", negative indices count from the end.
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
            if len(idx) < 3 or not all(0 <= i < len(vertices) for i in idx):
                raise ValueError("a face needs at least three indices of vertices defined before it")
        except ValueError as e:
            raise ValueError(f"mesh {path}, line {number} ({line.strip()[:40]!r}) is not valid OBJ: {e}") from None
        faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def read_obj_parts(path) -> list[np.ndarray]:
    """Vertices ``(V_k, 3)`` of each part (``o`` group) of an OBJ file, those its faces use; a file
    without ``o`` lines is one part. What a simulator colliding with each part's convex hull
    needs (a V-HACD decomposition's parts)."""
    vertices, _ = read_mesh(path)  # checks every line and index
    parts, current, seen = [], [], 0
    for line in Path(path).read_text(errors="replace").splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "o" and current:
            parts.append(current)
            current = []
        elif fields[0] == "v":
            seen += 1
        elif fields[0] == "f":
            current += [i - 1 if i > 0 else seen + i for i in (int(v.split("/")[0]) for v in fields[1:])]
    parts.append(current)
    return [vertices[np.unique(part)] for part in parts if part]


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    count = struct.unpack("<I", data[80:84])[0] if len(data) >= 84 else -1
    if len(data) == 84 + 50 * count:  # binary: 80-byte header, count, 50 bytes per triangle
        records = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=count, offset=84)
        corners = records["v"].astype(np.float64).reshape(-1, 3)
    else:
        try:
            corners = np.array([[float(v) for v in line.split()[1:4]] for line in data.decode(errors="replace").splitlines()
                                if line.strip().startswith("vertex")], dtype=np.float64).reshape(-1, 3)
        except ValueError as e:  # a vertex line that is not three numbers
            raise ValueError(f"mesh {path} is neither binary STL nor valid ASCII STL: {e}") from None
    # STL repeats every corner: merge identical ones so the mesh is closed for the volume test.
    vertices, inverse = np.unique(corners, axis=0, return_inverse=True)
    return vertices, inverse.reshape(-1, 3).astype(np.int64)


def write_obj(path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """One-part OBJ of ``vertices (V, 3)`` and ``faces (F, 3)``, written atomically."""
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return atomic_write(path, "\n".join(lines) + "\n")


def volume_and_centroid(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray]:
    """Enclosed volume and its centroid ``(3,)`` of a closed, consistently oriented mesh
    (signed tetrahedra from the origin); the volume is negative for an inside-out mesh."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    volume = float(signed.sum())
    if abs(volume) < 1e-15:
        return 0.0, vertices.mean(0)
    return volume, ((a + b + c) * signed[:, None]).sum(0) / (4.0 * volume)


def is_convex(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether the mesh fills (``CONVEX_VOLUME_RATIO``) its convex hull; an open mesh is not."""
    from scipy.spatial import ConvexHull

    volume, _ = volume_and_centroid(vertices, faces)
    return abs(volume) >= CONVEX_VOLUME_RATIO * ConvexHull(vertices).volume


def decompose(mesh_obj, out_obj, log_file) -> Path:
    """V-HACD convex decomposition of ``mesh_obj`` into the multi-part OBJ ``out_obj`` (PyBullet's:
    ``ModuleNotFoundError`` without pybullet)."""
    from probgrasp.sim.installed import require

    require("pybullet", f"{mesh_obj} is concave: probgrasp splits a concave mesh into convex parts with PyBullet's V-HACD")
    from probgrasp.sim.bullet import pybullet as p, quiet

    out_obj = Path(out_obj)
    tmp = out_obj.with_name(out_obj.name + ".tmp.obj")
    client = p.connect(p.DIRECT)
    try:
        with quiet():  # V-HACD reports its progress on stdout
            p.vhacd(str(mesh_obj), str(tmp), str(log_file), physicsClientId=client, **VHACD_OPTIONS)
    finally:
        p.disconnect(client)
    if not tmp.exists() or not any(line.startswith("o ") for line in tmp.read_text().splitlines()):
        raise RuntimeError(f"V-HACD produced no convex parts for {mesh_obj} (log: {log_file})")
    tmp.replace(out_obj)
    return out_obj
