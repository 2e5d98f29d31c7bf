"""Recovery when every particle has zero likelihood: fresh particles from a broadened proposal
``q``, importance-weighted towards the target, ``log w = log p(O) + sum_t log L_t(O) - log q(O)``.

Static mode: ``q`` is the prior stretched about its mean by ``broadening`` (``O = c + k (O0 - c)``,
``O0`` a prior draw; its density by change of variables, summed over the angle's wraps).
Physical mode: ``q`` is the transition from the ancestors with its noise broadened, and ``p``
the transition itself (mixtures over the ancestors)."""

from __future__ import annotations

import math
import warnings

import pyro
import torch

from probgrasp import model as gm
from probgrasp.inference.summaries import weighted_moments
from probgrasp.inference.target import POSE_SITES, Target, Transition, poses_of
from probgrasp.pose import wrap_angle


def recover(target: Target, values: dict, broadening: float, generator: torch.Generator):
    """Fresh particles for ``target`` (as many as ``values`` has; physical mode keeps its other
    sites); returns ``(values, log_weights (N,), transition)``. Warns, and warns again when even
    the proposal explains nothing (its draws are then kept equally weighted)."""
    warnings.warn("every particle has zero likelihood for the readings; restarting from a proposal broadened by "
                  f"{broadening}x, importance-weighted", RuntimeWarning, stacklevel=4)
    if target.transition is not None:
        return _recovered_physical(target, values, broadening, generator)
    return _recovered_static(target, len(values["x"]), broadening, generator)


def _recovered_static(target: Target, n: int, k: float, generator: torch.Generator):
    prior = target.prior
    fresh = gm.sample_prior(prior, n, seed=int(torch.randint(2**31, (1,), generator=generator)))
    centre = weighted_moments(poses_of(fresh), torch.full((n,), 1.0 / n, dtype=torch.float64))[0]
    values = dict(fresh)
    for i, name in enumerate(POSE_SITES[:2]):
        values[name] = centre[i] + k * (fresh[name] - centre[i])
    values["theta"] = wrap_angle(centre[2] + k * wrap_angle(fresh["theta"] - centre[2]))
    with pyro.validation_enabled(False):
        log_p = gm.log_prior(prior, values)
        # q(O) = sum over the pre-images O0 (theta unwrapped by 2 pi n) of p(O0) / k^3.
        images = []
        for wraps in range(-math.ceil(k), math.ceil(k) + 1):
            pre = dict(values)
            for i, name in enumerate(POSE_SITES[:2]):
                pre[name] = centre[i] + (values[name] - centre[i]) / k
            pre["theta"] = wrap_angle(centre[2] + (wrap_angle(values["theta"] - centre[2]) + 2 * math.pi * wraps) / k)
            images.append(gm.log_prior(prior, pre))
    log_q = torch.logsumexp(torch.stack(images), 0) - 3 * math.log(k)
    log_weights = log_p - log_q + target.rows(values).sum(0)
    log_weights = torch.where(torch.isnan(log_weights), -math.inf, log_weights)
    if not torch.isfinite(torch.logsumexp(log_weights, 0)):
        warnings.warn("nothing in the broadened proposal explains the readings either; keeping its draws equally weighted",
                      RuntimeWarning, stacklevel=4)
        log_weights = torch.zeros_like(log_weights)
    return values, log_weights, None


def _recovered_physical(target: Target, values: dict, k: float, generator: torch.Generator):
    """Fresh poses from the ancestors with ``k`` times the process noise, weighted by the
    transition mixture over the proposal mixture times the likelihoods since the move; each new
    pose's ancestor drawn from its exact conditional."""
    t = target.transition
    n = len(values["x"])
    pick = torch.randint(n, (n,), generator=generator)
    noise = torch.randn((n, 3), generator=generator, dtype=torch.float64)
    poses = t.ancestors[pick] + t.mean + k * t.std * noise
    poses[:, 2] = wrap_angle(poses[:, 2])

    def pairs(std: torch.Tensor) -> torch.Tensor:  # (N, N): new pose i from ancestor j
        return Transition(t.ancestors[None], t.mean, std, t.since).log_density(poses[:, None, :].expand(n, n, 3).clone())

    log_p_pairs = pairs(t.std)
    log_p = torch.logsumexp(log_p_pairs, 1) - math.log(n)
    log_q = torch.logsumexp(pairs(k * t.std), 1) - math.log(n)
    values = dict(values)
    for i, name in enumerate(POSE_SITES):
        values[name] = poses[:, i]
    ancestors = t.ancestors[torch.multinomial(torch.softmax(log_p_pairs, 1), 1, generator=generator)[:, 0]]
    log_weights = log_p - log_q + target.rows(values).sum(0)
    if not torch.isfinite(torch.logsumexp(log_weights, 0)):
        log_weights = torch.zeros_like(log_weights)
    return values, log_weights, Transition(ancestors, t.mean, t.std, t.since)
