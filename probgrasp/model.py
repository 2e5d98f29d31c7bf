"""The Pyro generative model: a prior over the object pose, then one readings site and one
outcome site per grasp attempt. Declared once (``grasp_model``); every density the package uses
is this model's, computed by its likelihood object (``probgrasp.likelihood``).

::

    with pyro.plate("particles", N, dim=-1):
        prior()                                   # sites x, y, theta (+ extras, e.g. object), each (N,)
        O = Pose2D(x, y, wrap(theta))
        for t, (G_t, Z_t) in enumerate(attempts):
            z_t ~ AttemptReadings(likelihood, attempts before t, G_t, O)   # (N, 14): the readings of
                      # attempt t given those before it: their errors are shared (likelihood docstring)
            s_t ~ Bernoulli(P(stable | G_t^-1 O))  # (N,): the shake test, independent given the pose

Each attempt's two sites count with its grasp type's learning rate (``poutine.scale``; 1 unless
the likelihood's calibration record says otherwise). ``log_joint`` and the likelihood helpers
below trace the model and sum its observed sites; the belief's MCMC moves call the likelihood
object directly (one batched call, no trace), and a test holds the two equal.

A readings value is the 14-vector ``[joint_angles (6), pads (7), approach (1)]``.
"""

from __future__ import annotations

import re
from typing import Callable, Sequence

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.poutine.util import site_is_subsample
from torch.distributions import constraints

from probgrasp.gp.prediction import APPROACH_SHORTFALL_RANGE, JOINT_RANGE, NUM_JOINTS, NUM_PADS, Readings
from probgrasp.identity import OBJECT_SITE, ObjectLikelihood
from probgrasp.likelihood import clamp_prob, grasp_type
from probgrasp.pose import Grasp, GraspSet, Pose2D, wrap_angle

POSE_SITES = ("x", "y", "theta")
PLATE = "particles"
_ATTEMPT_SITE = re.compile(r"[zds]_\d+$")
READINGS_SIZE = NUM_JOINTS + NUM_PADS + 1

Attempt = tuple[Grasp, "Readings | None"]


# -- the readings site ------------------------------------------------------------------------
def readings_vector(readings: Readings) -> torch.Tensor:
    """``(*B, 14)``: a ``z_t`` site's value, ``[joint_angles, pads, approach]``."""
    return torch.cat([readings.joint_angles, readings.pads, readings.approach[..., None]], dim=-1)


def readings_from_vector(value: torch.Tensor, stable: torch.Tensor | None = None) -> Readings:
    stable = torch.zeros(value.shape[:-1], dtype=value.dtype) if stable is None else torch.as_tensor(stable, dtype=value.dtype).expand(value.shape[:-1])
    return Readings(value[..., :NUM_JOINTS], value[..., NUM_JOINTS:NUM_JOINTS + NUM_PADS], value[..., -1], stable)


class _ReadingsSupport(constraints.Constraint):
    """14-vectors: 6 finite joint angles, 7 pads in {0, 1}, a finite approach shortfall."""

    event_dim = 1

    def check(self, value: torch.Tensor) -> torch.Tensor:
        pads = value[..., NUM_JOINTS:NUM_JOINTS + NUM_PADS]
        return torch.isfinite(value).all(-1) & ((pads == 0) | (pads == 1)).all(-1)


