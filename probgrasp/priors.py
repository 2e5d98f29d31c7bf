"""Priors over the object pose ``O = (x, y, theta)``.

A prior is any callable taking no arguments whose ``pyro.sample`` sites include ``x``, ``y``
and ``theta`` (plus, optionally, extra latent sites). It is called inside
``pyro.plate("particles", N, dim=-1)`` (see ``probgrasp.model``), so each site draws ``N``
values at once; write it as for a single particle and let the plate broadcast, but do not open
plates of your own. ``theta`` may be returned unwrapped: the model wraps it to ``(-pi, pi]``.

>>> import pyro, pyro.distributions as dist
>>> def my_prior():
...     x = pyro.sample("x", dist.Normal(0.0, 0.01))
...     y = pyro.sample("y", dist.Normal(0.0, 0.01))
...     theta = pyro.sample("theta", dist.VonMises(0.0, 100.0))

The built-ins below are small callable classes (readable ``repr``) made by factory functions;
their parameters are float64 tensors, so their samples are float64.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import pyro
import pyro.distributions as dist
import torch
from torch.distributions import constraints

from probgrasp import checks

# The documented uncertainty levels (per-axis position std in metres, von Mises concentration).
# For large kappa the von Mises std is about 1/sqrt(kappa): kappa=100 -> ~0.1 rad; for kappa=4
# the circular std sqrt(-2 ln(I1(4)/I0(4))) is ~0.54 rad (~0.5 rad); kappa=0 is any heading.
SMALL_SIGMA_XY = 0.01  # m
SMALL_KAPPA = 100.0  # ~0.1 rad std
LARGE_SIGMA_XY = 0.025  # m
LARGE_KAPPA = 4.0  # ~0.5 rad std
# 4 cm per axis: 3 std is the +-12 cm of relative positions the GPs were trained on
# (probgrasp.gp.dataset.POSITION_RANGE); wider and the models would extrapolate.
VERY_LARGE_SIGMA_XY = 0.04  # m
VERY_LARGE_KAPPA = 0.0  # any orientation
EXTREME_SIGMA_XY = 0.05  # m: beyond what the models were trained on (extreme_uncertainty)
# What a tabletop prior can mean: a position std beyond a metre, or a heading sharper than a
# microradian (whose von Mises draws never return above about 1e17), is a mistake.
MAX_SIGMA_XY = 1.0  # m
MAX_KAPPA = 1e12
# The least positive kappa: below it a von Mises heading is uniform to 1e-12 (kappa = 0 says so),
# and at a subnormal kappa torch's sampler never returns.
MIN_KAPPA = 1e-12


class CircularUniform(dist.Uniform):
    """The uniform heading on the circle: samples in ``[-pi, pi)``, density ``1 / (2 pi)`` at
    every real angle (periodic, like a von Mises's), so that an MCMC move across ``+-pi`` is not
    rejected the way ``Uniform(-pi, pi)``'s ``-inf`` outside would reject it. The von Mises
    limit ``kappa -> 0``; Pyro's ``VonMises`` sampler never returns at ``kappa = 0``."""

    support = constraints.real

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = torch.as_tensor(value, dtype=self.low.dtype)
        return torch.full(torch.broadcast_shapes(value.shape, self.batch_shape), -math.log(2 * math.pi), dtype=self.low.dtype)


def _numbers(value, what: str) -> torch.Tensor:
    """A float64 tensor of ``value``; strings, bools and non-numbers raise naming ``what``."""
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{what} must be real numbers, got a {value.dtype} tensor")
        return value.to(torch.float64)
    if not _plain_numbers(value):
        raise TypeError(f"{what} must be real numbers, got {value!r}")
    try:
        return torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{what} must be real numbers, got {value!r}") from e


def _plain_numbers(value) -> bool:
    """Numbers, or (nested) lists and tuples of numbers; no bools, strings or None."""
    if isinstance(value, (list, tuple)):
        return all(_plain_numbers(v) for v in value)
    return not isinstance(value, (bool, str, bytes, dict)) and value is not None


def _vec3(value, what: str) -> torch.Tensor:
    t = _numbers(value, what)
    if t.shape != (3,) or not torch.isfinite(t).all():
        raise ValueError(f"{what} must be 3 finite numbers (x, y, theta), got {value!r}")
    return t


def _probabilities(values, k: int, what: str) -> torch.Tensor:
    """``(k,)`` probabilities from ``k`` finite non-negative ``values`` with a positive sum (equal
    for ``None``); values whose sum overflows are divided by their largest first."""
    if values is None:
        return torch.full((k,), 1.0 / k, dtype=torch.float64)
    w = _numbers(values, what)
    if w.shape != (k,) or not torch.isfinite(w).all() or (w < 0).any() or not (w > 0).any():
        raise ValueError(f"{what} must be {k} finite non-negative numbers with a positive sum, got {values!r}")
    if not torch.isfinite(w.sum()):
        w = w / w.max()
    return w / w.sum()


def _positive(value, what: str, allow_zero: bool = False, at_most: float = math.inf, at_least: float = 0.0) -> torch.Tensor:
    value = checks.positive(value, what, allow_zero)
    if value > at_most:
        raise ValueError(f"{what} must be at most {at_most:g}, got {value!r}")
    if 0.0 < value < at_least:
        raise ValueError(f"{what} must be {'0 or ' if allow_zero else ''}at least {at_least:g}, got {value!r}")
    return torch.tensor(value, dtype=torch.float64)


def _heading(mean: torch.Tensor, kappa: torch.Tensor):
    """``VonMises(mean, kappa)``, or ``CircularUniform`` at ``kappa = 0``."""
    if float(kappa) == 0.0:
        return CircularUniform(torch.tensor(-math.pi, dtype=torch.float64), torch.tensor(math.pi, dtype=torch.float64))
    return dist.VonMises(mean, kappa)


def _fmt(t: torch.Tensor) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in t.tolist()) + ")"


