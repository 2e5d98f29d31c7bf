"""The particle belief over the object pose: reweighting, SMC resampling, MCMC rejuvenation,
transition (physical mode), and summaries.

``N`` particles hold every latent site of the prior (``x``, ``y``, ``theta`` and any extras,
``(N, ...)``) with log-weights ``(N,)``. After an attempt:

1. reweight: ``log w_i += log p(readings_t | readings_1..t-1, O_i)``, the attempt's likelihood
   given the earlier ones (its errors are shared with theirs: ``probgrasp.likelihood``);
2. if the effective sample size falls below ``ess_threshold * N``: systematic resampling, then
   ``mcmc_steps`` Metropolis-Hastings moves per particle, vectorised over all particles, whose
   target is the full posterior ``log p(O) + log p(readings_1..t | O)`` (the Pyro model's
   ``model.log_joint``, computed by the likelihood object without a trace). The random-walk proposal on ``(x, y, theta)`` adapts its scale towards
   ``target_accept``; discrete prior sites (a mixture's ``component``, the object's identity
   ``object``) get an exact Gibbs sweep before and after the moves; with an ``object`` site the
   resampling is within each object (``resample_by_object``), so that every plausible object
   keeps particles near its own pose posterior; other extra sites are held fixed (still invariant, not mixing).
   In physical mode the target after a move is the transition from each particle's pre-move pose
   times the likelihoods since (``Transition``);
3. if every particle has zero likelihood (all log-likelihoods ``-inf``, or all below
   ``min_log_likelihood``: readings that no particle can explain), it warns and draws fresh
   particles from a broadened proposal, importance-weighted by prior over proposal times every
   likelihood so far. Likelihoods that merely underflow in linear space are no problem:
   everything stays in log space.

With ``BeliefConfig(bridging=True)``, steps 1-2 are taken in likelihood powers instead, each
followed by resampling and rejuvenation under the tempered target (``ParticleBelief._bridged``).

Updates are transactional: the new state is computed aside and committed at the end.

Summaries: weighted mean (circular for theta), covariance (theta residuals wrapped), modes
(mean shift), ESS, the paper's discrete entropy ``-sum w log w``, and a k-nearest-neighbour
differential entropy. With an ``object`` site (``probgrasp.priors.unknown_object``, models a
``probgrasp.identity.ObjectModels``), each particle is scored by its own object's models,
``object_probs`` reports each object's weight, and mean, covariance and symmetry are those given
the most probable object (objects' headings and symmetries differ: a box's theta is modulo a half
turn, a cylinder has none): ``given_object(name)``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field, fields
from typing import Callable

import pyro
import torch

from probgrasp import model as gm
from probgrasp.gp.prediction import Readings
from probgrasp.identity import OBJECT_SITE, ObjectLikelihood, ObjectModels
from probgrasp.likelihood import GraspLikelihood, likelihood_for
from probgrasp.pose import Grasp, wrap_angle, wrap_symmetric

POSE_SITES = gm.POSE_SITES


@dataclass(frozen=True)
class BeliefConfig:
    """SMC and MCMC settings.

    ``ess_threshold``: resample when ESS < this fraction of N (0.5, the usual choice).
    ``bridging``: an update whose ESS would fall below the threshold is taken in steps instead
    (adaptive likelihood tempering): powers ``0 < phi_1 < ... < 1`` of the attempt's likelihood,
    each chosen so that the conditional ESS of its step is the threshold, with resampling and
    rejuvenation (target: prior, or physical mode's transition, times the earlier attempts and
    the attempt's likelihood to ``phi_k``) between; at most
    ``max_bridges`` steps (the last takes what is left). A likelihood much sharper than the
    particles' spread then finds its peak instead of collapsing onto the few particles near it.
    ``mcmc_steps``: MH moves per rejuvenation. ``initial_scale``: proposal std of x, y (m) and
    theta (rad); it adapts by ``exp(adapt_rate * (acceptance - target_accept))`` after each move.
    """

    ess_threshold: float = 0.5
    bridging: bool = False
    max_bridges: int = 20
    mcmc_steps: int = 10
    initial_scale: tuple[float, float, float] = (0.004, 0.004, 0.04)
    target_accept: float = 0.3
    adapt_rate: float = 1.0
    min_scale: tuple[float, float, float] = (1e-4, 1e-4, 1e-3)
    max_scale: tuple[float, float, float] = (0.05, 0.05, 1.0)
    recovery_broadening: float = 2.0
    min_log_likelihood: float = -1e4

    def __post_init__(self):
        _real(self.ess_threshold, "BeliefConfig.ess_threshold", 0.0, 1.0)
        _integer(self.mcmc_steps, "BeliefConfig.mcmc_steps", 1, hint=" (ess_threshold=0 never resamples)")
        if not isinstance(self.bridging, bool):
            raise TypeError(f"BeliefConfig.bridging must be True or False, got {self.bridging!r}")
        _integer(self.max_bridges, "BeliefConfig.max_bridges", 1)
        scales = {}
        for name in ("initial_scale", "min_scale", "max_scale"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
                raise ValueError(f"BeliefConfig.{name} must be 3 positive numbers (x, y, theta), got {value!r}")
            scales[name] = tuple(_real(v, f"BeliefConfig.{name}", 0.0, math.inf, open_low=True) for v in value)
            object.__setattr__(self, name, scales[name])
        low, start, high = scales["min_scale"], scales["initial_scale"], scales["max_scale"]
        if not all(lo <= s <= hi for lo, s, hi in zip(low, start, high)):
            raise ValueError(f"BeliefConfig needs min_scale <= initial_scale <= max_scale on every axis, got min_scale={low}, "
                             f"initial_scale={start}, max_scale={high}")
        _real(self.target_accept, "BeliefConfig.target_accept", 0.0, 1.0, open_low=True, open_high=True)
        _real(self.adapt_rate, "BeliefConfig.adapt_rate", 0.0, math.inf)
        _real(self.recovery_broadening, "BeliefConfig.recovery_broadening", 0.0, math.inf, open_low=True)
        # -inf: recover only when every likelihood is zero; +inf: always recover (tests use it).
        if isinstance(self.min_log_likelihood, bool) or not isinstance(self.min_log_likelihood, (int, float)) \
                or math.isnan(self.min_log_likelihood):
            raise ValueError(f"BeliefConfig.min_log_likelihood must be a number (not NaN), got {self.min_log_likelihood!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "BeliefConfig":
        """From ``asdict(config)`` (lists for the scales are fine); unknown keys are refused."""
        if not isinstance(data, dict):
            raise TypeError(f"a BeliefConfig dict must be a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ValueError(f"unknown BeliefConfig field(s) {unknown}; known: {', '.join(sorted(known))}")
        return cls(**data)


def _real(value, name: str, low: float, high: float, open_low: bool = False, open_high: bool = False) -> float:
    """``value`` as a float in ``[low, high]`` (bounds open where asked); bools and NaN refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}: {value!r}")
    ok = (value > low if open_low else value >= low) and (value < high if open_high else value <= high)
    if not ok or math.isnan(value) or math.isinf(value):
        interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        raise ValueError(f"{name} must be finite and in {interval}, got {value!r}")
    return float(value)