class AttemptReadings(dist.TorchDistribution):
    """The ``z_t`` site: attempt ``t``'s readings given the attempts before it, at ``N`` poses (or
    the particles of several objects: an ``ObjectLikelihood`` with their ``labels``); batch shape
    ``(N,)``, event shape ``(14,)``. ``log_prob`` is the likelihood's conditional density of the
    readings without the shake outcome (``s_t`` is its own site), untempered (the model scales
    the site)."""

    arg_constraints: dict = {}
    support = _ReadingsSupport()
    has_rsample = False

    def __init__(self, likelihood, past: list, grasp: Grasp, poses: torch.Tensor, labels: torch.Tensor | None = None, validate_args=None):
        self.likelihood, self.past, self.grasp, self.poses, self.labels = likelihood, past, grasp, poses, labels
        super().__init__(torch.Size([poses.shape[0]]), torch.Size([READINGS_SIZE]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        if torch.Size(batch_shape) != self.batch_shape:
            raise NotImplementedError("AttemptReadings has the particle plate's batch shape only")
        return self

    def _next(self, heads=None):
        grasps = GraspSet.from_grasps([self.grasp])
        kwargs = {} if heads is None else {"heads": heads}
        if self.labels is None:
            return self.likelihood.next_attempt(self.past, grasps, self.poses, **kwargs)
        return self.likelihood.next_attempt(self.past, grasps, self.poses, self.labels, **kwargs)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        value = torch.as_tensor(value, dtype=torch.float64)
        if value.shape[:-1] not in ((), self.batch_shape):
            raise ValueError(f"AttemptReadings scores one reading or one per particle, got shape {tuple(value.shape)}")
        (_, part), = self._next().parts
        if value.ndim == 1:  # the observed readings, the same for every particle
            return part.log_prob(readings_from_vector(value).map(lambda t: t[None, None]), include_stable=False, tempered=False)[0, 0]
        # Drawn readings, one per particle: each scored by its own particle (a sampled site's value).
        return torch.stack([part.log_prob(readings_from_vector(value[i]).map(lambda t: t[None, None]), include_stable=False, tempered=False)[0, 0, i]
                            for i in range(len(value))])

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        """One reading per particle, each from its own conditional (``sample_shape`` must be ``()``),
        with random numbers from torch's global generator."""
        if torch.Size(sample_shape) != torch.Size():
            raise NotImplementedError("AttemptReadings draws one reading per particle")
        with torch.no_grad():
            (_, part), = self._next().parts
            n = self.batch_shape[0]
            return readings_vector(part.sample(torch.arange(n), int(torch.randint(2**31, ())), dtype=torch.float64))[0]


# -- the model ---------------------------------------------------------------------------------
def check_readings(readings) -> Readings:
    """``readings`` if they are one attempt's ``Readings`` (unbatched, finite) that the hand can
    produce: joint angles within ``JOINT_RANGE``, the approach shortfall within
    ``APPROACH_SHORTFALL_RANGE`` (``probgrasp.gp.prediction``); else a clear error."""
    if not isinstance(readings, Readings):
        raise TypeError(f"readings must be probgrasp.gp.prediction.Readings or None, got {type(readings).__name__}")
    if readings.joint_angles.shape != (NUM_JOINTS,) or readings.pads.shape != (NUM_PADS,) or readings.approach.ndim != 0:
        raise ValueError(f"readings must be one attempt's: joint_angles ({NUM_JOINTS},), pads ({NUM_PADS},), approach and stable scalars; "
                         f"got shapes {tuple(readings.joint_angles.shape)}, {tuple(readings.pads.shape)}, {tuple(readings.approach.shape)}")
    joints = readings.joint_angles.tolist()
    low, high = JOINT_RANGE
    if any(not low <= q <= high for q in joints):
        raise ValueError(f"Readings.joint_angles must lie within [-pi, pi] rad (angles of revolute joints, as measured), "
                         f"got {[round(q, 4) for q in joints]}")
    low, high = APPROACH_SHORTFALL_RANGE
    if not low <= float(readings.approach) <= high:
        raise ValueError(f"Readings.approach must lie within [{low}, {high}] m (the approach shortfall), got {float(readings.approach)!r}")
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
        if readings is not None and out and out[-1][1] is None:
            raise ValueError(f"attempt {t} has readings but an attempt before it has none: observed attempts come first "
                             "(each attempt's readings are conditioned on those before it)")
        out.append((grasp, None if readings is None else check_readings(readings)))
    return out


def grasp_model(prior: Callable, likelihood, attempts: Sequence[Attempt], num_particles: int) -> torch.Tensor:
    """The generative model. ``likelihood``: a ``GraspLikelihood`` (or an ``ObjectLikelihood`` for
    a prior with an ``object`` site); ``None`` when there are no attempts. ``attempts``:
    ``(Grasp, Readings | None)`` pairs; ``None`` leaves ``z_t`` and ``s_t`` unobserved (sampled).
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
        if not attempts:
            return pose.as_tensor()
        labels = _object_labels(prior, likelihood, sites, num_particles)
        poses = pose.as_tensor().expand(num_particles, 3)
        past: list = []
        for t, (grasp, readings) in enumerate(attempts):
            kind = grasp_type(grasp)
            with poutine.scale(scale=likelihood.rate(kind)):
                pyro.sample(f"z_{t}", AttemptReadings(likelihood, list(past), grasp, poses, labels),
                            obs=None if readings is None else readings_vector(readings))
                stable_prob = _stable_prob(likelihood, grasp, poses, labels)
                pyro.sample(f"s_{t}", dist.Bernoulli(probs=clamp_prob(stable_prob)), obs=None if readings is None else readings.stable)
            if readings is not None:  # an unobserved attempt is drawn given the observed ones only
                past.append((grasp, readings))
    return pose.as_tensor()


def _stable_prob(likelihood, grasp: Grasp, poses: torch.Tensor, labels) -> torch.Tensor:
    grasps = GraspSet.from_grasps([grasp])
    if labels is None:
        return likelihood.stable_prob(grasps, poses)[0]
    return likelihood.stable_prob(grasps, poses, labels)[0]


def _object_labels(prior, likelihood, sites: dict, num_particles: int) -> torch.Tensor | None:
    """The particles' object labels ``(N,)`` when the prior has an ``object`` site (its values index
    the likelihood's ``names``, an ``ObjectLikelihood``); ``None`` without one."""
    site = sites.get(OBJECT_SITE)
    if site is None or site["type"] != "sample":
        if isinstance(likelihood, ObjectLikelihood):
            raise ValueError(f"a likelihood over several objects {likelihood!r} needs a prior with an {OBJECT_SITE!r} site; prior {prior!r} has none")
        return None
    if not isinstance(likelihood, ObjectLikelihood):
        raise TypeError(f"prior {prior!r} has an {OBJECT_SITE!r} site: the models must be probgrasp.identity.ObjectModels of its objects "
                        f"(ObjectModels.load(prior.objects)), got {type(likelihood).__name__}")
    names = getattr(prior, "objects", None)
    if names is not None and tuple(names) != likelihood.names:
        raise ValueError(f"prior {prior!r} is over the objects {list(names)}, the models over {list(likelihood.names)}: load them with "
                         f"ObjectModels.load(prior.objects)")
    labels = torch.as_tensor(site["value"]).long().expand(num_particles)
    if (labels < 0).any() or (labels >= len(likelihood.names)).any():
        raise ValueError(f"the {OBJECT_SITE!r} site's values must index the {len(likelihood.names)} objects {list(likelihood.names)}, got "
                         f"{labels.unique().tolist()}")
    return labels


# -- traces ----------------------------------------------------------------------------------
def _is_attempt_site(name: str) -> bool:
    return _ATTEMPT_SITE.match(name) is not None


def _sample_sites(trace) -> dict:
    return {n: s for n, s in trace.nodes.items() if s["type"] == "sample" and not site_is_subsample(s)}


def _run(prior, likelihood, attempts, num_particles: int, values: dict | None = None):
    """One trace of ``grasp_model`` (conditioned on ``values`` if given), with its sites'
    shapes checked against the particle plate."""
    if not callable(prior):
        raise TypeError(f"a prior must be a callable with pyro.sample sites x, y, theta; got {type(prior).__name__}")
    fn = grasp_model if values is None else poutine.condition(grasp_model, data=values)
    plate = f"pyro.plate({PLATE!r}, {num_particles}, dim=-1)"
    try:
        trace = poutine.trace(fn).get_trace(prior, likelihood, attempts, num_particles)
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
    ``theta``, using a reserved site name (``z_<t>``, ``d_<t>``, ``s_<t>``), or whose sites do not have the
    plate's batch shape.
    """
    trace = _run(prior, None, (), 2)
    reserved = [n for n in _sample_sites(trace) if _is_attempt_site(n)]
    if reserved:
        raise ValueError(f"prior {prior!r} uses reserved site name(s) {', '.join(map(repr, reserved))} (z_<t>, d_<t>, s_<t> are the attempts' sites)")
    return _latent_names(trace)


def discrete_sites(prior) -> dict[str, torch.Tensor]:
    """The prior's latent sites other than the pose with a finite support (a mixture's
    ``component``, the object's identity ``object``), each with its support values ``(K,)``."""
    trace = _run(prior, None, (), 1)
    return {name: site["fn"].enumerate_support(expand=False).reshape(-1) for name, site in _sample_sites(trace).items()
            if name not in POSE_SITES and not site["is_observed"] and site["fn"].has_enumerate_support}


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


def _observed_log_prob(prior, likelihood, attempts, values: dict) -> tuple[object, int]:
    """Conditioned trace with log-probs of its observed sites computed; checks that ``values``
    covers exactly the prior's latent sites."""
    values, n = _check_values(values)
    trace = _run(prior, likelihood, attempts, n, values)
    sites = _sample_sites(trace)
    unknown = [k for k in values if k not in sites]
    if unknown:
        raise ValueError(f"values given for site(s) {', '.join(map(repr, unknown))} that prior {prior!r} does not have")
    missing = _latent_names(trace)
    if missing:
        raise ValueError(f"values lack the prior's latent site(s) {', '.join(map(repr, missing))}")
    trace.compute_log_prob(site_filter=lambda name, site: site["is_observed"])
    return trace, n


def _sum_observed(trace, n: int, attempts_only: bool = False) -> torch.Tensor:
    total = torch.zeros(n, dtype=torch.float64)
    for name, site in _sample_sites(trace).items():
        if site["is_observed"] and (not attempts_only or _is_attempt_site(name)):
            total = total + site["log_prob"]
    return total


def log_prior(prior, values: dict[str, torch.Tensor]) -> torch.Tensor:
    """``(N,)`` log prior density of the particles ``values`` (every latent site, ``(N, ...)``)."""
    trace, n = _observed_log_prob(prior, None, (), values)
    return _sum_observed(trace, n)


def log_joint(prior, likelihood, attempts: Sequence[Attempt], values: dict[str, torch.Tensor]) -> torch.Tensor:
    """``(N,)`` unnormalised log posterior from a trace of the model: ``log p(O) + log p(readings of
    every attempt | O)``, each attempt tempered by its rate. ``values``: every latent prior site,
    ``(N, ...)``. (The belief's moves compute the same without a trace: ``log_prior`` plus the
    likelihood's ``log_likelihood``.)"""
    trace, n = _observed_log_prob(prior, likelihood, attempts, values)
    return _sum_observed(trace, n)


def _conditioned_pose():
    """Placeholder prior for likelihoods: x, y, theta always conditioned (log-density 0)."""
    for name in POSE_SITES:
        pyro.sample(name, dist.ImproperUniform(constraints.real, (), ()))


def _conditioned_pose_and_object():
    """``_conditioned_pose`` with an ``object`` site too (always conditioned, log-density 0)."""
    pyro.sample(OBJECT_SITE, dist.ImproperUniform(constraints.nonnegative_integer, (), ()))
    _conditioned_pose()


def traced_log_likelihood(likelihood, attempts: Sequence[Attempt], poses: torch.Tensor, objects: torch.Tensor | None = None) -> torch.Tensor:
    """``(N,)``: the attempts' log-likelihood at the ``(N, 3)`` poses (of the objects ``objects (N,)``
    with an ``ObjectLikelihood``) from a trace of ``grasp_model``: the sum of its observed
    attempt sites, tempered as the model scales them. Equal to the likelihood's own
    ``log_likelihood`` (tested); slower, since every site is its own call."""
    poses = torch.as_tensor(poses, dtype=torch.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1 or not torch.isfinite(poses).all():
        raise ValueError(f"poses must be a finite (N, 3) tensor of (x, y, theta), got shape {tuple(poses.shape)}")
    values = {name: poses[:, i] for i, name in enumerate(POSE_SITES)}
    placeholder = _conditioned_pose
    if objects is not None:
        values[OBJECT_SITE], placeholder = torch.as_tensor(objects), _conditioned_pose_and_object
    trace, n = _observed_log_prob(placeholder, likelihood, list(attempts), values)
    return _sum_observed(trace, n, attempts_only=True)
