"""Candidate grasps: each object's canonical object-frame grasps placed at representative poses
of the belief (its modes, its mean and its heaviest particles) and, for planners that probe, at
poses where its hypotheses disagree, plus local perturbations."""

from __future__ import annotations

import torch

from probgrasp.canonical import SIDE_DIRECTIONS, TOP_DIRECTIONS
from probgrasp.pose import GraspSet, Pose2D, wrap_angle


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


def anchor_poses(belief, num_particles: int = 4) -> torch.Tensor:
    """Representative poses ``(A, 3)`` of a belief: its modes, its mean, its heaviest particles."""
    anchors = [torch.tensor(m["pose"], dtype=torch.float64) for m in belief.modes()]
    anchors.append(belief.mean())
    heaviest = torch.argsort(belief.weights, descending=True)[:num_particles]
    anchors += list(belief.poses[heaviest])
    return torch.stack(anchors)


PROBE_SPREAD = 1.5  # standard deviations out along each principal axis of a belief


def probing_anchors(belief, spread: float = PROBE_SPREAD) -> torch.Tensor:
    """Poses ``(P, 3)`` where a belief's hypotheses disagree, for candidates that probe rather than
    grasp: the midpoint of every pair of its modes, the mean moved ``spread`` standard deviations
    both ways along each principal axis of its position covariance, and the mean turned
    ``spread`` standard deviations of its heading both ways."""
    mean, cov = belief.mean(), belief.covariance()
    anchors = []
    modes = [torch.tensor(m["pose"], dtype=torch.float64) for m in belief.modes()]
    for i in range(len(modes)):
        for j in range(i + 1, len(modes)):
            a, b = modes[i], modes[j]
            anchors.append(torch.stack([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, a[2] + wrap_angle(b[2] - a[2]) / 2]))
    values, vectors = torch.linalg.eigh(cov[:2, :2])
    for k in range(2):
        step = spread * values[k].clamp_min(0).sqrt() * vectors[:, k]
        for sign in (1.0, -1.0):
            anchors.append(torch.cat([mean[:2] + sign * step, mean[2:]]))
    turn = spread * cov[2, 2].clamp_min(0).sqrt()
    for sign in (1.0, -1.0):
        anchors.append(torch.stack([mean[0], mean[1], wrap_angle(mean[2] + sign * turn)]))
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


def _anchors(belief, probe: bool) -> torch.Tensor:
    anchors = anchor_poses(belief)
    return torch.cat([anchors, probing_anchors(belief)]) if probe else anchors


def _canonical_at_anchors(belief, grasp_types: tuple[str, ...], probe: bool = False) -> GraspSet:
    if getattr(belief, "object_labels", None) is None:
        object_name = getattr(getattr(belief, "models", None), "object_name", None)
        return place_grasps(_anchors(belief, probe), canonical_grasps(grasp_types, object_name))
    sets = [place_grasps(_anchors(belief.given_object(name), probe), canonical_grasps(grasp_types, name))
            for name in plausible_objects(belief)]
    # Interleaved (each object's first grasp, then each one's second...), so that a cut to fewer
    # candidates keeps every plausible object's best-anchored grasps.
    order = torch.argsort(torch.cat([torch.arange(len(g)) for g in sets]), stable=True)
    poses = Pose2D(*(torch.cat([getattr(g.poses, a) for g in sets])[order] for a in ("x", "y", "theta")))
    approach = [a for g in sets for a in g.approach]
    return GraspSet(poses, [approach[i] for i in order])


def candidate_grasps(belief, grasp_types: tuple[str, ...], num_grasps: int = 200, seed: int = 0,
                     position_noise: float = 0.008, angle_noise: float = 0.15, probe: bool = False) -> GraspSet:
    """``num_grasps`` candidates: canonical grasps at the belief's anchors first, then local
    perturbations of them (Gaussian, ``position_noise`` m, ``angle_noise`` rad) up to the count.
    The canonical grasps are those of the belief's models' object (``canonical_grasps``); for a
    belief over the object's identity, every plausible object's (``plausible_objects``) at the
    anchors of its own particles, the most probable object first. With ``probe``, the anchors
    include the ``probing_anchors`` (after the representative ones, so a cut keeps those)."""
    base = _canonical_at_anchors(belief, grasp_types, probe)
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