def _integer(value, name: str, low: int, hint: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}{hint}, got {value!r}")
    return value


@dataclass
class UpdateInfo:
    """What one ``update`` did."""

    ess_before_resampling: float  # of the whole update in one step, bridged or not
    resampled: bool
    acceptance: float | None  # mean MH acceptance over the moves, None when not rejuvenated
    proposal_scale: list[float]
    recovered: bool
    bridges: int = 1  # likelihood powers the update was taken in (BeliefConfig.bridging)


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


def effective_sample_size(log_weights: torch.Tensor) -> float:
    """``(sum w)^2 / sum w^2`` of ``log_weights (N,)`` (normalised or not)."""
    return float(torch.exp(2 * torch.logsumexp(log_weights, 0) - torch.logsumexp(2 * log_weights, 0)))


def _bridge_increment(log_weights: torch.Tensor, log_likelihood: torch.Tensor, remaining: float, target: float) -> float:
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


def as_likelihood(models):
    """The likelihood object of ``models``: a ``GraspLikelihood`` or ``ObjectLikelihood`` as it is,
    ``ObjectModels`` as their ``ObjectLikelihood``, one object's learned models with the
    calibration record beside their checkpoint (``likelihood_for``); ``None`` for ``None``."""
    if models is None or isinstance(models, (GraspLikelihood, ObjectLikelihood)):
        return models
    if isinstance(models, ObjectModels):
        return ObjectLikelihood.for_models(models)
    return likelihood_for(models)


def _attempt_log_likelihoods(likelihood, attempts: list, poses: torch.Tensor, labels: torch.Tensor | None) -> torch.Tensor:
    """``(T, N)``: each attempt's log-likelihood given the ones before it, tempered (the particles'
    objects ``labels (N,)`` where the prior has an ``object`` site)."""
    if labels is None:
        return likelihood.attempt_log_likelihoods(attempts, poses)
    return likelihood.attempt_log_likelihoods(attempts, poses, labels.long())


def _tempered_sum(rows: torch.Tensor, last_power: float) -> torch.Tensor:
    """``(N,)``: the sum of the attempts' rows ``(T, N)``, the last one to the power ``last_power``."""
    if last_power == 1.0:
        return rows.sum(0)
    return rows[:-1].sum(0) + last_power * rows[-1]


def _poses(values: dict) -> torch.Tensor:
    return torch.stack([values["x"], values["y"], wrap_angle(values["theta"])], dim=-1).to(torch.float64)


def circular_mean(theta: torch.Tensor, weights: torch.Tensor, symmetry: int = 1) -> torch.Tensor:
    """Weighted circular mean of angles ``(N,)``: ``atan2(sum w sin k theta, sum w cos k theta) / k``
    for an object of symmetry order ``k`` (``k = 0``, full symmetry: as ``k = 1``)."""
    k = max(symmetry, 1)
    return torch.atan2((weights * torch.sin(k * theta)).sum(-1), (weights * torch.cos(k * theta)).sum(-1)) / k


