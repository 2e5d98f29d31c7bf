"""The pose offset of a grasp type's sensor model: its scale, chosen by held-out likelihood.

Each reading's GP errs by itself, but the readings of one grasp also err together: where the
simulator's response has a feature the GPs smooth over (an edge a finger slides off, a contact
that moves the object a little), every reading of the grasp looks as if it came from a
slightly different relative pose. ``SensorParams.offset_scale`` models that as one pose error
``delta ~ Normal(0, diag(sx^2, sy^2))`` per attempt along the hand frame's x and y, integrated
out with a 3-point rule per axis (``probgrasp.gp.prediction.offset_rule``). Its scale may grow
with the distance of the grasp from the object (``SensorParams.offset_knee``: the full scale
from ``|r_xy| = knee`` on, proportionally less nearer): the data are dense and the GPs accurate
where the hand meets the object centred, and an offset there only blurs what the readings say.
The scale and knee are a property of the data, not of a study: on held-out grasps, over a grid
of per-axis scales (0-12 mm) and knees (none, 1, 2, 4 cm), the NLPD of whole attempts (every
site) picks them by one of two rules (``RULES``): ``"1se"``, the simplest grid point (fewest
axes: none, one with a 3-point rule, two with 9 points; then no knee; then the smallest
scales; then the largest knee) within one standard error of the best's NLPD (the paired difference over the grasps),
since the NLPD is flat near its minimum and a larger scale widens every posterior; or
``"best"``, the grid point of the smallest NLPD. The learning rate
(``probgrasp.gp.tempering``) is estimated afterwards, on the likelihood with the offset.
"""

from __future__ import annotations

import itertools

import torch

from probgrasp.gp.dataset import GraspDataset

GRID_M = (0.0, 0.002, 0.004, 0.006, 0.008, 0.012)  # per-axis candidate scales, metres
KNEES_M = (0.0, 0.01, 0.02, 0.04)  # candidate knees (0: the same scale everywhere), metres
RULES = ("1se", "best")


def offset_log_densities(models, data: GraspDataset, scale: tuple[float, float], knee: float = 0.0) -> torch.Tensor:
    """``(n,)``: the log-density of each of ``data``'s attempts (joints, pads, approach, shake)
    under ``models`` (``GraspTypeModels``) with the pose offset ``scale`` (metres, x and y) and
    ``knee`` (metres; 0: none)."""
    from probgrasp.gp.tempering import site_log_liks

    log_lik = site_log_liks(models, data.readings(), models.symmetry, torch.tensor(scale, dtype=torch.float64), knee)
    r = torch.as_tensor(data.relative, dtype=torch.float64)
    with torch.no_grad():
        return log_lik(r[None])["all"][0]


def grid_points() -> list[tuple[float, float, float]]:
    """The ``(sx, sy, knee)`` grid: every pair of scales with every knee, and no offset once."""
    return [(0.0, 0.0, 0.0)] + [(sx, sy, knee) for sx, sy in itertools.product(GRID_M, repeat=2) if sx or sy for knee in KNEES_M]


def choose_scale(log_densities: dict[tuple, torch.Tensor], rule: str = "1se") -> tuple:
    """The choice among grid points ``{(sx, sy[, knee]): (n,) log-densities}`` by ``rule``
    (module docstring)."""
    if rule not in RULES:
        raise ValueError(f"unknown offset rule {rule!r}; known: {', '.join(RULES)}")
    best = max(log_densities, key=lambda s: float(log_densities[s].mean()))
    if rule == "best":
        return best
    n = len(log_densities[best])

    def close_enough(point) -> bool:
        gap = log_densities[best] - log_densities[point]
        return float(gap.mean()) <= float(gap.std()) / n ** 0.5

    # fewest axes, then no knee, then the smallest scales, then the largest knee (the least widening)
    simplest = sorted(log_densities, key=lambda s: (sum(v > 0 for v in s[:2]), sum(v > 0 for v in s[2:]), sum(s[:2]), -sum(s[2:])))
    return next(s for s in simplest if close_enough(s))


def fit_offset_scale(models, held_out: GraspDataset, rule: str = "1se") -> dict:
    """Choose the pose offset's scale and knee of ``models`` on ``held_out`` grasps by ``rule``
    (module docstring), store them in ``models`` (``constants["offset_scale"]``,
    ``constants["offset_knee"]``); returns the grid's NLPD and the choice."""
    densities = {point: offset_log_densities(models, held_out, point[:2], point[2]) for point in grid_points()}
    chosen, best = choose_scale(densities, rule), choose_scale(densities, "best")
    nlpd = {point: -float(v.mean()) for point, v in densities.items()}
    models.constants["offset_scale"] = torch.tensor(chosen[:2], dtype=torch.float64)
    models.constants["offset_knee"] = torch.tensor(chosen[2], dtype=torch.float64)
    models.refresh()
    return {"rule": rule, "offset_scale_m": list(chosen[:2]), "offset_knee_m": chosen[2], "nlpd": nlpd[chosen],
            "nlpd_without": nlpd[(0.0, 0.0, 0.0)], "best_scale_m": list(best[:2]), "best_knee_m": best[2], "nlpd_best": nlpd[best],
            "grasps": len(held_out), "grid": {f"{sx:.3f},{sy:.3f},{knee:.3f}": v for (sx, sy, knee), v in nlpd.items()}}
