"""Candidate grasps: each object's canonical object-frame grasps placed at representative poses
of the belief (its modes, its mean and its heaviest particles), plus local perturbations."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from probgrasp.pose import Grasp, Pose2D, relative_pose, wrap_angle

# Canonical grasps in the object frame: (approach direction psi in the object frame, approach).
# A side grasp from psi approaches along psi, i.e. from the side at psi + pi. Top grasps are
# listed once per finger orientation. The stability model decides which of them are good (the
# mug's handle side, say); none is excluded by hand.
SIDE_DIRECTIONS = tuple(k * math.pi / 4 for k in range(-3, 5))  # 8 directions, 45 degrees apart
TOP_DIRECTIONS = (0.0, math.pi / 2)


def canonical_grasps(grasp_types: tuple[str, ...] = ("side", "top")) -> list[tuple[float, str]]:
    """``(psi_in_object, approach)`` pairs for the grasp types the models know."""
    out = []
    if "side" in grasp_types:
        out += [(psi, "side") for psi in SIDE_DIRECTIONS]
    if "top" in grasp_types:
        out += [(psi, "top") for psi in TOP_DIRECTIONS]
    if not out:
        raise ValueError(f"no canonical grasps for grasp types {grasp_types}; known: side, top")
    return out


@dataclass
class GraspSet:
    """``G`` grasps as tensors: ``poses`` a ``Pose2D`` of shape ``(G,)``; ``approach`` a list of
    ``G`` strings. Spread is 0 (the models' grasp types)."""

    poses: Pose2D
    approach: list[str]

    def __len__(self) -> int:
        return len(self.approach)

    def grasp(self, index: int) -> Grasp:
        p = self.poses[index]
        return Grasp(float(p.x), float(p.y), float(p.theta), approach=self.approach[index])

    def relative(self, poses: torch.Tensor) -> torch.Tensor:
        """``r = G^-1 * O`` for every grasp and particle: poses ``(N, 3)`` -> ``(G, N, 3)``."""
        frames = Pose2D(self.poses.x[:, None], self.poses.y[:, None], self.poses.theta[:, None])
        return relative_pose(frames, Pose2D.from_tensor(poses)).as_tensor()

    def types(self) -> dict[str, torch.Tensor]:
        """Indices ``(G_type,)`` of the grasps of each approach type."""
        out: dict[str, list[int]] = {}
        for i, a in enumerate(self.approach):
            out.setdefault(a, []).append(i)
        return {a: torch.tensor(ix) for a, ix in out.items()}

    @classmethod
    def from_grasps(cls, grasps: list[Grasp]) -> "GraspSet":
        t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        return cls(Pose2D(t([g.x for g in grasps]), t([g.y for g in grasps]), t([g.psi for g in grasps])), [g.approach for g in grasps])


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


def candidate_grasps(belief, grasp_types: tuple[str, ...], num_grasps: int = 200, seed: int = 0,
                     position_noise: float = 0.008, angle_noise: float = 0.15) -> GraspSet:
    """``num_grasps`` candidates: canonical grasps at the belief's anchors first, then local
    perturbations of them (Gaussian, ``position_noise`` m, ``angle_noise`` rad) up to the count."""
    base = place_grasps(anchor_poses(belief), canonical_grasps(grasp_types))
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