class GaussianPrior:
    """``x ~ Normal(mean_x, sigma_xy)``, ``y ~ Normal(mean_y, sigma_xy)``,
    ``theta ~ VonMises(mean_theta, kappa)`` (``kappa = 0``: ``CircularUniform``, any heading),
    independent. Sites: ``x``, ``y``, ``theta``."""

    def __init__(self, mean=(0.0, 0.0, 0.0), sigma_xy: float = SMALL_SIGMA_XY, kappa: float = SMALL_KAPPA, label: str | None = None):
        self.mean = _vec3(mean, "mean")
        self.sigma_xy = _positive(sigma_xy, "sigma_xy", at_most=MAX_SIGMA_XY)
        self.kappa = _positive(kappa, "kappa", allow_zero=True, at_most=MAX_KAPPA, at_least=MIN_KAPPA)
        self.label = label

    def __call__(self):
        x = pyro.sample("x", dist.Normal(self.mean[0], self.sigma_xy))
        y = pyro.sample("y", dist.Normal(self.mean[1], self.sigma_xy))
        theta = pyro.sample("theta", _heading(self.mean[2], self.kappa))
        return x, y, theta

    def log_prob(self, values: dict) -> torch.Tensor:
        """``(N,)``: the log density of particle ``values`` (``x``, ``y``, ``theta``, ``(N,)`` each),
        the same as a trace of the sites (``probgrasp.model.log_prior``; tested) without one: the
        belief's MCMC moves evaluate it every move."""
        normal = dist.Normal(self.mean[:2], self.sigma_xy)
        return (normal.log_prob(torch.stack([values["x"], values["y"]], -1)).sum(-1)
                + _heading(self.mean[2], self.kappa).log_prob(values["theta"]))

    def __repr__(self) -> str:
        body = f"mean={_fmt(self.mean)}, sigma_xy={float(self.sigma_xy):g}, kappa={float(self.kappa):g}"
        return f"{self.label}({body})" if self.label else f"gaussian_prior({body})"


class UniformPrior:
    """``x ~ U(x0, x1)``, ``y ~ U(y0, y1)``, ``theta ~ U(th0, th1)`` with ``-pi <= th0 < th1 <= pi``.

    The uniforms are built with ``validate_args=False`` so that ``log_prob`` outside the box is
    ``-inf`` (an MCMC proposal outside is rejected) instead of raising.
    """

    def __init__(self, low, high):
        self.low, self.high = _vec3(low, "low"), _vec3(high, "high")
        if not (self.low < self.high).all():
            raise ValueError(f"uniform_prior needs low < high on every axis, got low={_fmt(self.low)}, high={_fmt(self.high)}")
        if self.low[2] < -math.pi or self.high[2] > math.pi:
            raise ValueError(f"uniform_prior theta range must lie within [-pi, pi], got ({float(self.low[2])}, {float(self.high[2])})")

    def __call__(self):
        lo, hi = self.low, self.high
        x = pyro.sample("x", dist.Uniform(lo[0], hi[0], validate_args=False))
        y = pyro.sample("y", dist.Uniform(lo[1], hi[1], validate_args=False))
        theta = pyro.sample("theta", dist.Uniform(lo[2], hi[2], validate_args=False))
        return x, y, theta

    def __repr__(self) -> str:
        return f"uniform_prior(low={_fmt(self.low)}, high={_fmt(self.high)})"


