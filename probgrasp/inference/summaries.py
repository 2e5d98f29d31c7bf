"""Summaries of a weighted particle set: circular mean and wrapped covariance, the paper's
discrete entropy, a k-nearest-neighbour differential entropy, mean-shift modes and the
posterior's CDF at a pose (how calibration is scored)."""

from __future__ import annotations

import math

import torch

from probgrasp.inference.target import wrapped
from probgrasp.pose import wrap_angle, wrap_symmetric


def circular_mean(theta: torch.Tensor, weights: torch.Tensor, symmetry: int = 1) -> torch.Tensor:
    """Weighted circular mean of angles ``(N,)``: ``atan2(sum w sin k theta, sum w cos k theta) / k``
    for an object of symmetry order ``k`` (``k = 0``, full symmetry: as ``k = 1``)."""
    k = max(symmetry, 1)
    return torch.atan2((weights * torch.sin(k * theta)).sum(-1), (weights * torch.cos(k * theta)).sum(-1)) / k


def weighted_moments(poses: torch.Tensor, weights: torch.Tensor, symmetry: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(3,)`` (circular in theta) and covariance ``(3, 3)`` (theta residuals wrapped) of
    poses ``(N, 3)`` with normalised weights ``(N,)``; theta modulo the symmetry order (a box's
    particles at theta and theta + pi are the same pose)."""
    mean = torch.cat([weights @ poses[:, :2], circular_mean(poses[:, 2], weights, symmetry)[None]])
    residual = poses - mean
    residual[:, 2] = wrap_symmetric(residual[:, 2], max(symmetry, 1))
    return mean, (weights[:, None] * residual).T @ residual


def discrete_entropy(log_weights: torch.Tensor) -> torch.Tensor:
    """``-sum w log w`` of the normalised weights (the paper's estimate); ``(..., N) -> (...)``."""
    log_w = log_weights - torch.logsumexp(log_weights, -1, keepdim=True)
    return -(torch.exp(log_w) * torch.where(torch.isfinite(log_w), log_w, 0.0)).sum(-1)


def pose_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(A, B)`` between poses ``(A, 3)`` and ``(B, 3)``, angles wrapped
    (metres and radians mixed as they are: the differential entropy's units)."""
    return wrapped(a[:, None, :] - b[None, :, :]).norm(dim=-1)


def knn_entropy(poses: torch.Tensor, weights: torch.Tensor, k: int = 5, max_points: int = 2000,
                generator: torch.Generator | None = None) -> float:
    """Weighted Kozachenko-Leonenko differential entropy (nats, units m^2 rad) of particles
    ``(N, 3)`` with weights ``(N,)``:

        H = sum_i w_i [log V_3 + 3 log eps_i - log W_i] + log k - psi(k)

    where ``eps_i`` is the distance (angle wrapped) to particle ``i``'s ``k``-th nearest
    neighbour and ``W_i`` the weight those neighbours hold; with equal weights this is the
    classic estimator. Above ``max_points`` particles a random subset is used (weights
    renormalised), which keeps the pairwise distances ``O(max_points^2)``; ``k`` is at most
    ``N - 1``, and one particle has no entropy to estimate (NaN).
    """
    n = poses.shape[0]
    if n < 2:
        return math.nan  # one point: no neighbour to measure by
    k = min(k, n - 1)
    if n > max_points:
        generator = generator or torch.Generator().manual_seed(0)
        subset = torch.randperm(n, generator=generator)[:max_points]
        poses, weights = poses[subset], weights[subset]
    weights = weights / weights.sum()
    distances = pose_distances(poses, poses)
    distances.fill_diagonal_(math.inf)
    eps, neighbours = distances.topk(k, dim=1, largest=False)
    held = weights[neighbours].sum(1).clamp_min(1e-300)
    log_unit_ball = 1.5 * math.log(math.pi) - math.lgamma(2.5)
    per_point = log_unit_ball + 3 * torch.log(eps[:, -1].clamp_min(1e-12)) - torch.log(held)
    return float((weights * per_point).sum() + math.log(k) - torch.special.digamma(torch.tensor(float(k))))


def find_modes(poses: torch.Tensor, weights: torch.Tensor, bandwidth: tuple[float, float, float] = (0.01, 0.01, 0.2),
               max_points: int = 500, iterations: int = 30, min_mass: float = 0.05, tolerance: float = 1e-4) -> list[dict]:
    """Modes of a weighted particle set by Gaussian mean shift on up to ``max_points`` of the
    heaviest particles; each mode with its pose and the weight mass of the particles nearest to
    it. Modes holding less than ``min_mass`` are dropped. Sorted by mass.

    The mean shift stops after ``iterations`` or once no point moves more than ``tolerance``
    bandwidths; converged points closer than one bandwidth merge into the first of them (a
    greedy pass over the centres, not the points: the planners call this every decision)."""
    order = torch.argsort(weights, descending=True)[:max_points]
    seeds, w = poses[order], weights[order]
    h = torch.tensor(bandwidth, dtype=poses.dtype)
    # In bandwidth units: the position part of the kernel by one matrix product, the angle's
    # wrapped difference explicitly; (P, P) matrices only.
    s_xy, s_t = seeds[:, :2] / h[:2], seeds[:, 2] / h[2]
    period = 2 * math.pi / float(h[2])
    x_xy, x_t = s_xy.clone(), s_t.clone()
    for _ in range(iterations):
        d_t = torch.remainder(s_t[None, :] - x_t[:, None] + period / 2, period) - period / 2  # (P, P)
        sq = (x_xy * x_xy).sum(1, keepdim=True) + (s_xy * s_xy).sum(1)[None, :] - 2 * x_xy @ s_xy.T + d_t * d_t
        kernel = torch.exp(-0.5 * sq) * w[None, :]
        mass = kernel.sum(1, keepdim=True)
        total = mass.clamp_min(1e-300)  # a point far from every weighted particle stays where it is
        shift_xy = (kernel @ s_xy - mass * x_xy) / total
        shift_t = (kernel * d_t).sum(1, keepdim=True) / total
        x_xy, x_t = x_xy + shift_xy, x_t + shift_t[:, 0]
        if max(float(shift_xy.abs().max()), float(shift_t.abs().max())) < tolerance:
            break
    x = torch.cat([x_xy * h[:2], wrap_angle(x_t * h[2])[:, None]], dim=1)
    centres: list[torch.Tensor] = []
    left = torch.ones(len(x), dtype=torch.bool)
    while bool(left.any()):
        centre = x[int(left.nonzero()[0, 0])]
        centres.append(centre)
        left &= ((wrapped(x - centre) / h) ** 2).sum(-1) >= 1.0
    modes = torch.stack(centres)
    nearest = ((wrapped(poses[:, None, :] - modes[None, :, :]) / h) ** 2).sum(-1).argmin(1)
    mass = torch.zeros(len(modes), dtype=weights.dtype).index_add_(0, nearest, weights)
    return [{"pose": modes[i].tolist(), "mass": float(mass[i])} for i in torch.argsort(mass, descending=True) if mass[i] >= min_mass]


def weighted_cdf(values: torch.Tensor, weights: torch.Tensor, at: float) -> float:
    """The weighted empirical CDF of ``values (N,)`` at ``at``, ties counting half."""
    return float(weights[values < at].sum() + 0.5 * weights[values == at].sum())


def posterior_cdf(belief, truth, psi: float | None = None) -> dict:
    """The belief's CDF at the pose ``truth (3,)``: ``{"x", "y", "theta"}`` (theta modulo the object's
    symmetry, the circle cut opposite the belief's circular mean; no theta for a body of
    revolution), or with ``psi`` x and y read along the axes of a grasp approaching along ``psi``
    (x along the approach, y across it). For a calibrated belief each is uniform on [0, 1] over
    truths drawn from the prior: its central 90% interval holds the truth 90% of the time."""
    poses, weights = belief.poses, belief.weights
    tx, ty, tt = (float(v) for v in truth)
    if psi is not None:
        c, s = math.cos(psi), math.sin(psi)
        return {"x": weighted_cdf(c * poses[:, 0] + s * poses[:, 1], weights, c * tx + s * ty),
                "y": weighted_cdf(-s * poses[:, 0] + c * poses[:, 1], weights, -s * tx + c * ty)}
    out = {"x": weighted_cdf(poses[:, 0], weights, tx), "y": weighted_cdf(poses[:, 1], weights, ty)}
    k = belief.symmetry
    if k >= 1:
        centre = belief.mean()[2]
        out["theta"] = weighted_cdf(wrap_symmetric(poses[:, 2] - centre, k), weights, float(wrap_symmetric(torch.tensor(tt) - centre, k)))
    return out
