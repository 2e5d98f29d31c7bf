"""The Pyro generative model: a prior over the object pose, then one reading and one outcome
site per grasp attempt. Declared once (``grasp_model``); every log density below comes from a
trace of it.

::

    with pyro.plate("particles", N, dim=-1):
        prior()                                   # sites x, y, theta (+ extras), each (N,)
        O = Pose2D(x, y, wrap(theta))
        for t, (G_t, Z_t) in enumerate(attempts):
            pred = models.predict(G_t^-1 * O, grasp_type(G_t))       # batch (N,)
            z_t ~ ReadingDistribution(pred)       # (N, 13): 6 joint angles (mixture), 7 pads
            s_t ~ Bernoulli(pred.stable_prob)     # (N,)

Log densities are evaluated by conditioning the model on latent values (``poutine.condition``),
tracing it once (vectorised over the particle plate) and summing the ``log_prob`` of every
*observed* site: conditioned latents, ``pyro.factor`` terms inside a prior, and the ``z_t``/``s_t``
of attempts that have readings (an attempt with ``readings=None`` is unobserved and adds nothing).
"""

from __future__ import annotations

import math
import re
from typing import Callable, Protocol, Sequence

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.poutine.util import site_is_subsample
from torch.distributions import constraints

from probgrasp.gp.prediction import NUM_FINGERS, NUM_JOINTS, NUM_PADS, READING_SIZE, Prediction, Readings
from probgrasp.pose import Grasp, Pose2D, wrap_angle

POSE_SITES = ("x", "y", "theta")
PLATE = "particles"
PROB_EPS = 1e-6  # pad and stability probabilities are clamped to [PROB_EPS, 1 - PROB_EPS]
_ATTEMPT_SITE = re.compile(r"[zs]_\d+$")

Attempt = tuple[Grasp, "Readings | None"]


class GraspModels(Protocol):
    """What the model needs from the learned models (``probgrasp.gp``)."""

    object_name: str

    def predict(self, r: torch.Tensor, grasp_type: str) -> Prediction:
        """``r``: ``(..., 3)`` float64 relative poses; the prediction has batch shape ``r.shape[:-1]``."""
        ...


def grasp_type(grasp: Grasp) -> str:
    """The models' key for a grasp: ``"side"``, ``"top"``, or e.g. ``"side@0.50"`` with a spread."""
    return grasp.approach if grasp.spread == 0 else f"{grasp.approach}@{grasp.spread:.2f}"


# -- distributions ---------------------------------------------------------------------------
class _ReadingSupport(constraints.Constraint):
    """13-vectors: 6 finite joint angles, then 7 pads in {0, 1}."""

    event_dim = 1

    def check(self, value: torch.Tensor) -> torch.Tensor:
        joints, pads = value[..., :NUM_JOINTS], value[..., NUM_JOINTS:]
        return torch.isfinite(joints).all(-1) & ((pads == 0) | (pads == 1)).all(-1)


def _clamp_prob(p: torch.Tensor) -> torch.Tensor:
    return p.clamp(PROB_EPS, 1.0 - PROB_EPS)


