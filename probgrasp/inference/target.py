"""The target of rejuvenation: the posterior over the particles' values given the attempts,
``log p(O) + sum_t log p(readings_t | readings_<t, O)``, or in physical mode the transition from
each particle's pre-move pose times the likelihoods of the attempts since the move; a bridging
step takes the last attempt to a power ``last_power``.

Values are the prior's latent sites, ``{name: (N, ...)}``; poses ``(N, 3)`` are built from them."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import pyro
import torch

from probgrasp import model as gm
from probgrasp.identity import OBJECT_SITE
from probgrasp.pose import wrap_angle

POSE_SITES = gm.POSE_SITES


def poses_of(values: dict) -> torch.Tensor:
    """``(N, 3)`` poses ``(x, y, theta)`` of particle values, theta wrapped."""
    return torch.stack([values["x"], values["y"], wrap_angle(values["theta"])], dim=-1).to(torch.float64)


def wrapped(diff: torch.Tensor) -> torch.Tensor:
    """Pose differences ``(..., 3)`` with the angle wrapped to ``(-pi, pi]`` (``wrap_angle``)."""
    return torch.cat([diff[..., :2], wrap_angle(diff[..., 2:])], dim=-1)


@dataclass
class Transition:
    """Physical mode: the particles were moved by ``O' = O + d``, ``d ~ N(mean, std)`` (world
    frame) after attempt ``since - 1``. ``ancestors (N, 3)`` are the poses before the move, so
    that the MCMC target of a particle is ``N(O' - ancestor; mean, std)`` times the likelihoods of
    the attempts since (resample-move on the last state of each particle's path: the exact
    filtering posterior's kernel, with no approximation of the predicted density)."""

    ancestors: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    since: int

    def log_density(self, poses: torch.Tensor, ancestors: torch.Tensor | None = None) -> torch.Tensor:
        """``(N,)`` log transition density of poses ``(N, 3)`` from their ancestors (theta
        differences wrapped: the process noise is a few degrees, so the wrapped normal is a
        normal to within rounding)."""
        ancestors = self.ancestors if ancestors is None else ancestors
        e = (wrapped(poses - ancestors) - self.mean) / self.std
        return (-0.5 * e * e - torch.log(self.std) - 0.5 * math.log(2 * math.pi)).sum(-1)

    def resampled(self, index: torch.Tensor) -> "Transition":
        """The transition of the particles ``index (N,)``: their ancestors travel with them."""
        return replace(self, ancestors=self.ancestors[index])


# A displacement std beyond a thousand kilometres or radians is a mistake, and a std near the
# float range would draw infinite steps.
MAX_DISPLACEMENT_STD = 1e6


def moved_particles(values: dict, mean, std, generator: torch.Generator, since: int) -> tuple[dict, Transition]:
    """Particle values moved by ``O' = O + d``, ``d ~ N(mean, std)`` (world frame, ``(3,)`` each),
    and the ``Transition`` whose ancestors are the poses before the move; ``since`` is the
    number of attempts before it."""
    try:
        mean = torch.as_tensor(mean, dtype=torch.float64).expand(3)
        std = torch.as_tensor(std, dtype=torch.float64).expand(3)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"the displacement's mean and std must be 3 numbers (x, y, theta) each, got {mean!r} and {std!r}") from e
    if not (torch.isfinite(mean).all() and torch.isfinite(std).all() and (std >= 0).all() and (std <= MAX_DISPLACEMENT_STD).all()):
        raise ValueError(f"the displacement's mean must be finite and its std in [0, {MAX_DISPLACEMENT_STD:g}], got {mean.tolist()} and "
                         f"{std.tolist()}")
    ancestors = poses_of(values)
    step = mean + torch.randn((len(ancestors), 3), generator=generator, dtype=torch.float64) * std
    moved = dict(values)
    for k, name in enumerate(POSE_SITES):
        moved[name] = values[name] + step[:, k]
    moved["theta"] = wrap_angle(moved["theta"])
    return moved, Transition(ancestors, mean, std, since)


def attempt_log_likelihoods(likelihood, attempts: list, values: dict) -> torch.Tensor:
    """``(T, N)``: each attempt's log-likelihood given the ones before it at the particles
    ``values``, each scored by its own object's likelihood where the prior has an ``object`` site."""
    labels = values.get(OBJECT_SITE)
    if labels is None:
        return likelihood.attempt_log_likelihoods(attempts, poses_of(values))
    return likelihood.attempt_log_likelihoods(attempts, poses_of(values), labels.long())


def tempered_sum(rows: torch.Tensor, last_power: float) -> torch.Tensor:
    """``(N,)``: the sum of the attempts' rows ``(T, N)``, the last one to the power ``last_power``."""
    if last_power == 1.0:
        return rows.sum(0)
    return rows[:-1].sum(0) + last_power * rows[-1]


@dataclass(frozen=True)
class Target:
    """The unnormalised log target ``(N,)`` of particle values (``target(values)``).

    ``attempts``: every ``(Grasp, Readings)`` so far; ``transition``: physical mode's move (then
    only the attempts since it are scored); ``last_power``: the last attempt's power (1 but in a
    bridging step). Distribution validation is off while the prior is scored, so that a proposal
    outside its support scores ``-inf`` (and is rejected) instead of raising."""

    prior: Callable
    likelihood: object
    attempts: list
    transition: Transition | None = None
    last_power: float = 1.0

    @property
    def scored_attempts(self) -> list:
        """The attempts whose likelihood the target takes: all, or those since the move."""
        return self.attempts if self.transition is None else self.attempts[self.transition.since:]

    def base(self, values: dict) -> torch.Tensor:
        """``(N,)`` the part other than the likelihood: the prior, or the transition's density."""
        if self.transition is not None:
            return self.transition.log_density(poses_of(values))
        fast = getattr(self.prior, "log_prob", None)  # a built-in prior's closed form (the trace's density; tested)
        if callable(fast) and set(values) == set(POSE_SITES):
            return fast(values)
        with pyro.validation_enabled(False):
            return gm.log_prior(self.prior, values)

    def rows(self, values: dict) -> torch.Tensor:
        """``(T, N)`` the scored attempts' log-likelihoods, each given the ones before it."""
        return attempt_log_likelihoods(self.likelihood, self.scored_attempts, values)

    def __call__(self, values: dict) -> torch.Tensor:
        base = self.base(values)
        if not self.scored_attempts:
            return base
        return base + tempered_sum(self.rows(values), self.last_power)

    def from_rows(self, values: dict, rows: torch.Tensor) -> torch.Tensor:
        """``(N,)`` the target at ``values`` whose rows ``(T, N)`` are already known."""
        return self.base(values) + tempered_sum(rows, self.last_power)

    def tempered(self, last_power: float) -> "Target":
        return replace(self, last_power=last_power)

    def moved(self, transition: Transition | None) -> "Target":
        return replace(self, transition=transition)
