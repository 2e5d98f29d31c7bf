"""Ferrari-Canny grasp quality (epsilon, the "Q1"/L1 metric) for point contacts with friction.

Conventions
-----------
* ``normals[i]`` is the unit contact normal pointing INTO the object: the direction of the
  normal force that the hand applies ON the object at ``points[i]``.
* PyBullet: ``getContactPoints(bodyA=hand, bodyB=object)`` reports ``contactNormalOnB``
  pointing from B (object) towards A (hand), i.e. out of the object. The force on the object
  is along minus that vector, so callers in simulation must pass ``-contactNormalOnB``.
* Coulomb friction is linearised: each cone becomes ``num_edges`` edge forces
  ``n + mu * (cos a_k t1 + sin a_k t2)``, ``a_k = 2 pi k / num_edges``. Edges are NOT
  normalised to unit length: each has unit normal component (unit normal force), so the
  polygon is inscribed in the exact cone and doubling ``num_edges`` only adds edges
  (epsilon never decreases as ``num_edges`` doubles).
* Wrenches are ``[f, (p - center) x f / char_length]``. ``epsilon`` uses as ``char_length``
  the largest distance of a contact from ``center`` (default: the contacts' centroid). That
  makes the 6-D wrench space unit-free, and epsilon invariant to the object's size (scaling
  every contact about the center) and to where the object frame's origin is (rigid
  translations), as well as to rotations of the contacts.
* Rotation caveat: the tangent basis (t1, t2) is a fixed function of n, so rotating a grasp
  also turns each cone polygon about its normal. For ``friction > 0`` the result is then equal
  only up to the linearisation error (about ``1 - cos(pi / num_edges)`` relative); it is exact
  for ``friction == 0`` and for any pure translation.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

__all__ = ["friction_cone_edges", "contact_wrenches", "epsilon"]

_RANK_TOL = 1e-9  # relative singular-value threshold for "wrenches span < 6 dimensions"
_INSIDE_TOL = 1e-12  # the origin must lie at least this far inside every facet


def _as_finite(name: str, x, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or a.shape[0] == 0:
        raise ValueError(f"{name} must have shape (M, {', '.join(map(str, shape_tail))}) with M >= 1, "
                         f"got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _check_friction(friction: float, num_edges: int) -> None:
    if not np.isfinite(friction) or friction < 0:
        raise ValueError(f"friction must be finite and >= 0, got {friction}")
    if int(num_edges) != num_edges or num_edges < 3:
        raise ValueError(f"num_edges must be an integer >= 3, got {num_edges}")


def _unit_normals(normals) -> np.ndarray:
    n = _as_finite("normals", normals, (3,))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("normals contains a zero-length normal")
    return n / norm


def _center(p: np.ndarray, center) -> np.ndarray:
    if center is None:
        return p.mean(axis=0)
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be a finite (3,) vector, got {center!r}")
    return c


def friction_cone_edges(normals: np.ndarray, friction: float, num_edges: int = 8) -> np.ndarray:
    """Linearised Coulomb cones.

    normals: (M, 3) inward normals (normalised here). Returns (M, num_edges, 3) edge forces
    ``n + mu (cos a_k t1 + sin a_k t2)``, ``a_k = 2 pi k / num_edges``: unit normal component,
    length ``sqrt(1 + mu^2)`` (not normalised). With ``friction == 0`` all edges equal n.
    """
    _check_friction(friction, num_edges)
    n = _unit_normals(normals)
    # t1 = n x (coordinate axis least aligned with n); t2 = n x t1. Deterministic in n.
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    t1 = np.cross(n, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    a = 2.0 * np.pi * np.arange(int(num_edges)) / int(num_edges)
    tang = np.cos(a)[None, :, None] * t1[:, None, :] + np.sin(a)[None, :, None] * t2[:, None, :]
    return n[:, None, :] + friction * tang


def contact_wrenches(points, normals, friction, num_edges=8, center=None, char_length=1.0) -> np.ndarray:
    """Primitive contact wrenches.

    points, normals: (M, 3); center: (3,) or None (centroid of points); char_length > 0.
    Returns (M * num_edges, 6), rows ``[f, (p - center) x f / char_length]`` ordered contact-major.
    """
    p = _as_finite("points", points, (3,))
    edges = friction_cone_edges(normals, friction, num_edges)  # validates normals
    if edges.shape[0] != p.shape[0]:
        raise ValueError(f"points and normals must have the same length, got {p.shape[0]} and "
                         f"{edges.shape[0]}")
    c = _center(p, center)
    if not np.isfinite(char_length) or char_length <= 0:
        raise ValueError(f"char_length must be finite and > 0, got {char_length}")
    f = edges.reshape(-1, 3)
    r = np.repeat(p - c, edges.shape[1], axis=0)
    return np.hstack([f, np.cross(r, f) / char_length])


def epsilon(points, normals, friction, num_edges=8, center=None, char_length=None) -> float:
    """Ferrari-Canny epsilon: radius of the largest origin-centred ball in conv(wrenches).

    points, normals: (M, 3); friction mu >= 0; center: (3,) or None (centroid of points).
    char_length: torque scale in metres; None -> max_i |p_i - center| (1.0 if that is 0).
    Returns min over hull facets of the origin's distance, or 0.0 when the origin is not
    strictly inside the hull, when there are fewer than 7 distinct wrenches, or when the
    wrenches span fewer than 6 dimensions (also any QhullError).
    """
    p = _as_finite("points", points, (3,))
    c = _center(p, center)
    if char_length is None:
        d = float(np.linalg.norm(p - c, axis=1).max())
        char_length = d if d > 0 else 1.0
    w = contact_wrenches(p, normals, friction, num_edges, c, char_length)
    w = np.unique(w, axis=0)  # friction == 0 gives num_edges identical copies per contact
    if w.shape[0] < 7:
        return 0.0
    s = np.linalg.svd(w, compute_uv=False)
    if s[5] <= _RANK_TOL * s[0]:
        return 0.0
    try:
        hull = ConvexHull(w)
    except QhullError:
        return 0.0
    # equations rows [a, b] with |a| = 1 and a.x + b <= 0 inside: distance of origin is -b.
    eps = float(-hull.equations[:, -1].max())
    return eps if eps > _INSIDE_TOL else 0.0