class ReadingDistribution(dist.TorchDistribution):
    """One attempt's readings as a 13-vector ``[joint_angles (6), pads (7)]``.

    Finger ``f`` (joints ``2f, 2f+1``) closed to its limit with probability ``closed_prob[f]``:
    then its joints ``~ Normal(closed_mean, closed_scale)``; otherwise it was stopped and its
    joints ``~ StudentT(joint_df, joint_mean, joint_scale)``; the two joints of a finger share the
    regime, fingers are independent. Pads ``~ Bernoulli(pad_prob)`` independently (0./1.).
    Arguments are ``(*B, 6)`` (joints), ``(*B, 3)`` (``closed_prob``) and ``(*B, 7)``
    (``pad_prob``), broadcast together; ``batch_shape = B``, ``event_shape = (13,)``.
    Probabilities are validated to lie in [0, 1], then clamped to ``[PROB_EPS, 1 - PROB_EPS]``
    (1e-6), so an outcome the model deems impossible costs ``log(1e-6)`` instead of ``-inf``.
    """

    arg_constraints = {
        "joint_mean": constraints.real, "joint_scale": constraints.positive, "joint_df": constraints.positive,
        "closed_prob": constraints.unit_interval, "closed_mean": constraints.real, "closed_scale": constraints.positive,
        "pad_prob": constraints.unit_interval,
    }
    support = _ReadingSupport()
    has_rsample = False
    _WIDTHS = {"joint_mean": NUM_JOINTS, "joint_scale": NUM_JOINTS, "joint_df": NUM_JOINTS, "closed_prob": NUM_FINGERS,
               "closed_mean": NUM_JOINTS, "closed_scale": NUM_JOINTS, "pad_prob": NUM_PADS}

    def __init__(self, joint_mean, joint_scale, joint_df, closed_prob, closed_mean, closed_scale, pad_prob, validate_args=None):
        args = dict(joint_mean=joint_mean, joint_scale=joint_scale, joint_df=joint_df, closed_prob=closed_prob,
                    closed_mean=closed_mean, closed_scale=closed_scale, pad_prob=pad_prob)
        bad = {k: tuple(v.shape) for k, v in args.items() if v.shape[-1:] != (self._WIDTHS[k],)}
        if bad:
            raise ValueError(f"ReadingDistribution argument widths must be {self._WIDTHS}; got shapes {bad}")
        batch_shape = torch.broadcast_shapes(*(v.shape[:-1] for v in args.values()))
        for k, v in args.items():
            setattr(self, k, v.expand(batch_shape + v.shape[-1:]))
        super().__init__(batch_shape, torch.Size([READING_SIZE]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        new = self._get_checked_instance(ReadingDistribution, _instance)
        batch_shape = torch.Size(batch_shape)
        for k, width in self._WIDTHS.items():
            setattr(new, k, getattr(self, k).expand(batch_shape + (width,)))
        super(ReadingDistribution, new).__init__(batch_shape, self.event_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def _closed_per_joint(self) -> torch.Tensor:
        return _clamp_prob(self.closed_prob).repeat_interleave(2, dim=-1)

    @property
    def mean(self) -> torch.Tensor:
        c = self._closed_per_joint()
        joints = c * self.closed_mean + (1 - c) * self.joint_mean
        return torch.cat([joints, _clamp_prob(self.pad_prob)], dim=-1)

    @property
    def variance(self) -> torch.Tensor:
        c = self._closed_per_joint()
        t_var = self.joint_scale**2 * self.joint_df / (self.joint_df - 2).clamp_min(1e-6)
        second = c * (self.closed_scale**2 + self.closed_mean**2) + (1 - c) * (t_var + self.joint_mean**2)
        mean = c * self.closed_mean + (1 - c) * self.joint_mean
        p = _clamp_prob(self.pad_prob)
        return torch.cat([second - mean**2, p * (1 - p)], dim=-1)

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)[:-1]
        with torch.no_grad():
            closed = torch.bernoulli(_clamp_prob(self.closed_prob).expand(shape + (NUM_FINGERS,))).repeat_interleave(2, dim=-1)
            at_limit = dist.Normal(self.closed_mean, self.closed_scale).sample(sample_shape)
            stopped = dist.StudentT(self.joint_df, self.joint_mean, self.joint_scale).sample(sample_shape)
            pads = torch.bernoulli(_clamp_prob(self.pad_prob).expand(shape + (NUM_PADS,)))
        return torch.cat([torch.where(closed == 1, at_limit, stopped), pads], dim=-1)

    def joint_log_prob(self, joints: torch.Tensor) -> torch.Tensor:
        """``log p(joint angles)``: ``(..., 6)`` -> ``(...,)``, the per-finger mixture."""
        closed = dist.Normal(self.closed_mean, self.closed_scale, validate_args=False).log_prob(joints)
        stopped = dist.StudentT(self.joint_df, self.joint_mean, self.joint_scale, validate_args=False).log_prob(joints)
        per_finger = lambda lp: lp.unflatten(-1, (NUM_FINGERS, 2)).sum(-1)  # noqa: E731
        c = _clamp_prob(self.closed_prob)
        return torch.logaddexp(torch.log(c) + per_finger(closed), torch.log1p(-c) + per_finger(stopped)).sum(-1)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        joints, pads = value[..., :NUM_JOINTS], value[..., NUM_JOINTS:]
        p = _clamp_prob(self.pad_prob)
        log_pads = torch.log(torch.where(pads == 1, p, 1 - p)).sum(-1)  # pads are exactly 0./1.
        return self.joint_log_prob(joints) + log_pads


def reading_distribution(pred: Prediction, validate_args=None) -> ReadingDistribution:
    """The ``z_t`` site's distribution for a prediction of batch shape ``B``."""
    return ReadingDistribution(pred.joint_mean, pred.joint_scale, pred.joint_df, pred.closed_prob, pred.closed_mean,
                               pred.closed_scale, pred.pad_prob, validate_args=validate_args)


def stability_distribution(pred: Prediction, validate_args=None) -> dist.Bernoulli:
    """The ``s_t`` site's distribution: ``Bernoulli(stable_prob)``, probability clamped to
    ``[PROB_EPS, 1 - PROB_EPS]``; batch shape ``B``."""
    return dist.Bernoulli(probs=_clamp_prob(pred.stable_prob), validate_args=validate_args)


# -- the model -------------------------------------------------------------------------------
def _check_readings(readings) -> Readings:
    if not isinstance(readings, Readings):
        raise TypeError(f"readings must be probgrasp.gp.prediction.Readings or None, got {type(readings).__name__}")
    j, p, s = (torch.as_tensor(v) for v in (readings.joint_angles, readings.pads, readings.stable))
    if j.shape[-1:] != (NUM_JOINTS,) or p.shape[-1:] != (NUM_PADS,):
        raise ValueError(f"readings need joint_angles (..., {NUM_JOINTS}) and pads (..., {NUM_PADS}), got {tuple(j.shape)} and {tuple(p.shape)}")
    if not (torch.isfinite(j).all() and torch.isfinite(p).all() and torch.isfinite(s).all()):
        raise ValueError("readings contain NaN or infinite values")
    if not (((p == 0) | (p == 1)).all() and ((s == 0) | (s == 1)).all()):
        raise ValueError("readings' pads and stable must be 0 or 1")
    return readings


def _check_attempts(attempts) -> list:
    out = []
    for t, attempt in enumerate(attempts):
        try:
            grasp, readings = attempt
        except (TypeError, ValueError):
            raise TypeError(f"attempt {t} must be a (Grasp, Readings | None) pair, got {attempt!r}") from None
        if not isinstance(grasp, Grasp):
            raise TypeError(f"attempt {t}: expected a probgrasp.Grasp, got {type(grasp).__name__}")
        out.append((grasp, None if readings is None else _check_readings(readings)))
    return out


def grasp_model(prior: Callable, models: GraspModels | None, attempts: Sequence[Attempt], num_particles: int) -> torch.Tensor:
    """The generative model. ``attempts``: ``(Grasp, Readings | None)`` pairs; ``None`` leaves
    ``z_t``/``s_t`` unobserved (sampled). ``models`` may be ``None`` when there are no attempts.
    Returns the ``(N, 3)`` float64 poses ``(x, y, theta)`` with theta wrapped to ``(-pi, pi]``."""
    attempts = _check_attempts(attempts)
    with pyro.plate(PLATE, num_particles, dim=-1):
        # The prior's return value is not part of the protocol: read its sites from a nested
        # trace (which passes every message on to the handlers outside, e.g. condition).
        sites = poutine.trace(prior).get_trace().nodes
        missing = [name for name in POSE_SITES if sites.get(name, {}).get("type") != "sample"]
        if missing:
            raise ValueError(f"prior {prior!r} has no pyro.sample site(s) {', '.join(map(repr, missing))}")
        pose = Pose2D(*(torch.as_tensor(sites[name]["value"]).to(torch.float64) for name in POSE_SITES))
        for t, (grasp, readings) in enumerate(attempts):
            pred = models.predict(grasp.relative(pose).as_tensor(), grasp_type(grasp))
            pyro.sample(f"z_{t}", reading_distribution(pred), obs=None if readings is None else readings.vector())
            pyro.sample(f"s_{t}", stability_distribution(pred), obs=None if readings is None else readings.stable)
    return pose.as_tensor()


# -- traces ----------------------------------------------------------------------------------
def _is_attempt_site(name: str) -> bool:
    return _ATTEMPT_SITE.match(name) is not None


def _sample_sites(trace) -> dict:
    return {n: s for n, s in trace.nodes.items() if s["type"] == "sample" and not site_is_subsample(s)}


def _run(prior, models, attempts, num_particles: int, values: dict | None = None):
    """One trace of ``grasp_model`` (conditioned on ``values`` if given), with its sites'
    shapes checked against the particle plate."""
    if not callable(prior):
        raise TypeError(f"a prior must be a callable with pyro.sample sites x, y, theta; got {type(prior).__name__}")
    fn = grasp_model if values is None else poutine.condition(grasp_model, data=values)
    plate = f"pyro.plate({PLATE!r}, {num_particles}, dim=-1)"
    try:
        trace = poutine.trace(fn).get_trace(prior, models, attempts, num_particles)
    except ValueError as e:
        if "Shape mismatch inside plate" not in str(e):
            raise
        raise ValueError(
            f"prior {prior!r} does not broadcast over the particles: it is called inside {plate}, so every site "
            f"must describe one particle (scalar parameters, or batch shape ({num_particles},)) and let the plate "
            f"broadcast it. Pyro said: {e}"
        ) from e
    want = torch.Size([num_particles])
    for name, site in _sample_sites(trace).items():
        if _is_attempt_site(name):
            if site["fn"].batch_shape != want:
                raise ValueError(f"site {name!r}: models.predict returned batch shape {tuple(site['fn'].batch_shape)}, expected {tuple(want)}")
            continue
        bad_value = name in POSE_SITES and torch.as_tensor(site["value"]).shape != want
        if site["fn"].batch_shape != want or bad_value:
            raise ValueError(
                f"prior site {name!r} has batch shape {tuple(site['fn'].batch_shape)} and value shape "
                f"{tuple(torch.as_tensor(site['value']).shape)}; inside {plate} every prior site must have batch shape "
                f"{tuple(want)} (x, y and theta also scalar events): sample one particle's value, let the plate broadcast, "
                f"and open no plates of your own"
            )
    return trace


def _latent_names(trace) -> tuple[str, ...]:
    return tuple(n for n, s in _sample_sites(trace).items() if not s["is_observed"] and not _is_attempt_site(n))


def check_prior(prior) -> tuple[str, ...]:
    """Trace ``prior`` once inside a particle plate of size 2 and return the names of its latent
    sample sites, in order (e.g. ``("x", "y", "theta")`` or ``("component", "x", "y", "theta")``).

    Raises ``TypeError`` for a non-callable, ``ValueError`` for a prior lacking ``x``, ``y`` or
    ``theta``, using a reserved site name (``z_<t>``, ``s_<t>``), or whose sites do not have the
    plate's batch shape.
    """
    trace = _run(prior, None, (), 2)
    reserved = [n for n in _sample_sites(trace) if _is_attempt_site(n)]
    if reserved:
        raise ValueError(f"prior {prior!r} uses reserved site name(s) {', '.join(map(repr, reserved))} (z_<t>, s_<t> are the attempts' sites)")
    return _latent_names(trace)


def sample_prior(prior, num_particles: int, seed: int | None = None) -> dict[str, torch.Tensor]:
    """Draw ``num_particles`` values of every latent prior site in one vectorised trace.

    Returns ``{name: (N, ...) tensor}``, with ``"theta"`` wrapped to ``(-pi, pi]``. ``seed=None``
    uses torch's global RNG; an int seeds a forked RNG, leaving the global state untouched.
    """
    if not isinstance(num_particles, int) or num_particles < 1:
        raise ValueError(f"num_particles must be a positive int, got {num_particles!r}")
    with torch.random.fork_rng(devices=[], enabled=seed is not None):
        if seed is not None:
            torch.manual_seed(seed)
        trace = _run(prior, None, (), num_particles)
    sites = _sample_sites(trace)
    values = {name: sites[name]["value"] for name in _latent_names(trace)}
    values["theta"] = wrap_angle(values["theta"])
    return values


def _check_values(values: dict) -> tuple[dict, int]:
    if not isinstance(values, dict) or any(name not in values for name in POSE_SITES):
        missing = [n for n in POSE_SITES if not isinstance(values, dict) or n not in values]
        raise ValueError(f"values must be a dict with (N,) tensors for every latent site; missing {', '.join(map(repr, missing))}")
    values = {name: torch.as_tensor(v) for name, v in values.items()}
    n = values["x"].shape[0] if values["x"].ndim == 1 else -1
    for name, v in values.items():
        if (name in POSE_SITES and v.shape != (n,)) or v.ndim == 0 or v.shape[0] != n or n < 1:
            raise ValueError(f"values[{name!r}] has shape {tuple(v.shape)}; every site needs shape (N, ...) with x, y, theta (N,), got N={n}")
    return values, n


def _observed_log_prob(prior, models, attempts, values: dict) -> tuple[object, int]:
    """Conditioned trace with log-probs of its observed sites computed; checks that ``values``
    covers exactly the prior's latent sites."""
    values, n = _check_values(values)
    trace = _run(prior, models, attempts, n, values)
    sites = _sample_sites(trace)
    unknown = [k for k in values if k not in sites]
    if unknown:
        raise ValueError(f"values given for site(s) {', '.join(map(repr, unknown))} that prior {prior!r} does not have")
    missing = _latent_names(trace)
    if missing:
        raise ValueError(f"values lack the prior's latent site(s) {', '.join(map(repr, missing))}")
    trace.compute_log_prob(site_filter=lambda name, site: site["is_observed"])
    return trace, n


def _sum_observed(trace, n: int) -> torch.Tensor:
    total = torch.zeros(n, dtype=torch.float64)
    for site in _sample_sites(trace).values():
        if site["is_observed"]:
            total = total + site["log_prob"]
    return total


def log_prior(prior, values: dict[str, torch.Tensor]) -> torch.Tensor:
    """``(N,)`` log prior density of the particles ``values`` (every latent site, ``(N, ...)``)."""
    trace, n = _observed_log_prob(prior, None, (), values)
    return _sum_observed(trace, n)


def log_joint(prior, models: GraspModels, attempts: Sequence[Attempt], values: dict[str, torch.Tensor]) -> torch.Tensor:
    """``(N,)`` unnormalised log posterior: ``log p(O) + sum_t log p(z_t, s_t | O)`` over the
    attempts with readings; the MCMC target. ``values``: every latent prior site, ``(N, ...)``."""
    trace, n = _observed_log_prob(prior, models, attempts, values)
    return _sum_observed(trace, n)


def _conditioned_pose():
    """Placeholder prior for likelihoods: x, y, theta always conditioned (log-density 0)."""
    for name in POSE_SITES:
        pyro.sample(name, dist.ImproperUniform(constraints.real, (), ()))


def _check_poses(poses) -> torch.Tensor:
    poses = torch.as_tensor(poses)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
        raise ValueError(f"poses must be an (N, 3) tensor of (x, y, theta), got shape {tuple(poses.shape)}")
    if not torch.isfinite(poses).all():
        raise ValueError("poses contain NaN or infinite values")
    return poses


def attempt_log_likelihoods(models: GraspModels, attempts: Sequence[Attempt], poses: torch.Tensor) -> torch.Tensor:
    """``(T, N)``: row ``t`` is ``log p(z_t, s_t | O_i)`` for the ``(N, 3)`` poses (0 for an
    attempt without readings). One trace for all attempts."""
    poses = _check_poses(poses)
    values = {name: poses[:, i] for i, name in enumerate(POSE_SITES)}
    attempts = list(attempts)
    trace, n = _observed_log_prob(_conditioned_pose, models, attempts, values)
    zero = torch.zeros(n, dtype=torch.float64)
    rows = []
    for t in range(len(attempts)):
        z, s = trace.nodes[f"z_{t}"], trace.nodes[f"s_{t}"]
        rows.append(z["log_prob"] + s["log_prob"] if z["is_observed"] else zero)
    return torch.stack(rows) if rows else torch.zeros(0, n, dtype=torch.float64)


def log_likelihood(models: GraspModels, grasp: Grasp, readings: Readings, poses: torch.Tensor) -> torch.Tensor:
    """``(N,)`` ``log p(z, s | O_i)`` of one attempt's ``readings`` for the ``(N, 3)`` poses,
    from a trace of ``grasp_model``. NaN or wrongly shaped readings raise ``ValueError``."""
    if readings is None:
        raise ValueError("log_likelihood needs readings (got None)")
    return attempt_log_likelihoods(models, [(grasp, readings)], poses)[0]


def log_likelihood_from_prediction(pred: Prediction, readings: Readings, include_stable: bool = True, validate: bool = True) -> torch.Tensor:
    """``log p(z, s | r)`` straight from a ``Prediction`` of any batch shape ``B`` (e.g.
    ``(G, N)``); ``readings`` may be batched too (``(*R,)``, broadcasting against ``B``, e.g.
    ``(G, K, 1)`` simulated readings against ``(G, 1, N)`` predictions give ``(G, K, N)``).
    Same distributions as the model's ``z_t``/``s_t`` sites; ``include_stable=False`` drops ``s``.
    ``validate=False`` skips the argument and reading checks (for readings the package made
    itself, in the planners' hot path).
    """
    if validate:
        _check_readings(readings)
    flag = None if validate else False
    ll = reading_distribution(pred, flag).log_prob(readings.vector())
    if include_stable:
        ll = ll + stability_distribution(pred, flag).log_prob(readings.stable)
    return ll


def log_likelihood_matrix(pred: Prediction, readings: Readings, include_stable: bool = False) -> torch.Tensor:
    """``(G, K, N)``: ``log p(z_gk | r_gn)`` of ``K`` readings per grasp (``readings`` batch
    ``(G, K)``) under the ``(G, N)`` predictions: the planners' inner loop.

    The same densities as ``ReadingDistribution`` (tested equal), arranged so that every term
    that depends only on ``(g, n)`` is computed once rather than ``K`` times, and the pad terms are
    one batched matrix product: ``sum_j [z_j log p_j + (1 - z_j) log(1 - p_j)]``.
    """
    # Per (g, n) constants, (G, 1, N, 6).
    df, inv_scale = pred.joint_df[:, None], 1.0 / pred.joint_scale[:, None]
    half_df1 = (df + 1) / 2
    t_const = torch.lgamma(half_df1) - torch.lgamma(df / 2) - 0.5 * torch.log(df * math.pi) + torch.log(inv_scale)
    c_inv = 1.0 / pred.closed_scale[:, None]
    c_const = torch.log(c_inv) - 0.5 * math.log(2 * math.pi)
    # Per (g, k, n, joint) terms.
    z = readings.joint_angles[:, :, None, :]  # (G, K, 1, 6)
    d = (z - pred.joint_mean[:, None]) * inv_scale
    stopped = t_const - half_df1 * torch.log1p(d * d / df)
    e = (z - pred.closed_mean[:, None]) * c_inv
    closed = c_const - 0.5 * e * e
    per_finger = lambda lp: lp.unflatten(-1, (NUM_FINGERS, 2)).sum(-1)  # noqa: E731
    c = _clamp_prob(pred.closed_prob)[:, None]  # (G, 1, N, 3)
    joints = torch.logaddexp(torch.log(c) + per_finger(closed), torch.log1p(-c) + per_finger(stopped)).sum(-1)  # (G, K, N)
    p = _clamp_prob(pred.pad_prob)  # (G, N, 7)
    log_p, log_q = torch.log(p), torch.log1p(-p)
    pads = torch.bmm(readings.pads, (log_p - log_q).mT) + log_q.sum(-1)[:, None, :]
    total = joints + pads
    if include_stable:
        s = _clamp_prob(pred.stable_prob)[:, None, :]  # (G, 1, N)
        total = total + torch.where(readings.stable[:, :, None] == 1, torch.log(s), torch.log1p(-s))
    return total
