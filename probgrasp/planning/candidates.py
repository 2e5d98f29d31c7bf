"""Candidate grasps: each object's canonical object-frame grasps placed at representative poses
of the belief (its modes, its mean and its heaviest particles), plus local perturbations."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from probgrasp.pose import Grasp, GraspSet, Pose2D, wrap_angle

# Canonical grasps in the object frame: (approach direction psi in the object frame, approach).
# A side grasp from psi approaches along psi, i.e. from the side at psi + pi. Top grasps are
# listed once per finger orientation. The stability model decides which of them are good (the
# mug's handle side, say); none is excluded by hand.
SIDE_DIRECTIONS = tuple(k * math.pi / 4 for k in range(-3, 5))  # 8 directions, 45 degrees apart
TOP_DIRECTIONS = (0.0, math.pi / 2)


def canonical_grasps(grasp_types: tuple[str, ...] = ("side", "top"), object_name: str | None = None) -> list[tuple[float, str]]:
    """``(psi_in_object, approach)`` pairs for the grasp types the models know: the object's own
    set (a user object's ``canonical_grasps``) when ``object_name`` has one, else the default."""
    own = _object_canonical(object_name)
    if own is not None:
        out = [(psi, approach) for psi, approach in own if approach in grasp_types]
    else:
        out = []
        if "side" in grasp_types:
            out += [(psi, "side") for psi in SIDE_DIRECTIONS]
        if "top" in grasp_types:
            out += [(psi, "top") for psi in TOP_DIRECTIONS]
    if not out:
        raise ValueError(f"no canonical grasps for grasp types {grasp_types}; known: side, top")
    return out


def _object_canonical(object_name: str | None):
    if object_name is None:
        return None
    from probgrasp.sim.objects import registered_object  # the description only; nothing is simulated

    spec = registered_object(object_name)  # a user object is registered when its models are loaded
    return None if spec is None else spec.canonical_grasps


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


def anchor_poses(belief, num_particles: int = 4) -> torch.Tensor:
    """Representative poses ``(A, 3)`` of a belief: its modes, its mean, its heaviest particles."""
    anchors = [torch.tensor(m["pose"], dtype=torch.float64) for m in belief.modes()]
    anchors.append(belief.mean())
    heaviest = torch.argsort(belief.weights, descending=True)[:num_particles]
    anchors += list(belief.poses[heaviest])
    return torch.stack(anchors)


def place_grasps(anchors: torch.Tensor, canonical: list[tuple[float, str]]) -> GraspSet:
    """Every canonical grasp at every anchor: centred on the anchor, approach ``theta + psi``."""
    a = anchors.repeat_interleave(len(canonical), 0)
    psi = torch.tensor([c[0] for c in canonical], dtype=torch.float64).repeat(len(anchors))
    return GraspSet(Pose2D(a[:, 0], a[:, 1], wrap_angle(a[:, 2] + psi)), [c[1] for c in canonical] * len(anchors))


PLAUSIBLE = 0.02  # an object whose particles hold less posterior mass gets no canonical grasps of its own


def plausible_objects(belief, threshold: float = PLAUSIBLE) -> list[str]:
    """The objects of a belief with an ``object`` site whose probability is at least
    ``threshold`` (the most probable always), most probable first."""
    probs = belief.object_probs()
    ranked = sorted(probs, key=probs.get, reverse=True)
    return [name for i, name in enumerate(ranked) if i == 0 or probs[name] >= threshold]


def _canonical_at_anchors(belief, grasp_types: tuple[str, ...]) -> GraspSet:
    if getattr(belief, "object_labels", None) is None:
        object_name = getattr(getattr(belief, "models", None), "object_name", None)
        return place_grasps(anchor_poses(belief), canonical_grasps(grasp_types, object_name))
    sets = [place_grasps(anchor_poses(belief.given_object(name)), canonical_grasps(grasp_types, name)) for name in plausible_objects(belief)]
    # Interleaved (each object's first grasp, then each one's second...), so that a cut to fewer
    # candidates keeps every plausible object's best-anchored grasps.
    order = torch.argsort(torch.cat([torch.arange(len(g)) for g in sets]), stable=True)
    poses = Pose2D(*(torch.cat([getattr(g.poses, a) for g in sets])[order] for a in ("x", "y", "theta")))
    approach = [a for g in sets for a in g.approach]
    return GraspSet(poses, [approach[i] for i in order])


def candidate_grasps(belief, grasp_types: tuple[str, ...], num_grasps: int = 200, seed: int = 0,
                     position_noise: float = 0.008, angle_noise: float = 0.15) -> GraspSet:
    """``num_grasps`` candidates: canonical grasps at the belief's anchors first, then local
    perturbations of them (Gaussian, ``position_noise`` m, ``angle_noise`` rad) up to the count.
    The canonical grasps are those of the belief's models' object (``canonical_grasps``); for a
    belief over the object's identity, every plausible object's (``plausible_objects``) at the
    anchors of its own particles, the most probable object first."""
    base = _canonical_at_anchors(belief, grasp_types)
    if len(base) >= num_grasps:
        keep = torch.arange(num_grasps)
        return GraspSet(base.poses[keep], [base.approach[i] for i in keep])
    g = torch.Generator().manual_seed(seed)
    extra = num_grasps - len(base)
    source = torch.randint(len(base), (extra,), generator=g)
    noise = torch.randn((extra, 3), generator=g, dtype=torch.float64) * torch.tensor([position_noise, position_noise, angle_noise], dtype=torch.float64)
    p = base.poses
    poses = Pose2D(torch.cat([p.x, p.x[source] + noise[:, 0]]), torch.cat([p.y, p.y[source] + noise[:, 1]]),
                   torch.cat([p.theta, p.theta[source] + noise[:, 2]]))
    return GraspSet(poses, base.approach + [base.approach[i] for i in source])
