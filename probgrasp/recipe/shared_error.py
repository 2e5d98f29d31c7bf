"""Fitting what the likelihood cannot learn from single grasps, on simulated episodes.

Single held-out grasps say how each attempt's readings are distributed; they cannot say how the
errors of two attempts go together. Episodes can: the same object at the same true pose, two or
three grasps made where a belief put them. Per grasp type, on the episodes of the fit seeds:

* the **shared error** (``share``, ``lengthscale``: ``probgrasp.likelihood``) by maximum likelihood
  of the episodes' readings at their true poses, on a grid (``SHARES`` x ``LENGTHS_XY`` x
  ``LENGTHS_THETA``): the log score of the joint predictive, a proper scoring rule; kept only
  where it beats independent attempts by more than its parameters (AIC). Only the
  Gaussian part of the likelihood depends on them, so it alone is evaluated, batched over the
  episodes that made two or more attempts of the type;
* the **learning rate** by the sandwich on the same episodes (Pauli, Racugno and Ventura 2011;
  Lyddon, Holmes and Walker 2019): ``w = p / tr(H^-1 J)`` with ``H`` the mean negative Hessian and
  ``J`` the mean outer product of the score of the true pose (central differences; ``x, y,
  theta``, or ``x, y`` for a body of revolution) of every posterior the belief reports: after
  each of an episode's attempts of the type, the log-likelihood of the attempts so far (its
  prefixes). A bootstrap over episodes gives its interval. For a correct model ``J = H`` and
  ``w = 1``; the recipe keeps 1 unless the interval excludes it, so that a likelihood is not
  tempered without evidence that it needs it.

Shapes: ``R`` episodes, ``T`` attempts of one type in each (grouped by ``T``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch

from probgrasp.likelihood import (Calibration, GraspLikelihood, LIKELIHOOD_HEADS, TypeCalibration, attempt_terms, grasp_type, joint_covariance,
                                  masked_gaussian_terms, pose_kernel)
from probgrasp.gp.prediction import Readings
from probgrasp.pose import Grasp, Pose2D

SHARES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99)
LENGTHS_XY = (0.001, 0.002, 0.004, 0.008, 0.016, 0.032)  # m
LENGTHS_THETA = (0.05, 0.1, 0.2, 0.4, 0.8, 1.6)  # rad
STEPS = (1e-3, 1e-3, 1e-2)  # m, m, rad: central-difference steps of the pose


@dataclass
class Episode:
    """One simulated episode of one object: its true pose ``truth (3,)`` and its attempts,
    ``(Grasp, Readings)`` pairs in order."""

    truth: torch.Tensor
    attempts: list[tuple[Grasp, Readings]]


@dataclass
class _Group:
    """The episodes with ``T`` attempts of one type, stacked: relative poses ``r (R, T, 3)``, warped
    residuals ``z (R, T, 7)`` and which are present ``present (R, T, 7)``."""

    r: torch.Tensor
    z: torch.Tensor
    present: torch.Tensor


def _groups(models, kind: str, episodes: list[Episode]) -> list[_Group]:
    by_count: dict[int, list[list]] = {}
    for ep in episodes:
        mine = [(g, z, ep.truth) for g, z in ep.attempts if grasp_type(g) == kind]
        if len(mine) >= 2:
            by_count.setdefault(len(mine), []).append(mine)
    out = []
    for T, eps in sorted(by_count.items()):
        r = torch.stack([torch.stack([g.relative(Pose2D.from_tensor(truth)).as_tensor() for g, _, truth in ep]) for ep in eps])  # (R, T, 3)
        pred = models.predict(r, kind, heads=LIKELIHOOD_HEADS)
        readings = Readings(*(torch.stack([torch.stack([getattr(z, n) for _, z, _ in ep]) for ep in eps])
                              for n in ("joint_angles", "pads", "approach", "stable")))
        terms = attempt_terms(pred, readings)
        out.append(_Group(r, terms.z, terms.present.expand_as(terms.z)))
    return out


def gaussian_log_score(groups: list[_Group], reading_corr: torch.Tensor, share: float, lengthscale, symmetry: int) -> float:
    """The episodes' summed log density of their warped residuals (the part of the likelihood
    the shared error changes) under ``share`` and ``lengthscale``."""
    total = 0.0
    for g in groups:
        R, T = g.z.shape[:2]
        sigma = joint_covariance(pose_kernel(g.r[:, :, None], g.r[:, None], lengthscale, symmetry), reading_corr, share)
        total += float(masked_gaussian_terms(g.z.reshape(R, -1), sigma, g.present.reshape(R, -1)).sum())
    return total


def fit_shared_error(models, kind: str, episodes: list[Episode]) -> dict:
    """The ``share`` and ``lengthscale`` of ``kind`` maximising the episodes' log score on the grid,
    with the table of scores: ``{"share", "lengthscale", "log_score", "log_score_independent",
    "episodes", "grid"}``. With fewer than 10 episodes that made two attempts of the type the
    errors are taken as independent (``share = 0``)."""
    groups = _groups(models, kind, episodes)
    count = sum(len(g.z) for g in groups)
    C = models.types[kind].params.reading_corr
    symmetry = int(models.symmetry)
    independent = gaussian_log_score(groups, C, 0.0, TypeCalibration().lengthscale, symmetry) if groups else 0.0
    if count < 10:
        return {"share": 0.0, "lengthscale": list(TypeCalibration().lengthscale), "log_score": independent,
                "log_score_independent": independent, "episodes": count, "grid": []}
    thetas = LENGTHS_THETA if symmetry >= 1 else LENGTHS_THETA[:1]
    grid = []
    for share, lxy, lt in itertools.product(SHARES[1:], LENGTHS_XY, thetas):
        grid.append({"share": share, "lengthscale": [lxy, lxy, lt], "log_score": gaussian_log_score(groups, C, share, (lxy, lxy, lt), symmetry)})
    best = max(grid, key=lambda row: row["log_score"])
    if best["log_score"] - independent <= len(best["lengthscale"]) - (symmetry < 1) + 1:
        # AIC: the shared error's share and lengthscales must buy more log score than they cost.
        best = {"share": 0.0, "lengthscale": list(TypeCalibration().lengthscale), "log_score": independent}
    return {**best, "log_score_independent": independent, "episodes": count, "grid": grid}


def _stencil(p: int) -> torch.Tensor:
    """The ``1 + 2p + 2p(p - 1)`` unit shifts of a central-difference gradient and Hessian in ``p`` axes."""
    shifts = [torch.zeros(p)]
    for i in range(p):
        for sign in (1.0, -1.0):
            e = torch.zeros(p)
            e[i] = sign
            shifts.append(e)
    for i, j in itertools.combinations(range(p), 2):
        for si, sj in itertools.product((1.0, -1.0), repeat=2):
            e = torch.zeros(p)
            e[i], e[j] = si, sj
            shifts.append(e)
    return torch.stack(shifts).to(torch.float64)


def _derivatives(values: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient ``(p,)`` and Hessian ``(p, p)`` from ``values`` at ``_stencil(p)`` scaled by ``h (p,)``."""
    p = len(h)
    centre, plus, minus = values[0], values[1:1 + 2 * p:2], values[2:2 + 2 * p:2]
    grad = (plus - minus) / (2 * h)
    hess = torch.diag((plus - 2 * centre + minus) / h**2)
    corners = values[1 + 2 * p:].reshape(-1, 4)
    for k, (i, j) in enumerate(itertools.combinations(range(p), 2)):
        hess[i, j] = hess[j, i] = (corners[k, 0] - corners[k, 1] - corners[k, 2] + corners[k, 3]) / (4 * h[i] * h[j])
    return grad, hess


