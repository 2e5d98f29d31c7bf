"""The pose offset of a grasp type's sensor model: its scale, chosen by held-out likelihood.

Each reading's GP errs by itself, but the readings of one grasp also err together: where the
simulator's response has a feature the GPs smooth over (an edge a finger slides off, a contact
that moves the object a little), every reading of the grasp looks as if it came from a
slightly different relative pose. ``SensorParams.offset_scale`` models that as one pose error
``delta ~ Normal(0, diag(sx^2, sy^2))`` per attempt along the hand frame's x and y, integrated
out with a 3-point rule per axis (``probgrasp.gp.prediction.offset_rule``). The scale is a
property of the data, not of a study: on held-out grasps, the simplest grid point (fewest
axes: none, one with a 3-point rule, two with 9 points; then the smallest scales) whose NLPD of
whole attempts (every site) is within one standard error of the best's (the paired difference
over the grasps: the one-standard-error rule), since the NLPD is flat near its minimum and a
larger scale widens every posterior. The learning rate (``probgrasp.gp.tempering``) is
estimated afterwards, on the likelihood with the offset.
"""

from __future__ import annotations

import itertools

import torch

from probgrasp.gp.dataset import GraspDataset

GRID_M = (0.0, 0.002, 0.004, 0.006, 0.008)  # per-axis candidate scales, metres


def offset_log_densities(models, data: GraspDataset, scale: tuple[float, float]) -> torch.Tensor:
    """``(n,)``: the log-density of each of ``data``'s attempts (joints, pads, approach, shake)
    under ``models`` (``GraspTypeModels``) with the pose offset ``scale`` (metres, x and y)."""
    from probgrasp.gp.tempering import site_log_liks

    log_lik = site_log_liks(models, data.readings(), models.symmetry, torch.tensor(scale, dtype=torch.float64))
    r = torch.as_tensor(data.relative, dtype=torch.float64)
    with torch.no_grad():
        return log_lik(r[None])["all"][0]


def choose_scale(log_densities: dict[tuple[float, float], torch.Tensor]) -> tuple[float, float]:
    """The one-standard-error choice among grid points ``{scale: (n,) log-densities}``."""
    best = max(log_densities, key=lambda s: float(log_densities[s].mean()))
    n = len(log_densities[best])

    def close_enough(scale) -> bool:
        gap = log_densities[best] - log_densities[scale]
        return float(gap.mean()) <= float(gap.std()) / n ** 0.5

    simplest = sorted(log_densities, key=lambda s: (sum(v > 0 for v in s), sum(s)))
    return next(s for s in simplest if close_enough(s))


def fit_offset_scale(models, held_out: GraspDataset) -> dict:
    """Choose the pose offset's scale of ``models`` on ``held_out`` grasps (module docstring),
    store it in ``models`` (``constants["offset_scale"]``); returns the grid's NLPD and the choice."""
    densities = {scale: offset_log_densities(models, held_out, scale) for scale in itertools.product(GRID_M, repeat=2)}
    chosen = choose_scale(densities)
    nlpd = {scale: -float(v.mean()) for scale, v in densities.items()}
    best = min(nlpd, key=nlpd.get)
    models.constants["offset_scale"] = torch.tensor(chosen, dtype=torch.float64)
    models.refresh()
    return {"offset_scale_m": list(chosen), "nlpd": nlpd[chosen], "nlpd_without": nlpd[(0.0, 0.0)], "best_scale_m": list(best),
            "nlpd_best": nlpd[best], "grasps": len(held_out), "grid": {f"{sx:.3f},{sy:.3f}": v for (sx, sy), v in nlpd.items()}}
