"""Paired comparisons that decide: bootstrap intervals, sign-flip p-values, Holm's correction.

A study compares methods on the same trials, so every comparison is of paired differences
``d (n, m)``: ``n`` trials by ``m`` metrics. Its interval is a percentile interval of the
bootstrap means (trials resampled with replacement); its p-value is the two-sided sign-flip
(randomisation) test of "the differences are symmetric about 0": under that hypothesis every
pattern of signs is as likely. Over a family of comparisons, Holm's step-down correction
controls the chance of any false decision at ``ALPHA``; the corrected intervals are Bonferroni's
(each at level ``1 - ALPHA / m``), which are simultaneous and never narrower than Holm needs, so an
interval that excludes 0 is always a Holm rejection too.
"""

from __future__ import annotations

import numpy as np

ALPHA = 0.05
PAYS, COSTS, UNDECIDED = "explores pays", "explores costs", "not decided"


def bootstrap_means(differences: np.ndarray, num_resamples: int, seed: int) -> np.ndarray:
    """``(B, m)``: the means of ``num_resamples`` resamples of the trials (rows) of paired
    ``differences (n, m)``, the same resamples for every metric."""
    n = len(differences)
    index = np.random.default_rng(seed).integers(0, n, size=(num_resamples, n))
    return differences[index].mean(1)


def percentile_interval(means: np.ndarray, level: float = 0.95) -> np.ndarray:
    """``(m, 2)``: the central ``level`` percentile interval of bootstrap ``means (B, m)``."""
    tail = 100 * (1 - level) / 2
    return np.percentile(means, [tail, 100 - tail], axis=0).T


def paired_bootstrap(differences: np.ndarray, num_resamples: int, seed: int, level: float = 0.95) -> np.ndarray:
    """``(m, 2)``: percentile intervals at ``level`` of the means of paired ``differences (n, m)``
    (``bootstrap_means``)."""
    return percentile_interval(bootstrap_means(differences, num_resamples, seed), level)


def sign_flip_pvalues(differences: np.ndarray, num_resamples: int, seed: int) -> np.ndarray:
    """``(m,)``: two-sided sign-flip p-values of paired ``differences (n, m)``, ``(1 + #{|mean
    of the flipped| >= |mean|}) / (1 + B)`` over ``B = num_resamples`` random sign patterns (the
    same for every metric); never 0, and 1 for differences that are all 0."""
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(num_resamples, len(differences)))
    observed = np.abs(differences.mean(0))
    flipped = np.abs(signs @ differences / len(differences))  # (B, m)
    return (1 + (flipped >= observed - 1e-12).sum(0)) / (1 + num_resamples)


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjusted p-values of a family (same order as ``pvalues``): the ``i``-th
    smallest is ``max_{j <= i} min(1, (m - j + 1) p_(j))``; reject where it is below ``ALPHA``."""
    p = np.asarray(pvalues, dtype=float)
    m = len(p)
    if m == 0:
        return p
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return out


def decision(difference: float, p_holm: float, alpha: float = ALPHA) -> str:
    """For a difference in mean attempts (a method's minus the baseline's): ``PAYS`` when it is
    below 0 and the corrected p-value below ``alpha``, ``COSTS`` when above 0 so, else
    ``UNDECIDED``."""
    if p_holm >= alpha or difference == 0:
        return UNDECIDED
    return PAYS if difference < 0 else COSTS