def weighted_moments(poses: torch.Tensor, weights: torch.Tensor, symmetry: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(3,)`` (circular in theta) and covariance ``(3, 3)`` (theta residuals wrapped) of
    poses ``(N, 3)`` with normalised weights ``(N,)``; theta modulo the symmetry order (a box's
    particles at theta and theta + pi are the same pose)."""
    mean = torch.cat([weights @ poses[:, :2], circular_mean(poses[:, 2], weights, symmetry)[None]])
    residual = poses - mean
    residual[:, 2] = wrap_symmetric(residual[:, 2], max(symmetry, 1))
    return mean, (weights[:, None] * residual).T @ residual


def discrete_entropy(log_weights: torch.Tensor) -> torch.Tensor:
    """``-sum w log w`` of the normalised weights (the paper's estimate); ``(..., N) -> (...)``."""
    log_w = log_weights - torch.logsumexp(log_weights, -1, keepdim=True)
    return -(torch.exp(log_w) * torch.where(torch.isfinite(log_w), log_w, 0.0)).sum(-1)


def pose_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(A, B)`` between poses ``(A, 3)`` and ``(B, 3)``, angles wrapped
    (metres and radians mixed as they are: the differential entropy's units)."""
    return _wrapped(a[:, None, :] - b[None, :, :]).norm(dim=-1)


def knn_entropy(poses: torch.Tensor, weights: torch.Tensor, k: int = 5, max_points: int = 2000,
                generator: torch.Generator | None = None) -> float:
    """Weighted Kozachenko-Leonenko differential entropy (nats, units m^2 rad) of particles
    ``(N, 3)`` with weights ``(N,)``:

        H = sum_i w_i [log V_3 + 3 log eps_i - log W_i] + log k - psi(k)

    where ``eps_i`` is the distance (angle wrapped) to particle ``i``'s ``k``-th nearest
    neighbour and ``W_i`` the weight those neighbours hold; with equal weights this is the
    classic estimator. Above ``max_points`` particles a random subset is used (weights
    renormalised), which keeps the pairwise distances ``O(max_points^2)``.
    """
    n = poses.shape[0]
    if n > max_points:
        generator = generator or torch.Generator().manual_seed(0)
        subset = torch.randperm(n, generator=generator)[:max_points]
        poses, weights = poses[subset], weights[subset]
    weights = weights / weights.sum()
    distances = pose_distances(poses, poses)
    distances.fill_diagonal_(math.inf)
    eps, neighbours = distances.topk(k, dim=1, largest=False)
    held = weights[neighbours].sum(1).clamp_min(1e-300)
    log_unit_ball = 1.5 * math.log(math.pi) - math.lgamma(2.5)
    per_point = log_unit_ball + 3 * torch.log(eps[:, -1].clamp_min(1e-12)) - torch.log(held)
    return float((weights * per_point).sum() + math.log(k) - torch.special.digamma(torch.tensor(float(k))))


def find_modes(poses: torch.Tensor, weights: torch.Tensor, bandwidth: tuple[float, float, float] = (0.01, 0.01, 0.2),
               max_points: int = 500, iterations: int = 30, min_mass: float = 0.05, tolerance: float = 1e-4) -> list[dict]:
    """Modes of a weighted particle set by Gaussian mean shift on up to ``max_points`` of the
    heaviest particles; each mode with its pose and the weight mass of the particles nearest to
    it. Modes holding less than ``min_mass`` are dropped. Sorted by mass.

    The mean shift stops after ``iterations`` or once no point moves more than ``tolerance``
    bandwidths; converged points closer than one bandwidth merge into the first of them (a
    greedy pass over the centres, not the points: the planners call this every decision)."""
    order = torch.argsort(weights, descending=True)[:max_points]
    seeds, w = poses[order], weights[order]
    h = torch.tensor(bandwidth, dtype=poses.dtype)
    # In bandwidth units: the position part of the kernel by one matrix product, the angle's
    # wrapped difference explicitly; (P, P) matrices only.
    s_xy, s_t = seeds[:, :2] / h[:2], seeds[:, 2] / h[2]
    period = 2 * math.pi / float(h[2])
    x_xy, x_t = s_xy.clone(), s_t.clone()
    for _ in range(iterations):
        d_t = torch.remainder(s_t[None, :] - x_t[:, None] + period / 2, period) - period / 2  # (P, P)
        sq = (x_xy * x_xy).sum(1, keepdim=True) + (s_xy * s_xy).sum(1)[None, :] - 2 * x_xy @ s_xy.T + d_t * d_t
        kernel = torch.exp(-0.5 * sq) * w[None, :]
        mass = kernel.sum(1, keepdim=True)
        total = mass.clamp_min(1e-300)  # a point far from every weighted particle stays where it is
        shift_xy = (kernel @ s_xy - mass * x_xy) / total
        shift_t = (kernel * d_t).sum(1, keepdim=True) / total
        x_xy, x_t = x_xy + shift_xy, x_t + shift_t[:, 0]
        if max(float(shift_xy.abs().max()), float(shift_t.abs().max())) < tolerance:
            break
    x = torch.cat([x_xy * h[:2], wrap_angle(x_t * h[2])[:, None]], dim=1)
    centres: list[torch.Tensor] = []
    left = torch.ones(len(x), dtype=torch.bool)
    while bool(left.any()):
        centre = x[int(left.nonzero()[0, 0])]
        centres.append(centre)
        left &= ((_wrapped(x - centre) / h) ** 2).sum(-1) >= 1.0
    modes = torch.stack(centres)
    nearest = ((_wrapped(poses[:, None, :] - modes[None, :, :]) / h) ** 2).sum(-1).argmin(1)
    mass = torch.zeros(len(modes), dtype=weights.dtype).index_add_(0, nearest, weights)
    return [{"pose": modes[i].tolist(), "mass": float(mass[i])} for i in torch.argsort(mass, descending=True) if mass[i] >= min_mass]


def weighted_cdf(values: torch.Tensor, weights: torch.Tensor, at: float) -> float:
    """The weighted empirical CDF of ``values (N,)`` at ``at``, ties counting half."""
    return float(weights[values < at].sum() + 0.5 * weights[values == at].sum())


def posterior_cdf(belief, truth, psi: float | None = None) -> dict:
    """The belief's CDF at the pose ``truth (3,)``: ``{"x", "y", "theta"}`` (theta modulo the object's
    symmetry, the circle cut opposite the belief's circular mean; no theta for a body of
    revolution), or with ``psi`` x and y read along the axes of a grasp approaching along ``psi``
    (x along the approach, y across it). For a calibrated belief each is uniform on [0, 1] over
    truths drawn from the prior: its central 90% interval holds the truth 90% of the time."""
    poses, weights = belief.poses, belief.weights
    tx, ty, tt = (float(v) for v in truth)
    if psi is not None:
        c, s = math.cos(psi), math.sin(psi)
        return {"x": weighted_cdf(c * poses[:, 0] + s * poses[:, 1], weights, c * tx + s * ty),
                "y": weighted_cdf(-s * poses[:, 0] + c * poses[:, 1], weights, -s * tx + c * ty)}
    out = {"x": weighted_cdf(poses[:, 0], weights, tx), "y": weighted_cdf(poses[:, 1], weights, ty)}
    k = belief.symmetry
    if k >= 1:
        centre = belief.mean()[2]
        out["theta"] = weighted_cdf(wrap_symmetric(poses[:, 2] - centre, k), weights, float(wrap_symmetric(torch.tensor(tt) - centre, k)))
    return out


def _wrapped(diff: torch.Tensor) -> torch.Tensor:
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
        e = (_wrapped(poses - ancestors) - self.mean) / self.std
        return (-0.5 * e * e - torch.log(self.std) - 0.5 * math.log(2 * math.pi)).sum(-1)


@dataclass
class ParticleBelief:
    """A weighted particle belief over the object pose (and any extra prior sites).

    >>> from probgrasp.priors import large_uncertainty
    >>> belief = ParticleBelief.from_prior(large_uncertainty(), 1000, seed=0, models=None)
    >>> belief.poses.shape, round(belief.ess)
    (torch.Size([1000, 3]), 1000)
    """

    prior: Callable
    models: object  # learned models, ObjectModels or a likelihood object; None until the first update
    values: dict[str, torch.Tensor]
    log_weights: torch.Tensor
    config: BeliefConfig = field(default_factory=BeliefConfig)
    attempts: list = field(default_factory=list)  # (Grasp, Readings) pairs so far
    seed: int = 0
    scale: torch.Tensor | None = None
    transition: Transition | None = None  # physical mode, after the first move

    def __post_init__(self):
        self.likelihood = as_likelihood(self.models)
        if isinstance(self.models, (GraspLikelihood, ObjectLikelihood)):
            self.models = self.models.models
        self.generator = torch.Generator().manual_seed(self.seed)
        if self.scale is None:
            self.scale = torch.tensor(self.config.initial_scale, dtype=torch.float64)
        self._discrete = None

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_prior(cls, prior: Callable, num_particles: int, seed: int = 0, models=None, config: BeliefConfig | None = None) -> "ParticleBelief":
        """``num_particles`` equally weighted draws from ``prior`` (one vectorised trace).

        Refuses a non-int or non-positive ``num_particles`` or ``seed``, a ``config`` that is
        not a ``BeliefConfig``, ``models`` without ``predict``, and a prior whose draws are not
        finite (an infinite scale, say)."""
        _integer(num_particles, "num_particles", 1)
        _integer(seed, "seed", 0)
        if config is not None and not isinstance(config, BeliefConfig):
            raise TypeError(f"config must be a BeliefConfig or None, got {type(config).__name__}: {config!r}")
        _check_models(models)
        gm.check_prior(prior)
        values = gm.sample_prior(prior, num_particles, seed=seed)
        bad = [name for name in POSE_SITES if not torch.isfinite(values[name]).all()]
        if bad:
            raise ValueError(f"prior {prior!r} drew non-finite values for {', '.join(bad)} (an infinite or NaN parameter?)")
        n = values["x"].shape[0]
        return cls(prior, models, values, torch.full((n,), -math.log(n), dtype=torch.float64), config or BeliefConfig(), seed=seed)

    # -- views -------------------------------------------------------------------------------
    @property
    def num_particles(self) -> int:
        return self.log_weights.shape[0]

    @property
    def symmetry(self) -> int:
        """The object's rotational symmetry order (from the models; 1 without models). With an
        ``object`` site: the most probable object's."""
        if self.object_labels is not None:
            return self.given_object(self.most_probable_object()).symmetry
        return int(getattr(self.models, "symmetry", 1))

    # -- the object's identity (a prior with an ``object`` site, models an ``ObjectModels``) --
    @property
    def object_labels(self) -> torch.Tensor | None:
        """``(N,)`` each particle's object label (an index into ``object_names``), or ``None``
        for a belief over one known object."""
        labels = self.values.get(OBJECT_SITE)
        return None if labels is None else labels.long()

    @property
    def object_names(self) -> tuple[str, ...]:
        """The objects the labels index (the prior's ``objects``, else the models' names); one
        known object: its name (``()`` without models)."""
        names = getattr(self.prior, "objects", None) or getattr(self.models, "names", None)
        if names is not None:
            return tuple(names)
        name = getattr(self.models, "object_name", None)
        return () if name is None else (name,)

    def object_probs(self) -> dict[str, float]:
        """``{object name: posterior probability}``: the weight of each object's particles
        (``{name: 1.0}`` for a belief over one known object)."""
        names = self.object_names
        if self.object_labels is None:
            return {name: 1.0 for name in names}
        mass = torch.zeros(len(names), dtype=torch.float64).index_add_(0, self.object_labels, self.weights)
        return dict(zip(names, mass.tolist()))

    def most_probable_object(self) -> str:
        probs = self.object_probs()
        return max(probs, key=probs.get)

    def given_object(self, name: str) -> "ParticleBelief":
        """The belief conditioned on the object being ``name``: its particles, weights
        renormalised, that object's models (a view for summaries and candidates; it shares the
        tensors and is not updated). Raises ``ValueError`` for an object without particles."""
        if self.object_labels is None:
            return self
        if name not in self.object_names:
            raise ValueError(f"unknown object {name!r}; this belief's objects are {list(self.object_names)}")
        keep = (self.object_labels == self.object_names.index(name)).nonzero().reshape(-1)
        if len(keep) == 0:
            raise ValueError(f"no particle of this belief is a {name}")
        likelihood = self.likelihood.of(name) if isinstance(self.likelihood, ObjectLikelihood) else None
        view = ParticleBelief(self.prior, likelihood, {k: v[keep] for k, v in self.values.items()}, self.log_weights[keep], self.config,
                              seed=self.seed)
        view.values.pop(OBJECT_SITE)
        return view

    @property
    def conditioning_attempts(self) -> list:
        """The attempts the next attempt's likelihood is conditioned on: every one so far, or in
        physical mode those since the last move (earlier ones saw the object elsewhere)."""
        return self.attempts if self.transition is None else self.attempts[self.transition.since:]

    @property
    def poses(self) -> torch.Tensor:
        """``(N, 3)`` particle poses ``(x, y, theta)``, theta wrapped."""
        return _poses(self.values)

    @property
    def weights(self) -> torch.Tensor:
        """Normalised weights ``(N,)``."""
        return torch.exp(self.log_weights - torch.logsumexp(self.log_weights, 0))

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2``."""
        return float(1.0 / (self.weights**2).sum())

    def mean(self) -> torch.Tensor:
        """Weighted mean ``(3,)``; theta is the circular mean modulo the object's symmetry.
        With an ``object`` site: the mean given the most probable object (a box's and a mug's
        headings cannot be averaged, and a cylinder has none), ``given_object(...).mean()``."""
        if self.object_labels is not None:
            return self.given_object(self.most_probable_object()).mean()
        return weighted_moments(self.poses, self.weights, self.symmetry)[0]

    def covariance(self) -> torch.Tensor:
        """Weighted covariance ``(3, 3)`` about ``mean()``, theta residuals wrapped modulo the
        object's symmetry; with an ``object`` site, given the most probable object, as ``mean``."""
        if self.object_labels is not None:
            return self.given_object(self.most_probable_object()).covariance()
        return weighted_moments(self.poses, self.weights, self.symmetry)[1]

    def entropy(self) -> float:
        """The paper's discrete entropy of the normalised weights."""
        return float(discrete_entropy(self.log_weights))

    def differential_entropy(self, k: int = 5) -> float:
        return knn_entropy(self.poses, self.weights, k=k)

    def modes(self, **kwargs) -> list[dict]:
        return find_modes(self.poses, self.weights, **kwargs)

    def summary(self) -> dict:
        """JSON-friendly summary: mean, covariance, ESS, entropies, modes, ``object_probs``
        (with an ``object`` site, mean and covariance are given the most probable object)."""
        return {"mean": self.mean().tolist(), "covariance": self.covariance().tolist(), "ess": self.ess,
                "entropy": self.entropy(), "differential_entropy": self.differential_entropy(), "modes": self.modes(),
                "num_particles": self.num_particles, "object_probs": self.object_probs()}

    # -- inference ---------------------------------------------------------------------------
    def update(self, grasp: Grasp, result) -> UpdateInfo:
        """Reweight by one attempt's readings (a ``GraspResult`` or ``Readings``), then resample
        and rejuvenate if the ESS fell below the threshold.

        Transactional: everything is checked first and the new state is computed aside, then
        committed in one step; an exception (or ``KeyboardInterrupt``) anywhere leaves the belief
        as it was, random generator included."""
        if self.likelihood is None:
            raise ValueError("the belief has no learned models: pass models= to from_prior (e.g. load_models('box'))")
        if not isinstance(grasp, Grasp):
            raise TypeError(f"grasp must be a probgrasp.Grasp, got {type(grasp).__name__}")
        readings = gm.check_readings(result if isinstance(result, Readings) else Readings.from_result(result))
        rng_state = self.generator.get_state()
        try:
            state, info = self._updated(grasp, readings)
        except BaseException:
            self.generator.set_state(rng_state)
            raise
        self.values, self.log_weights, self.attempts, self.scale, self.transition = state
        return info

    def _updated(self, grasp: Grasp, readings: Readings):
        """The state after an update, computed without touching ``self`` (but its generator)."""
        attempts = self.attempts + [(grasp, readings)]
        rows = self._rows_at(attempts, self.values)  # (T since the last move, N)
        log_likelihood = rows[-1]
        if torch.isnan(log_likelihood).any():
            raise ValueError("the model gave NaN log-likelihoods for these readings; check the models and readings")
        values, transition = self.values, self.transition
        log_weights = self.log_weights + log_likelihood
        recovered = False
        if not torch.isfinite(torch.logsumexp(log_weights, 0)) or log_likelihood.max() < self.config.min_log_likelihood:
            recovered = True
            values, log_weights, transition = self._recovered(attempts)
        log_weights = log_weights - torch.logsumexp(log_weights, 0)
        ess = float(1.0 / torch.exp(2 * log_weights).sum())
        info = UpdateInfo(ess, False, None, self.scale.tolist(), recovered)
        scale = self.scale
        if self.config.bridging and not recovered and ess < self.config.ess_threshold * self.num_particles:
            values, log_weights, transition, scale = self._bridged(values, self.log_weights, rows, attempts, transition, scale, info)
        elif ess < self.config.ess_threshold * self.num_particles:
            values, log_weights, transition, index = self._resampled(values, log_weights, transition)
            # The moves start from the target already known at the resampled particles (not after a recovery).
            current = None if recovered else self._log_base(values, transition, attempts)[0] + rows[:, index].sum(0)
            values, scale, info.acceptance = self._rejuvenated(values, attempts, transition, scale, current=current)
            info.resampled = True
            info.proposal_scale = scale.tolist()
        return (values, log_weights, attempts, scale, transition), info

    def _rows_at(self, attempts: list, values: dict) -> torch.Tensor:
        """``(T, N)``: each of ``attempts``' log-likelihood given the ones before it (those since the
        last move, in physical mode) at the particles ``values`` (each scored by its own object's
        likelihood where the prior has an ``object`` site), tempered; the last row is the update's."""
        since = 0 if self.transition is None else self.transition.since
        return _attempt_log_likelihoods(self.likelihood, attempts[since:], _poses(values), values.get(OBJECT_SITE))

    def _bridged(self, values: dict, log_weights: torch.Tensor, rows: torch.Tensor, attempts: list,
                 transition: Transition | None, scale: torch.Tensor, info: UpdateInfo):
        """The last of ``attempts`` added in likelihood powers (``BeliefConfig.bridging``), from
        the weights before it ``log_weights (N,)`` and the attempts' rows at the particles
        ``rows (T, N)`` (the last one the new attempt's log-likelihood). Each step multiplies the weights by the likelihood to the power
        ``delta`` whose conditional ESS is the threshold (``_bridge_increment``), then resamples and moves
        the particles under the tempered target, where the likelihood is recomputed; the last
        step (``phi = 1``) resamples only if its ESS is below the threshold, as an update without
        bridging does. Fills ``info`` in; returns ``(values, log_weights, transition, scale)``."""
        target = self.config.ess_threshold * self.num_particles
        phi, acceptances = 0.0, []
        for step in range(self.config.max_bridges):
            log_likelihood = rows[-1]
            remaining = 1.0 - phi
            delta = remaining if step == self.config.max_bridges - 1 else _bridge_increment(log_weights, log_likelihood, remaining, target)
            log_weights = log_weights + delta * log_likelihood
            log_weights = log_weights - torch.logsumexp(log_weights, 0)
            phi = 1.0 if delta >= remaining else phi + delta
            if phi == 1.0 and effective_sample_size(log_weights) >= target:
                break
            # An object improbable half way may come back at phi = 1: only the last step drops objects.
            values, log_weights, transition, index = self._resampled(values, log_weights, transition, None if phi == 1.0 else 0.0)
            current = self._log_base(values, transition, attempts)[0] + _tempered_sum(rows[:, index], phi)
            values, scale, acceptance = self._rejuvenated(values, attempts, transition, scale, last_power=phi, current=current)
            acceptances.append(acceptance)
            if phi == 1.0:
                break
            rows = self._rows_at(attempts, values)
        info.bridges = step + 1
        if acceptances:
            info.resampled, info.acceptance, info.proposal_scale = True, sum(acceptances) / len(acceptances), scale.tolist()
        return values, log_weights, transition, scale

    def _recovered(self, attempts: list):
        """Every particle has zero likelihood: fresh particles from a broadened proposal ``q``,
        importance-weighted towards the posterior, ``log w = log p(O) + sum_t log L_t(O) - log q(O)``.

        Static mode: ``q`` is the prior stretched about its mean by ``recovery_broadening``
        (``O = c + k (O0 - c)``, ``O0`` a prior draw; its density by change of variables, summed
        over the angle's wraps). Physical mode: ``q`` is the transition from the ancestors with
        its noise broadened, and ``p`` the transition itself (mixtures over the ancestors).
        Returns ``(values, log_weights, transition)``."""
        warnings.warn("every particle has zero likelihood for the readings; restarting from a proposal broadened by "
                      f"{self.config.recovery_broadening}x, importance-weighted", RuntimeWarning, stacklevel=4)
        k = self.config.recovery_broadening
        if self.transition is not None:
            return self._recovered_physical(attempts, k)
        fresh = gm.sample_prior(self.prior, self.num_particles, seed=int(torch.randint(2**31, (1,), generator=self.generator)))
        centre = weighted_moments(_poses(fresh), torch.full((self.num_particles,), 1.0 / self.num_particles, dtype=torch.float64))[0]
        values = dict(fresh)
        for i, name in enumerate(POSE_SITES[:2]):
            values[name] = centre[i] + k * (fresh[name] - centre[i])
        values["theta"] = wrap_angle(centre[2] + k * wrap_angle(fresh["theta"] - centre[2]))
        with pyro.validation_enabled(False):
            log_p = gm.log_prior(self.prior, values)
            # q(O) = sum over the pre-images O0 (theta unwrapped by 2 pi n) of p(O0) / k^3.
            images = []
            for n in range(-math.ceil(k), math.ceil(k) + 1):
                pre = dict(values)
                for i, name in enumerate(POSE_SITES[:2]):
                    pre[name] = centre[i] + (values[name] - centre[i]) / k
                pre["theta"] = wrap_angle(centre[2] + (wrap_angle(values["theta"] - centre[2]) + 2 * math.pi * n) / k)
                images.append(gm.log_prior(self.prior, pre))
        log_q = torch.logsumexp(torch.stack(images), 0) - 3 * math.log(k)
        log_weights = log_p - log_q + _attempt_log_likelihoods(self.likelihood, attempts, _poses(values), values.get(OBJECT_SITE)).sum(0)
        log_weights = torch.where(torch.isnan(log_weights), -math.inf, log_weights)
        if not torch.isfinite(torch.logsumexp(log_weights, 0)):
            warnings.warn("nothing in the broadened proposal explains the readings either; keeping its draws equally weighted",
                          RuntimeWarning, stacklevel=4)
            log_weights = torch.zeros_like(log_weights)
        return values, log_weights, None

    def _recovered_physical(self, attempts: list, k: float):
        """``_recovered`` after a move: fresh poses from the ancestors with ``k`` times the
        process noise, weighted by the transition mixture over the proposal mixture times the
        likelihoods since the move; each new pose's ancestor drawn from its exact conditional."""
        t = self.transition
        n = self.num_particles
        pick = torch.randint(n, (n,), generator=self.generator)
        noise = torch.randn((n, 3), generator=self.generator, dtype=torch.float64)
        poses = t.ancestors[pick] + t.mean + k * t.std * noise
        poses[:, 2] = wrap_angle(poses[:, 2])
        # Mixture densities over the ancestors, (N, N) pairs.
        pair = lambda std: Transition(t.ancestors[None], t.mean, std, t.since).log_density(poses[:, None, :].expand(n, n, 3).clone())  # noqa: E731
        log_p_pairs = pair(t.std)
        log_p = torch.logsumexp(log_p_pairs, 1) - math.log(n)
        log_q = torch.logsumexp(pair(k * t.std), 1) - math.log(n)
        values = dict(self.values)
        for i, name in enumerate(POSE_SITES):
            values[name] = poses[:, i]
        ancestors = t.ancestors[torch.multinomial(torch.softmax(log_p_pairs, 1), 1, generator=self.generator)[:, 0]]
        log_weights = log_p - log_q + _attempt_log_likelihoods(self.likelihood, attempts[t.since:], poses, values.get(OBJECT_SITE)).sum(0)
        if not torch.isfinite(torch.logsumexp(log_weights, 0)):
            log_weights = torch.zeros_like(log_weights)
        return values, log_weights, Transition(ancestors, t.mean, t.std, t.since)

    def log_target(self, values: dict[str, torch.Tensor], attempts: list | None = None, transition: Transition | None = None,
                   last_power: float = 1.0) -> torch.Tensor:
        """``(N,)`` unnormalised log target of particle values: prior plus every attempt
        (static), or the transition from each particle's ancestor plus the attempts since
        (physical mode, after a move); with ``last_power`` other than 1 the last attempt's
        log-likelihood counts that much (a bridging step, ``BeliefConfig.bridging``).

        Distribution validation is off here so that a proposal outside a prior's support scores
        ``-inf`` (and is rejected) instead of raising."""
        attempts = self.attempts if attempts is None else attempts
        poses, labels = _poses(values), values.get(OBJECT_SITE)
        base, since = self._log_base(values, transition, attempts)
        if not since:
            return base
        return base + _tempered_sum(_attempt_log_likelihoods(self.likelihood, since, poses, labels), last_power)

    def _log_base(self, values: dict, transition: Transition | None, attempts: list) -> tuple[torch.Tensor, list]:
        """``(N,)`` the target's part other than the likelihood (the prior, or physical mode's
        transition from each particle's ancestor) and the attempts whose likelihood it takes."""
        if transition is not None:
            return transition.log_density(_poses(values)), attempts[transition.since:]
        fast = getattr(self.prior, "log_prob", None)  # a built-in prior's closed form (the trace's density; tested)
        if callable(fast) and set(values) == set(POSE_SITES):
            return fast(values), attempts
        with pyro.validation_enabled(False):
            return gm.log_prior(self.prior, values), attempts

    def _resampled(self, values: dict, log_weights: torch.Tensor, transition: Transition | None, min_object_prob: float | None = None):
        """Systematic resample of a state to equal weights, or within each object with an
        ``object`` site, dropping objects below ``min_object_prob`` (default ``MIN_OBJECT_PROB``;
        ancestors travel with their particles); returns ``(values, log_weights, transition)``."""
        labels = values.get(OBJECT_SITE)
        if labels is None:
            index = systematic_resample(log_weights, self.generator)
            log_weights = torch.full_like(log_weights, -math.log(len(index)))
        else:
            min_prob = MIN_OBJECT_PROB if min_object_prob is None else min_object_prob
            index, log_weights = resample_by_object(log_weights, labels.long(), len(self.object_names), self.generator, min_prob)
        if transition is not None:
            transition = Transition(transition.ancestors[index], transition.mean, transition.std, transition.since)
        return {name: v[index] for name, v in values.items()}, log_weights, transition, index

    def resample(self) -> None:
        """Systematic resampling to equal weights; over the object's identity, within each
        object (``resample_by_object``)."""
        self.values, self.log_weights, self.transition, _ = self._resampled(self.values, self.log_weights, self.transition)

    def rejuvenate(self) -> float:
        """MCMC moves on the current (equally weighted) particles; returns the mean acceptance."""
        self.values, self.scale, acceptance = self._rejuvenated(self.values, self.attempts, self.transition, self.scale)
        return acceptance

    def _discrete_sites(self) -> dict[str, torch.Tensor]:
        """The prior's latent sites with a finite support (e.g. a mixture's ``component``), each
        with its support values ``(K,)``."""
        if self._discrete is None:
            trace = gm._run(self.prior, None, (), 1)
            self._discrete = {}
            for name, site in gm._sample_sites(trace).items():
                if name in POSE_SITES or site["is_observed"] or not site["fn"].has_enumerate_support:
                    continue
                self._discrete[name] = site["fn"].enumerate_support(expand=False).reshape(-1)
        return self._discrete

    def _gibbs(self, values: dict, attempts: list, last_power: float = 1.0) -> dict:
        """One exact Gibbs sweep over the discrete prior sites: each particle's value drawn from
        its full conditional given the pose (``K`` target evaluations per site)."""
        for name, support in self._discrete_sites().items():
            scores = []
            for v in support:
                trial = dict(values)
                trial[name] = torch.full_like(values[name], v.item())
                scores.append(self.log_target(trial, attempts, last_power=last_power))
            scores = torch.stack(scores, 1)  # (N, K)
            gumbel = -torch.log(-torch.log(torch.rand(scores.shape, generator=self.generator, dtype=torch.float64)))
            pick = torch.argmax(torch.where(torch.isfinite(scores), scores + gumbel, -math.inf), 1)
            values = dict(values)
            values[name] = support.to(values[name].dtype)[pick]
        return values

    def _rejuvenated(self, values: dict, attempts: list, transition: Transition | None, scale: torch.Tensor, last_power: float = 1.0,
                     current: torch.Tensor | None = None):
        """``mcmc_steps`` random-walk MH moves on ``(x, y, theta)`` of every particle, with an exact
        Gibbs sweep over the discrete prior sites before and after (static mode), under
        ``log_target`` (the last attempt to ``last_power``), from ``current``, the target at
        ``values`` where the caller knows it. Returns ``(values, scale, mean acceptance)``; ``self``
        is not changed (its generator advances)."""
        gibbs = transition is None and bool(self._discrete_sites())
        if gibbs:
            values, current = self._gibbs(values, attempts, last_power), None
        values = dict(values)
        if current is None:
            current = self.log_target(values, attempts, transition, last_power)
        min_scale = torch.tensor(self.config.min_scale, dtype=torch.float64)
        max_scale = torch.tensor(self.config.max_scale, dtype=torch.float64)
        accepted = []
        for _ in range(self.config.mcmc_steps):
            noise = torch.randn((self.num_particles, 3), generator=self.generator, dtype=torch.float64) * scale
            proposal = dict(values)
            for k, name in enumerate(POSE_SITES):
                proposal[name] = values[name] + noise[:, k]
            proposal["theta"] = wrap_angle(proposal["theta"])
            candidate = self.log_target(proposal, attempts, transition, last_power)
            log_u = torch.log(torch.rand(self.num_particles, generator=self.generator, dtype=torch.float64))
            accept = log_u < (candidate - current)  # symmetric proposal; NaN or -inf never accepted
            for name in POSE_SITES:
                values[name] = torch.where(accept, proposal[name], values[name])
            current = torch.where(accept, candidate, current)
            rate = float(accept.double().mean())
            accepted.append(rate)
            factor = math.exp(self.config.adapt_rate * (rate - self.config.target_accept))
            scale = torch.minimum(torch.maximum(scale * factor, min_scale), max_scale)
        if gibbs:
            values = self._gibbs(values, attempts, last_power)
        return values, scale, sum(accepted) / len(accepted) if accepted else None

    def propagate(self, displacement_mean: torch.Tensor, displacement_std: torch.Tensor) -> None:
        """Physical mode: move the particles through the transition model, ``O' = O + d`` with
        ``d ~ N(displacement_mean, displacement_std)`` (world frame, ``(3,)`` each). Weights are
        unchanged; later rejuvenation targets the transition from each particle's pre-move pose
        times the likelihoods of the attempts after it (``Transition``)."""
        mean = torch.as_tensor(displacement_mean, dtype=torch.float64).expand(3)
        std = torch.as_tensor(displacement_std, dtype=torch.float64).expand(3)
        ancestors = self.poses
        noise = torch.randn((self.num_particles, 3), generator=self.generator, dtype=torch.float64)
        step = mean + noise * std
        for k, name in enumerate(POSE_SITES):
            self.values[name] = self.values[name] + step[:, k]
        self.values["theta"] = wrap_angle(self.values["theta"])
        self.transition = Transition(ancestors, mean, std, len(self.attempts))

    # -- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Particles, weights, attempts and settings (the prior and models are code: not saved)."""
        return {
            "values": {k: v.tolist() for k, v in self.values.items()},
            "log_weights": self.log_weights.tolist(),
            "attempts": [{"grasp": g.to_dict(), "joint_angles": z.joint_angles.tolist(), "pads": z.pads.tolist(),
                          "approach": float(z.approach), "stable": float(z.stable)} for g, z in self.attempts],
            "config": asdict(self.config),
            "seed": self.seed,
            "scale": self.scale.tolist(),
            "transition": None if self.transition is None else {
                "ancestors": self.transition.ancestors.tolist(), "mean": self.transition.mean.tolist(),
                "std": self.transition.std.tolist(), "since": self.transition.since},
        }

    @classmethod
    def from_dict(cls, data: dict, prior: Callable, models=None) -> "ParticleBelief":
        """The belief ``to_dict`` saved, with ``prior`` and ``models`` given again. Every field is
        checked (the prior's sites, particle counts, finite values and log-weights, attempts,
        config, seed, scale) before anything is built; a bad one raises naming it."""
        if not isinstance(data, dict):
            raise TypeError(f"a belief dict must be a dict, got {type(data).__name__}")
        keys = ("values", "log_weights", "attempts", "config", "seed", "scale", "transition")
        missing = [k for k in keys if k not in data and k != "transition"]  # older files have no transition
        unknown = sorted(str(k) for k in data if k not in keys)
        if missing or unknown:
            raise ValueError(f"a belief dict needs the keys {', '.join(keys)}; missing {missing}, unknown {unknown}")
        _check_models(models)
        sites = gm.check_prior(prior)
        given = data["values"]
        if not isinstance(given, dict) or sorted(given) != sorted(sites):
            raise ValueError(f"belief values must be given for exactly the prior's sites {list(sites)}, got "
                             f"{sorted(given) if isinstance(given, dict) else type(given).__name__}")
        values = {k: _float_list(given[k], f"values[{k!r}]") if k in POSE_SITES else _tensor(given[k], f"values[{k!r}]")
                  for k in sites}
        n = len(values["x"])
        if n < 1 or any(len(v) != n for v in values.values()):
            raise ValueError(f"belief values need the same number (>= 1) of particles per site, got "
                             f"{ {k: len(v) for k, v in values.items()} }")
        log_weights = _float_list(data["log_weights"], "log_weights", allow_neg_inf=True)
        if len(log_weights) != n:
            raise ValueError(f"log_weights must have one entry per particle ({n}), got {len(log_weights)}")
        if not torch.isfinite(log_weights).any():
            raise ValueError("log_weights are all -inf: no particle carries weight")
        if not isinstance(data["attempts"], list):
            raise TypeError(f"attempts must be a list, got {type(data['attempts']).__name__}")
        attempts = []
        for t, a in enumerate(data["attempts"]):
            if not isinstance(a, dict) or sorted(a) != ["approach", "grasp", "joint_angles", "pads", "stable"]:
                raise ValueError(f"attempts[{t}] must be a dict with keys grasp, joint_angles, pads, approach, stable, got {a!r}")
            try:
                attempts.append((Grasp.from_dict(a["grasp"]), Readings(*(_tensor(a[k], k, torch.float64)
                                                                       for k in ("joint_angles", "pads", "approach", "stable")))))
            except (TypeError, ValueError) as e:
                raise type(e)(f"attempts[{t}]: {e}") from e
        config = BeliefConfig.from_dict(data["config"])
        seed = _integer(data["seed"], "seed", 0)
        scale = _float_list(data["scale"], "scale")
        if scale.shape != (3,) or not (scale > 0).all():
            raise ValueError(f"scale must be 3 positive numbers, got {data['scale']!r}")
        return cls(prior, models, values, log_weights, config, attempts, seed, scale, _transition(data.get("transition"), n, len(attempts)))


def _transition(saved, n: int, num_attempts: int) -> "Transition | None":
    """The saved physical-mode transition: ``ancestors (N, 3)``, ``mean``/``std`` ``(3,)`` or
    ``(N, 3)`` finite (std >= 0), ``since`` an attempt index."""
    if saved is None:
        return None
    if not isinstance(saved, dict) or sorted(saved) != ["ancestors", "mean", "since", "std"]:
        raise ValueError(f"transition must be None or a dict with keys ancestors, mean, std, since, got {str(saved)[:80]}")
    parts = {k: _tensor(saved[k], f"transition[{k!r}]", torch.float64) for k in ("ancestors", "mean", "std")}
    if parts["ancestors"].shape != (n, 3) or any(parts[k].shape not in ((3,), (n, 3)) for k in ("mean", "std")):
        raise ValueError(f"transition needs ancestors ({n}, 3) and mean, std (3,) or ({n}, 3); got "
                         f"{ {k: tuple(v.shape) for k, v in parts.items()} }")
    if not all(torch.isfinite(v).all() for v in parts.values()) or (parts["std"] < 0).any():
        raise ValueError("transition tensors must be finite, with std >= 0")
    since = _integer(saved["since"], "transition['since']", 0)
    if since > num_attempts:
        raise ValueError(f"transition['since'] = {since} is beyond the {num_attempts} attempts")
    return Transition(parts["ancestors"], parts["mean"], parts["std"], since)


def _check_models(models) -> None:
    if models is not None and not isinstance(models, (GraspLikelihood, ObjectLikelihood, ObjectModels)) and not callable(getattr(models, "predict", None)):
        raise TypeError(f"models must be learned models (load_models('box')), ObjectModels, a likelihood, or None; got {type(models).__name__}")


def _tensor(value, name: str, dtype: torch.dtype | None = None) -> torch.Tensor:
    if isinstance(value, (str, bytes, dict, bool)) or value is None:
        raise TypeError(f"{name} must be a list of numbers, got {type(value).__name__}: {value!r}")
    try:
        return torch.tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a list of numbers, got {value!r}") from e


def _float_list(value, name: str, allow_neg_inf: bool = False) -> torch.Tensor:
    """A flat list of finite numbers (``-inf`` too where allowed) as a float64 ``(N,)`` tensor."""
    if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise TypeError(f"{name} must be a list of numbers, got {str(value)[:80]}")
    t = torch.tensor(value, dtype=torch.float64).reshape(-1)
    ok = torch.isfinite(t) | ((t == -math.inf) if allow_neg_inf else False)
    if not ok.all():
        raise ValueError(f"{name} must be finite{' or -inf' if allow_neg_inf else ''}, got {t[~ok][:3].tolist()} among them")
    return t
