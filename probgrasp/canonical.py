"""An object's canonical grasps: object-frame ``(psi, approach)`` pairs, the default set, the set
turned onto a footprint's principal axes, and that set reordered and extended from simulated
grasps (numpy; the description of an object, below the simulator and the planners)."""

from __future__ import annotations

import math

import numpy as np

from probgrasp.pose import wrap_angle

# Canonical grasps in the object frame: (approach direction psi in the object frame, approach).
# A side grasp from psi approaches along psi, i.e. from the side at psi + pi. Top grasps are
# listed once per finger orientation. The stability model decides which of them are good (the
# mug's handle side, say); none is excluded by hand.
SIDE_DIRECTIONS = tuple(k * math.pi / 4 for k in range(-3, 5))  # 8 directions, 45 degrees apart
TOP_DIRECTIONS = (0.0, math.pi / 2)


def principal_axis_angle(points: np.ndarray) -> float:
    """Angle of the major principal axis of planar points ``(V, 2)``, in ``[0, pi)``; 0 for a
    footprint without one (a disc)."""
    centred = points - points.mean(0)
    values, vectors = np.linalg.eigh(centred.T @ centred / max(1, len(points)))
    if values[1] <= 1.05 * values[0]:
        return 0.0
    angle = math.atan2(vectors[1, 1], vectors[0, 1])
    return angle % math.pi


def canonical_from_axes(axis_angle: float) -> list[tuple[float, str]]:
    """The default set turned onto a footprint's principal axes: 8 side directions 45 degrees
    apart and 2 top orientations, starting at ``axis_angle``."""
    side = [(float(wrap_angle(axis_angle + k * math.pi / 4)), "side") for k in range(8)]
    top = [(float(wrap_angle(axis_angle + k * math.pi / 2)), "top") for k in range(2)]
    return side + top


def canonical_from_data(base: list[tuple[float, str]], relative: dict[str, np.ndarray], stable: dict[str, np.ndarray],
                        centred: float = 0.02, bins: int = 16, extra: int = 2, min_stable: int = 3) -> list[tuple[float, str]]:
    """``base`` ordered by how often simulated centred grasps near each direction held, plus up
    to ``extra`` directions per type where they held most often and ``base`` has none.

    ``relative[type]``: ``(M, 3)`` relative poses ``r = G^-1 * O`` of the training grasps;
    ``stable[type]``: ``(M,)`` their outcomes. A centred grasp (``|r_xy| < centred``) approaches
    along ``psi = -r_theta`` in the object frame.
    """
    width = 2 * math.pi / bins
    scored = []
    for approach in dict.fromkeys(a for _, a in base):
        r, held = np.asarray(relative.get(approach, np.zeros((0, 3)))), np.asarray(stable.get(approach, np.zeros(0)), dtype=bool)
        near = np.hypot(r[:, 0], r[:, 1]) < centred if len(r) else np.zeros(0, dtype=bool)
        psi = -r[near, 2] if len(r) else np.zeros(0)
        held = held[near]

        def rate(direction: float) -> tuple[float, int]:
            close = np.abs(np.angle(np.exp(1j * (psi - direction)))) < width / 2
            return (float(held[close].mean()) if close.any() else 0.0, int(held[close].sum()))

        own = [(psi_b, approach) for psi_b, a in base if a == approach]
        found = []
        for k in range(bins):
            centre = -math.pi + (k + 0.5) * width
            fraction, count = rate(centre)
            far = all(abs(math.remainder(centre - b, 2 * math.pi)) > width / 2 for b, _ in own)
            if far and count >= min_stable:
                found.append((fraction, count, centre))
        found.sort(reverse=True)
        chosen = own + [(float(c), approach) for _, _, c in found[:extra]]
        scored += sorted(chosen, key=lambda g: rate(g[0]), reverse=True)
    return scored
