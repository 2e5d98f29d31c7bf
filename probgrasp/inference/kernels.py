"""Rejuvenation kernels: moves that leave a ``Target`` invariant, behind one small protocol.

A kernel's ``move(values, current, target, generator)`` takes particle values ``{name: (N, ...)}``
and the target at them ``current (N,)`` (``None`` where unknown) and returns the moved values,
the target at those (``None`` where the kernel did not compute it) and its mean acceptance
(``None`` for an exact draw). ``rejuvenate`` runs a sequence of them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch

from probgrasp.inference.target import POSE_SITES, Target
from probgrasp.pose import wrap_angle


class Kernel(Protocol):
    def move(self, values: dict, current: torch.Tensor | None, target: Target,
             generator: torch.Generator) -> tuple[dict, torch.Tensor | None, float | None]: ...


@dataclass
class RandomWalk:
    """``steps`` random-walk Metropolis-Hastings moves on ``(x, y, theta)`` of every particle at
    once (other sites held). The proposal's std ``scale (3,)`` adapts after each move by
    ``exp(adapt_rate * (acceptance - target_accept))`` within ``[min_scale, max_scale]``;
    ``scale`` holds the adapted value afterwards."""

    steps: int
    scale: torch.Tensor
    target_accept: float
    adapt_rate: float
    min_scale: torch.Tensor
    max_scale: torch.Tensor

    @classmethod
    def from_config(cls, config, scale: torch.Tensor) -> "RandomWalk":
        """The walk of a ``BeliefConfig`` starting from the proposal std ``scale (3,)``."""
        return cls(config.mcmc_steps, scale, config.target_accept, config.adapt_rate,
                   torch.tensor(config.min_scale, dtype=torch.float64), torch.tensor(config.max_scale, dtype=torch.float64))

    def move(self, values, current, target, generator):
        values = dict(values)
        if current is None:
            current = target(values)
        n = len(values["x"])
        accepted = []
        for _ in range(self.steps):
            noise = torch.randn((n, 3), generator=generator, dtype=torch.float64) * self.scale
            proposal = dict(values)
            for k, name in enumerate(POSE_SITES):
                proposal[name] = values[name] + noise[:, k]
            proposal["theta"] = wrap_angle(proposal["theta"])
            candidate = target(proposal)
            log_u = torch.log(torch.rand(n, generator=generator, dtype=torch.float64))
            accept = log_u < (candidate - current)  # symmetric proposal; NaN or -inf never accepted
            for name in POSE_SITES:
                values[name] = torch.where(accept, proposal[name], values[name])
            current = torch.where(accept, candidate, current)
            rate = float(accept.double().mean())
            accepted.append(rate)
            factor = math.exp(self.adapt_rate * (rate - self.target_accept))
            self.scale = torch.minimum(torch.maximum(self.scale * factor, self.min_scale), self.max_scale)
        return values, current, sum(accepted) / len(accepted) if accepted else None


@dataclass
class GibbsSweep:
    """One exact Gibbs sweep over discrete sites (``{name: support (K,)}``, e.g. a mixture's
    ``component``): each particle's value drawn from its full conditional given the rest, by the
    Gumbel-max trick over the ``K`` target evaluations per site."""

    sites: dict

    def move(self, values, current, target, generator):
        for name, support in self.sites.items():
            scores = []
            for v in support:
                trial = dict(values)
                trial[name] = torch.full_like(values[name], v.item())
                scores.append(target(trial))
            scores = torch.stack(scores, 1)  # (N, K)
            gumbel = -torch.log(-torch.log(torch.rand(scores.shape, generator=generator, dtype=torch.float64)))
            pick = torch.argmax(torch.where(torch.isfinite(scores), scores + gumbel, -math.inf), 1)
            values = dict(values)
            values[name] = support.to(values[name].dtype)[pick]
        return values, None, None


def rejuvenation_kernels(walk: RandomWalk, discrete_sites: dict, physical: bool = False) -> list:
    """The belief's rejuvenation: ``walk`` between two Gibbs sweeps over the prior's discrete sites
    (``model.discrete_sites``; none in physical mode, whose target is the transition's)."""
    if physical or not discrete_sites:
        return [walk]
    gibbs = GibbsSweep(discrete_sites)
    return [gibbs, walk, gibbs]


def rejuvenate(kernels: list, values: dict, target: Target, generator: torch.Generator,
               current: torch.Tensor | None = None) -> tuple[dict, float | None]:
    """``values`` moved by each kernel in turn under ``target``, from ``current`` (the target at
    ``values`` where the caller knows it); returns the values and the mean acceptance of the
    kernels that report one (``None`` if none does)."""
    acceptances = []
    for kernel in kernels:
        values, current, acceptance = kernel.move(values, current, target, generator)
        if acceptance is not None:
            acceptances.append(acceptance)
    return values, sum(acceptances) / len(acceptances) if acceptances else None