class MixturePrior:
    """Multi-modal prior: ``component ~ Categorical(weights)`` (extra latent site), then given
    ``k = component``: ``x ~ Normal(means[k, 0], sigma_xy)``, ``y ~ Normal(means[k, 1], sigma_xy)``,
    ``theta ~ VonMises(means[k, 2], kappa)``. Sites: ``component``, ``x``, ``y``, ``theta``."""

    def __init__(self, means: Sequence, weights: Sequence[float] | None = None, sigma_xy: float = SMALL_SIGMA_XY, kappa: float = SMALL_KAPPA):
        self.means = _numbers(means, "mixture_prior means")
        if self.means.ndim != 2 or self.means.shape[1] != 3 or len(self.means) == 0 or not torch.isfinite(self.means).all():
            raise ValueError(f"mixture_prior means must be a non-empty list of (x, y, theta), got {means!r}")
        self.weights = _probabilities(weights, len(self.means), "mixture_prior weights")
        self.sigma_xy = _positive(sigma_xy, "sigma_xy", at_most=MAX_SIGMA_XY)
        self.kappa = _positive(kappa, "kappa", at_most=MAX_KAPPA, at_least=MIN_KAPPA)

    def __call__(self):
        k = pyro.sample("component", dist.Categorical(probs=self.weights))
        m = self.means[k.long()]  # (N, 3) inside the particles plate
        x = pyro.sample("x", dist.Normal(m[..., 0], self.sigma_xy))
        y = pyro.sample("y", dist.Normal(m[..., 1], self.sigma_xy))
        theta = pyro.sample("theta", dist.VonMises(m[..., 2], self.kappa))
        return x, y, theta

    def __repr__(self) -> str:
        means = ", ".join(_fmt(m) for m in self.means)
        weights = ", ".join(f"{w:.3g}" for w in self.weights.tolist())
        return f"mixture_prior(means=[{means}], weights=[{weights}], sigma_xy={float(self.sigma_xy):g}, kappa={float(self.kappa):g})"


def gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy: float = SMALL_SIGMA_XY, kappa: float = SMALL_KAPPA) -> GaussianPrior:
    """Independent Gaussian position and von Mises heading around ``mean = (x, y, theta)``:
    ``x ~ N(mean_x, sigma_xy^2)``, ``y ~ N(mean_y, sigma_xy^2)``, ``theta ~ VonMises(mean_theta, kappa)``
    (density ``exp(kappa cos(theta - mean_theta)) / (2 pi I0(kappa))``; metres, radians).
    ``kappa = 0`` is the uniform heading, density ``1 / (2 pi)`` (``CircularUniform``)."""
    return GaussianPrior(mean, sigma_xy, kappa)


def small_uncertainty(mean=(0.0, 0.0, 0.0)) -> GaussianPrior:
    """The paper's small uncertainty: ``gaussian_prior(mean, sigma_xy=0.01 m, kappa=100)`` (~0.1 rad)."""
    return GaussianPrior(mean, SMALL_SIGMA_XY, SMALL_KAPPA, label="small_uncertainty")


def large_uncertainty(mean=(0.0, 0.0, 0.0)) -> GaussianPrior:
    """The paper's large uncertainty: ``gaussian_prior(mean, sigma_xy=0.025 m, kappa=4)`` (~0.5 rad)."""
    return GaussianPrior(mean, LARGE_SIGMA_XY, LARGE_KAPPA, label="large_uncertainty")


def very_large_uncertainty(mean=(0.0, 0.0, 0.0)) -> GaussianPrior:
    """Beyond the paper: ``gaussian_prior(mean, sigma_xy=0.04 m, kappa=0)``, several centimetres
    and any orientation. Why 4 cm: the learned models were trained on relative positions within
    +-12 cm (``probgrasp.gp.dataset.POSITION_RANGE``), 3 standard deviations of this prior, so
    nearly every true pose still lies where the models are informed; a wider prior would have
    the planners and the belief trust extrapolations. Why any orientation: the heading is where
    a coarse detector is least reliable, and the models cover every relative angle already."""
    return GaussianPrior(mean, VERY_LARGE_SIGMA_XY, VERY_LARGE_KAPPA, label="very_large_uncertainty")