def episode_scores(likelihood: GraspLikelihood, kind: str, episodes: list[Episode]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The score ``(M, p)`` and Hessian ``(M, p, p)`` at the true pose of every prefix of every
    episode's ``kind`` attempts (the untempered log-likelihood of its first ``k`` such attempts,
    ``k = 1..T``), and the episode each belongs to ``(M,)``."""
    p = 3 if likelihood.symmetry >= 1 else 2
    h = torch.tensor(STEPS[:p], dtype=torch.float64)
    shifts = _stencil(p) * h
    grads, hessians, owner = [], [], []
    for e, ep in enumerate(episodes):
        mine = [(g, z) for g, z in ep.attempts if grasp_type(g) == kind]
        if not mine:
            continue
        poses = ep.truth[None].repeat(len(shifts), 1)
        poses[:, :p] += shifts
        prefixes = likelihood.attempt_log_likelihoods(mine, poses, tempered=False).cumsum(0)  # (T, S)
        for values in prefixes:
            g, H = _derivatives(values, h)
            grads.append(g)
            hessians.append(H)
            owner.append(e)
    if not grads:
        return torch.zeros(0, p, dtype=torch.float64), torch.zeros(0, p, p, dtype=torch.float64), torch.zeros(0, dtype=torch.long)
    return torch.stack(grads), torch.stack(hessians), torch.tensor(owner)


def sandwich_rate(grad: torch.Tensor, hess: torch.Tensor) -> float:
    """``p / tr(H^-1 J)`` of scores ``(R, p)`` and Hessians ``(R, p, p)``; NaN where the mean
    curvature is not negative definite."""
    H = -hess.mean(0)
    J = (grad[:, :, None] * grad[:, None, :]).mean(0)
    if not bool((torch.linalg.eigvalsh((H + H.T) / 2) > 0).all()):
        return float("nan")
    return float(grad.shape[1] / torch.trace(torch.linalg.solve(H, J)))


def fit_rate(likelihood: GraspLikelihood, kind: str, episodes: list[Episode], draws: int = 1000, seed: int = 0) -> dict:
    """The sandwich rate of ``kind`` on the episodes with its 95% bootstrap interval (episodes
    resampled), and the ``chosen_rate``: 1 when the interval holds 1 (or there are fewer than 20
    episodes), else the estimate."""
    grad, hess, owner = episode_scores(likelihood, kind, episodes)
    ids = owner.unique()
    n = len(ids)
    if n < 20:
        return {"episodes": n, "posteriors": len(grad), "sandwich": None, "interval": None, "rate": 1.0}
    estimate = sandwich_rate(grad, hess)
    g = torch.Generator().manual_seed(seed)
    members = [(owner == i).nonzero().reshape(-1) for i in ids]
    boot = []
    for draw in torch.randint(n, (draws, n), generator=g):
        ix = torch.cat([members[int(k)] for k in draw])
        boot.append(sandwich_rate(grad[ix], hess[ix]))
    boot = torch.tensor([b for b in boot if math.isfinite(b)], dtype=torch.float64)
    low, high = (float(boot.quantile(0.025)), float(boot.quantile(0.975))) if len(boot) > 20 else (float("nan"), float("nan"))
    rate = 1.0 if not math.isfinite(estimate) or not (low > 1.0 or high < 1.0) else estimate
    return {"episodes": n, "posteriors": len(grad), "sandwich": estimate, "interval": [low, high], "rate": rate}


def fit_calibration(models, episodes: list[Episode], seed: int = 0, progress=None) -> tuple[Calibration, dict]:
    """The ``Calibration`` of ``models`` from held-out ``episodes``: per grasp type the shared error
    (``fit_shared_error``) and then, with it, the rate (``fit_rate``); and the fit's report."""
    report, types = {}, {}
    for kind in models.grasp_types:
        shared = fit_shared_error(models, kind, episodes)
        lik = GraspLikelihood(models, Calibration({t: TypeCalibration(share=shared["share"], lengthscale=tuple(shared["lengthscale"]))
                                                   for t in models.grasp_types}))
        rate = fit_rate(lik, kind, episodes, seed=seed)
        types[kind] = TypeCalibration(share=shared["share"], lengthscale=tuple(shared["lengthscale"]), rate=rate["rate"],
                                      rate_interval=None if rate["interval"] is None else tuple(rate["interval"]))
        report[kind] = {"shared_error": {k: v for k, v in shared.items() if k != "grid"}, "rate": rate}
        if progress is not None:
            progress(kind, report[kind])
    return Calibration(types), report
