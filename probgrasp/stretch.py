"""A likelihood widened or sharpened along the hand frame's axes about its peak.

A power ``p(z | r)^w`` (``probgrasp.gp.tempering``) widens every axis of the relative pose by
the same factor; the calibration against the simulator says the errors differ by axis (the
box's belief is too narrow across the approach, ``y``, and too wide along it, ``x``). The curvature adjustment of a misspecified likelihood (Chandler and Bate 2007,
"Inference for clustered data using the independence loglikelihood", Biometrika 94; Ribatet,
Cooley and Davison 2012 for its use in Bayesian updates) moves the poses instead:

    l_adj(r) = w * l(r_hat + S^-1 (r - r_hat)),    S = diag(stretch)  (hand-frame x, y, theta)

where ``r_hat`` is the peak of the attempt's untempered log-likelihood over relative poses. The
value at the peak is unchanged (so the power ``w`` still sets the likelihood's size where it is
compared, across objects), and the likelihood is ``stretch_a`` times as wide along axis ``a``.
``r_hat`` depends on the readings only (not on the particles): ``find_peak`` is deterministic,
so every evaluation of an attempt's likelihood (the update, every MCMC move, a replay) scores
the same function of the pose. It is applied only to attempts that touched the object: after a
miss the likelihood is a plateau whose edge, not a peak, carries the information, and stretching
about a point of the plateau would move the edge. A stretch may differ by what the touch gave
(``STRETCH_OUTCOMES``: the shake test failed or held), since the calibration against the
simulator can be too narrow after one outcome and too wide after the other on the same axis;
measured, none ships (README, calibration step 15): after a touch that failed the peak need not
be near the truth, and a stretch moves every pose towards it.

Only the belief's likelihood (the Pyro model's sites, hence the update, rejuvenation and the
recovery) is stretched. The planners' simulated updates (``probgrasp.planning.expected``) read
the unstretched one: a peak per simulated reading would cost a search per candidate and reading.
"""

from __future__ import annotations

from typing import Callable

import torch

from probgrasp.pose import wrap_symmetric

SEARCH_HALF_WIDTH_M = 0.12  # the relative poses searched (the training data's range)
GLOBAL_POINTS = 2048  # Sobol points over the whole range
LOCAL_ROUNDS, LOCAL_POINTS = 6, 128  # then Gaussian refinement about the best so far, halving its scale each round
LOCAL_SCALE = (0.005, 0.005, 0.1)  # m, m, rad: the first round's
STRETCH_OUTCOMES = ("failed", "held")  # the rows of a (2, 3) stretch: the attempt touched and the shake test failed; it held


def find_peak(log_lik: Callable[[torch.Tensor], torch.Tensor], symmetry: int) -> torch.Tensor:
    """The relative pose ``(3,)`` float64 maximising ``log_lik(r (M, 3)) -> (M,)`` over
    ``|x|, |y| <= SEARCH_HALF_WIDTH_M`` and every heading: a fixed Sobol design, then local
    Gaussian rounds from a fixed seed, so the same function always gives the same peak. Theta is
    returned modulo the symmetry (``0``: the object has no heading, theta is 0)."""
    sobol = torch.quasirandom.SobolEngine(3, scramble=True, seed=0).draw(GLOBAL_POINTS, dtype=torch.float64)
    lo = torch.tensor([-SEARCH_HALF_WIDTH_M, -SEARCH_HALF_WIDTH_M, -torch.pi], dtype=torch.float64)
    points = lo + sobol * -2 * lo
    values = log_lik(points)
    best, best_value = points[torch.argmax(values)], values.max()
    generator = torch.Generator().manual_seed(0)
    scale = torch.tensor(LOCAL_SCALE, dtype=torch.float64)
    for _ in range(LOCAL_ROUNDS):
        candidates = best + scale * torch.randn(LOCAL_POINTS, 3, dtype=torch.float64, generator=generator)
        values = log_lik(candidates)
        if values.max() > best_value:
            best, best_value = candidates[torch.argmax(values)], values.max()
        scale = scale / 2
    return torch.stack([best[0], best[1], wrap_symmetric(best[2], symmetry)])


def for_outcome(table: torch.Tensor, held: bool, attempt_dims: int = 1) -> torch.Tensor:
    """The value of an attempt that touched from ``table``, one value (of ``attempt_dims``
    dimensions: a ``(3,)`` stretch, a scalar far rate) or one per outcome (a leading dimension of
    2, ``STRETCH_OUTCOMES``): ``table`` itself, or the row of the attempt's outcome."""
    return table[int(held)] if table.dim() == attempt_dims + 1 else table


def stretch_about(r: torch.Tensor, peak: torch.Tensor, stretch: torch.Tensor, symmetry: int) -> torch.Tensor:
    """The poses ``r (*B, 3)`` at which a likelihood ``stretch (3,)`` times as wide along each
    hand-frame axis about ``peak (3,)`` is read: ``peak + (r - peak) / stretch``, the heading's
    difference taken modulo the symmetry first (the likelihood is periodic in it; ``0``: no heading)."""
    diff = r - peak
    diff = torch.cat([diff[..., :2], wrap_symmetric(diff[..., 2:], symmetry)], -1)
    return peak + diff / stretch