def extreme_uncertainty(mean=(0.0, 0.0, 0.0)) -> GaussianPrior:
    """Beyond the models' reach, for the regime sweep: ``gaussian_prior(mean, sigma_xy=0.05 m,
    kappa=0)``. The models' +-12 cm of training positions are 2.4 standard deviations of it, so
    about one true pose in 30 lies where the models extrapolate along each axis: a level where
    the first grasp from the prior often misses and what the belief learns matters most."""
    return GaussianPrior(mean, EXTREME_SIGMA_XY, VERY_LARGE_KAPPA, label="extreme_uncertainty")


def uniform_prior(low, high) -> UniformPrior:
    """Independent uniforms on the box ``low = (x0, y0, th0)`` to ``high = (x1, y1, th1)``; density
    ``1 / prod(high - low)`` inside, 0 (log ``-inf``) outside. Needs ``-pi <= th0 < th1 <= pi``."""
    return UniformPrior(low, high)


def mixture_prior(means: Sequence, weights: Sequence[float] | None = None, sigma_xy: float = SMALL_SIGMA_XY, kappa: float = SMALL_KAPPA) -> MixturePrior:
    """Mixture of ``K`` Gaussian/von Mises modes at ``means`` (``K`` rows of ``(x, y, theta)``)
    with ``weights`` (normalised; default equal): ``p(O) = sum_k w_k N(x; mx_k, s) N(y; my_k, s)
    VM(theta; mth_k, kappa)``, represented with the discrete extra site ``component``."""
    return MixturePrior(means, weights, sigma_xy, kappa)


class UnknownObjectPrior:
    """A prior over "one of these objects, somewhere about here": ``object ~ Categorical(probs)`` over the
    names ``objects`` (the site's value ``k`` means ``objects[k]``), then the pose sites of
    ``pose`` (any prior over ``x``, ``y``, ``theta``; independent of the object). Sites:
    ``object``, then ``pose``'s."""

    def __init__(self, objects: Sequence[str], pose: Callable, probs: Sequence[float] | None = None, models_dir=None):
        if isinstance(objects, str) or not isinstance(objects, (list, tuple)) or not objects:
            raise TypeError(f"unknown_object objects must be a non-empty list of object names, got {objects!r}")
        if not all(isinstance(o, str) for o in objects) or len(set(objects)) != len(objects):
            raise ValueError(f"unknown_object objects must be distinct object names, got {objects!r}")
        missing = [o for o in objects if not _has_models(o, models_dir)]
        if missing:
            raise ValueError(f"unknown_object objects {missing} have no learned models (looked for <object>/models.pt in the "
                             f"user's and the shipped models directories; build them with `probgrasp train --mesh PATH --name NAME`, or "
                             f"`probgrasp build-models --object NAME` for a shipped object)")
        if not callable(pose) or isinstance(pose, UnknownObjectPrior):
            raise TypeError(f"unknown_object pose must be a pose prior (e.g. large_uncertainty()), got {pose!r}")
        self.objects, self.pose, self.probs = tuple(objects), pose, _probabilities(probs, len(objects), "unknown_object probs")

    def __call__(self):
        pyro.sample("object", dist.Categorical(probs=self.probs))
        return self.pose()

    def __repr__(self) -> str:
        probs = ", ".join(f"{o}: {w:.3g}" for o, w in zip(self.objects, self.probs.tolist()))
        return f"unknown_object({{{probs}}}, pose={self.pose!r})"


def _has_models(name: str, models_dir) -> bool:
    from probgrasp.gp.checkpoint import checkpoint_path

    return checkpoint_path(name, models_dir).is_file()


def unknown_object(objects: Sequence[str], pose: Callable | None = None, probs: Sequence[float] | None = None,
                   models_dir=None) -> UnknownObjectPrior:
    """A prior over which object it is and where: ``object ~ Categorical(probs)`` (default
    uniform) over ``objects``, each needing learned models (shipped, or in ``models_dir``), and
    the pose from ``pose`` (default ``large_uncertainty()``). Beliefs over it carry the object per
    particle and report ``object_probs``; ``run_episode`` loads every object's models.

    >>> prior = unknown_object(["box", "cylinder", "mug"], pose=large_uncertainty())   # doctest: +SKIP
    """
    return UnknownObjectPrior(objects, large_uncertainty() if pose is None else pose, probs, models_dir)


PRIORS: dict[str, Callable[..., GaussianPrior]] = {"small": small_uncertainty, "large": large_uncertainty,
                                                   "very_large": very_large_uncertainty, "extreme": extreme_uncertainty}


def get_prior(name: str, mean=(0.0, 0.0, 0.0)):
    """The named uncertainty level (``"small"``, ``"large"``, ``"very_large"`` or ``"extreme"``) centred on ``mean``."""
    try:
        factory = PRIORS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown prior {name!r}; known: {', '.join(PRIORS)}") from None
    return factory(mean)
