"""The SMC steps on log-weights ``(N,)``: effective sample size, systematic resampling (also
within each object of an identity prior), and the adaptive tempering schedule's next power."""

from __future__ import annotations

import math

import torch


def systematic_resample(log_weights: torch.Tensor, generator: torch.Generator, num: int | None = None) -> torch.Tensor:
    """Indices ``(M,)`` of a systematic resample of ``log_weights (N,)`` (``M = num``, default
    ``N``): one uniform offset, ``M`` evenly spaced points through the weights' cumulative sum."""
    n = log_weights.shape[0]
    m = n if num is None else num
    weights = torch.exp(log_weights - torch.logsumexp(log_weights, 0))
    cumulative = torch.cumsum(weights, 0)
    cumulative[-1] = 1.0
    u = (torch.rand((), generator=generator, dtype=weights.dtype) + torch.arange(m, dtype=weights.dtype)) / m
    return torch.searchsorted(cumulative, u).clamp_max(n - 1)


MIN_OBJECT_PROB = 1e-4  # resampling drops the particles of an object less probable than this


def object_counts(probs: torch.Tensor, num: int, min_prob: float = MIN_OBJECT_PROB) -> torch.Tensor:
    """How many of ``num`` particles each of ``K`` objects keeps when resampling within objects:
    in proportion to ``max(P(k), 1/K)`` among the objects with ``P(k) >= min_prob`` and above 0
    (the most probable always), at least one each, by largest remainders; ``(K,)`` ints summing
    to ``num``.

    The floor ``1/K`` keeps a less probable object represented by enough particles to estimate
    its marginal likelihood at the next attempt (its pose posterior has its own modes, which
    the Gibbs move over the object cannot carry particles to)."""
    k = len(probs)
    alive = (probs >= min_prob) & (probs > 0)
    alive[torch.argsort(probs, descending=True)[num:]] = False  # no more objects than particles
    alive[torch.argmax(probs)] = True
    share = torch.where(alive, torch.clamp(probs, min=1.0 / k), torch.zeros_like(probs))
    share = share / share.sum() * num
    counts = torch.floor(share).long()
    counts = torch.where(alive, counts.clamp_min(1), counts)
    while counts.sum() > num:  # the at-least-one rule overshot: take from the largest
        counts[torch.argmax(counts)] -= 1
    remainder = share - torch.floor(share)
    for i in torch.argsort(torch.where(alive, remainder, -1.0), descending=True)[: num - int(counts.sum())]:
        counts[i] += 1
    return counts


def resample_by_object(log_weights: torch.Tensor, labels: torch.Tensor, num_objects: int,
                       generator: torch.Generator, min_prob: float = MIN_OBJECT_PROB) -> tuple[torch.Tensor, torch.Tensor]:
    """Systematic resampling within each object: ``object_counts`` particles of object ``k``,
    drawn from its particles by their weights, each weighted ``P(k) / N_k`` (the objects'
    probabilities are kept; an object below ``min_prob`` is dropped and the rest
    renormalised). ``log_weights``, ``labels``: ``(N,)``; returns indices ``(N,)`` and their
    normalised log-weights ``(N,)``."""
    log_w = log_weights - torch.logsumexp(log_weights, 0)
    probs = torch.zeros(num_objects, dtype=torch.float64).index_add_(0, labels, torch.exp(log_w))
    counts = object_counts(probs, len(log_weights), min_prob)
    index, new_log_w = [], []
    for k in range(num_objects):
        if counts[k] == 0:
            continue
        mine = (labels == k).nonzero().reshape(-1)
        index.append(mine[systematic_resample(log_w[mine], generator, int(counts[k]))])
        new_log_w.append(torch.full((int(counts[k]),), math.log(float(probs[k])) - math.log(int(counts[k])), dtype=log_w.dtype))
    new_log_w = torch.cat(new_log_w)
    return torch.cat(index), new_log_w - torch.logsumexp(new_log_w, 0)


def resample_particles(values: dict, log_weights: torch.Tensor, generator: torch.Generator, num_objects: int,
                       min_object_prob: float = MIN_OBJECT_PROB) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """Particle values ``{site: (N, ...)}`` resampled systematically to equal weights, or within
    each object where they have an ``object`` site (``resample_by_object``, dropping objects
    below ``min_object_prob``); returns ``(values, log_weights (N,), index (N,))``."""
    labels = values.get("object")
    if labels is None:
        index = systematic_resample(log_weights, generator)
        log_weights = torch.full_like(log_weights, -math.log(len(index)))
    else:
        index, log_weights = resample_by_object(log_weights, labels.long(), num_objects, generator, min_object_prob)
    return {name: v[index] for name, v in values.items()}, log_weights, index


def effective_sample_size(log_weights: torch.Tensor) -> float:
    """``(sum w)^2 / sum w^2`` of ``log_weights (N,)`` (normalised or not)."""
    return float(torch.exp(2 * torch.logsumexp(log_weights, 0) - torch.logsumexp(2 * log_weights, 0)))


def bridge_increment(log_weights: torch.Tensor, log_likelihood: torch.Tensor, remaining: float, target: float) -> float:
    """The power ``delta`` in ``(0, remaining]`` of ``log_likelihood (N,)`` whose step has the
    conditional ESS ``target`` (``remaining`` if even that stays above), by bisection. The
    conditional ESS of the incremental weights ``v = L^delta`` under the current normalised
    weights ``W`` (``log_weights (N,)``), ``N (sum W v)^2 / sum W v^2``, is the ESS for equal
    ``W`` and falls with ``delta`` whatever ``W`` is (Zhou, Johansen and Aston 2016), so a belief
    whose weights are already uneven still takes steps of a useful size. Not below
    ``remaining / 1000``: readings that rule out most particles at once still move on."""
    log_w = log_weights - torch.logsumexp(log_weights, 0)
    n = len(log_w)

    def cess(delta: float) -> float:
        step = delta * log_likelihood
        return float(n * torch.exp(2 * torch.logsumexp(log_w + step, 0) - torch.logsumexp(log_w + 2 * step, 0)))

    if cess(remaining) >= target:
        return remaining
    low, high = remaining / 1000, remaining
    if cess(low) <= target:
        return low
    for _ in range(40):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if cess(mid) > target else (low, mid)
    return low
