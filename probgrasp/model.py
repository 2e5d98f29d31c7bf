"""The Pyro generative model: a prior over the object pose, then one reading and one outcome
site per grasp attempt. Declared once (``grasp_model``); every log density below comes from a
trace of it.

::

    with pyro.plate("particles", N, dim=-1):
        prior()                                   # sites x, y, theta (+ extras, e.g. object), each (N,)
        O = Pose2D(x, y, wrap(theta))
        for t, (G_t, Z_t) in enumerate(attempts):
            pred = models.predict(G_t^-1 * O, grasp_type(G_t))       # batch (N,); with an object site,
                                                  # particle i's from its object's models
            d_t ~ ApproachDistribution(pred)      # (N,): where the guarded approach stopped
            z_t ~ ReadingDistribution(pred, d_t)  # (N, 13): 6 joint angles, 7 pads (per-finger mixture)
            s_t ~ Bernoulli(pred.stable_prob)     # (N,)
            # with a pose offset (SensorParams.offset_scale) pred is at Q shifted poses and each
            # site is the mixture over the shifts given the sites before it

The distributions, and the planners' batched density and sampler, are ``probgrasp.sensing``.

Log densities are evaluated by conditioning the model on latent values (``poutine.condition``),
tracing it once (vectorised over the particle plate) and summing the ``log_prob`` of every
*observed* site: conditioned latents, ``pyro.factor`` terms inside a prior, and the ``z_t``,
``d_t`` and ``s_t`` of attempts that have readings (an attempt with ``readings=None`` is unobserved and adds nothing).
"""

from __future__ import annotations

import re
import weakref
from typing import Callable, Protocol, Sequence

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.poutine.util import site_is_subsample
from torch.distributions import constraints

from probgrasp import sensing, stretch
from probgrasp.gp.prediction import NUM_JOINTS, NUM_PADS, READING_SIZE, OffsetPrediction, Prediction, Readings, SensorParams
from probgrasp.identity import OBJECT_SITE, ObjectModels, object_groups
from probgrasp.pose import Grasp, Pose2D, wrap_angle

POSE_SITES = ("x", "y", "theta")
PLATE = "particles"
PROB_EPS = sensing.PROB_EPS  # probabilities are clamped to [PROB_EPS, 1 - PROB_EPS]
_ATTEMPT_SITE = re.compile(r"[zds]_\d+$")

Attempt = tuple[Grasp, "Readings | None"]
# The heads the likelihood of an attempt needs (probgrasp.gp.models.HEADS, less epsilon).
LIKELIHOOD_HEADS = ("closed", "joints", "pads", "approach_free", "approach", "stable")


class GraspModels(Protocol):
    """What the model needs from the learned models (``probgrasp.gp``). Models with a pose
    offset (``SensorParams.offset_scale``) also have ``predict_shifted(r, grasp_type, heads)``,
    which the likelihood uses where it exists (``predict_for_likelihood``); models without it
    are scored at ``predict`` alone. Models whose likelihood is stretched about its peak
    (``SensorParams.stretch``) also have ``stretch(grasp_type) -> (3,) | (2, 3) | None``."""

    object_name: str

    def predict(self, r: torch.Tensor, grasp_type: str, heads: tuple[str, ...] = ...) -> Prediction:
        """``r``: ``(..., 3)`` float64 relative poses; the prediction of ``heads`` (names in
        ``probgrasp.gp.models.HEADS``) has batch shape ``r.shape[:-1]``."""
        ...


def grasp_type(grasp: Grasp) -> str:
    """The models' key for a grasp: ``"side"``, ``"top"``, or e.g. ``"side@0.50"`` with a spread."""
    return grasp.approach if grasp.spread == 0 else f"{grasp.approach}@{grasp.spread:.2f}"


# -- the sites' distributions -----------------------------------------------------------------
def reading_distribution(pred: Prediction, approach: torch.Tensor, validate_args=None) -> sensing.ReadingDistribution:
    """The ``z_t`` site's distribution for a prediction of batch shape ``B``, given the attempt's
    approach stop ``approach`` (the ``d_t`` site's value)."""
    return sensing.ReadingDistribution(pred, approach, validate_args=validate_args)


def approach_distribution(pred: Prediction, validate_args=None) -> sensing.ApproachDistribution:
    """The ``d_t`` site's distribution (where the guarded approach stopped) for batch ``B``."""
    return sensing.ApproachDistribution(pred, validate_args=validate_args)


stability_distribution = sensing.stability_distribution


# -- the model -------------------------------------------------------------------------------
def _check_readings(readings) -> Readings:
    if not isinstance(readings, Readings):
        raise TypeError(f"readings must be probgrasp.gp.prediction.Readings or None, got {type(readings).__name__}")
    j, p, d, s = (torch.as_tensor(v) for v in (readings.joint_angles, readings.pads, readings.approach, readings.stable))
    if j.shape[-1:] != (NUM_JOINTS,) or p.shape[-1:] != (NUM_PADS,):
        raise ValueError(f"readings need joint_angles (..., {NUM_JOINTS}) and pads (..., {NUM_PADS}), got {tuple(j.shape)} and {tuple(p.shape)}")
    if not (torch.isfinite(j).all() and torch.isfinite(p).all() and torch.isfinite(d).all() and torch.isfinite(s).all()):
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
    ``z_t``, ``d_t`` and ``s_t`` unobserved (sampled). ``models`` may be ``None`` when there are no attempts.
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
        groups = _object_groups(prior, models, sites, num_particles)
        if groups is None:
            preds = _predict_attempts(models, attempts, pose)
            for t, ((grasp, readings), pred) in enumerate(zip(attempts, preds)):
                # An attempt's readings count with the models' learning rate (probgrasp.gp.tempering).
                with poutine.scale(scale=attempt_rate(models, grasp_type(grasp), readings, pred.params)):
                    d = pyro.sample(f"d_{t}", approach_distribution(pred), obs=None if readings is None else readings.approach)
                    readings_dist = reading_distribution(pred, d)
                    z = pyro.sample(f"z_{t}", readings_dist, obs=None if readings is None else readings.vector())
                    pyro.sample(f"s_{t}", stability_distribution(pred, _shift_posterior(readings_dist, z)),
                                obs=None if readings is None else readings.stable)
        else:  # each particle's sites from its own object's models
            index = [ix for _, ix in groups]
            per_object = [_predict_attempts(models.of(k), attempts, pose[ix]) for k, ix in groups]
            batch = torch.Size([num_particles])
            for t, (grasp, readings) in enumerate(attempts):
                preds = [p[t] for p in per_object]
                # One learning rate for all objects: their likelihoods are compared (so no far
                # rate, SensorParams.temperature_far, which one object's models may have alone).
                with poutine.scale(scale=models.learning_rate(grasp_type(grasp))):
                    d = pyro.sample(f"d_{t}", ObjectSwitch(index, [approach_distribution(p) for p in preds], batch),
                                    obs=None if readings is None else readings.approach)
                    d_all = torch.as_tensor(d).expand(batch)
                    parts = [reading_distribution(p, d_all[ix]) for p, ix in zip(preds, index)]
                    z = pyro.sample(f"z_{t}", ObjectSwitch(index, parts, batch), obs=None if readings is None else readings.vector())
                    z_all = torch.as_tensor(z).expand(batch + (READING_SIZE,))
                    pyro.sample(f"s_{t}", ObjectSwitch(index, [stability_distribution(p, _shift_posterior(part, z_all[ix]))
                                                             for p, part, ix in zip(preds, parts, index)], batch),
                                obs=None if readings is None else readings.stable)
    return pose.as_tensor()


class ObjectSwitch(dist.TorchDistribution):
    """A site whose particles follow different distributions: particle ``i`` in ``index[k]``
    follows ``parts[k]`` (batch ``(N_k,)``); batch shape ``batch_shape = (N,)``, the parts' event
    shape. ``log_prob`` and ``sample`` scatter the parts' results (one call per part)."""

    arg_constraints: dict = {}

    def __init__(self, index: list[torch.Tensor], parts: list, batch_shape: torch.Size, validate_args=None):
        self.index, self.parts = index, parts
        super().__init__(torch.Size(batch_shape), parts[0].event_shape, validate_args=False)

    @property
    def support(self):
        return self.parts[0].support

    def _scatter(self, values: list[torch.Tensor], lead: torch.Size, tail: torch.Size) -> torch.Tensor:
        out = values[0].new_empty(lead + self.batch_shape + tail)
        for ix, v in zip(self.index, values):
            out.index_copy_(len(lead), ix, v)
        return out

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = torch.as_tensor(value)
        event = len(self.event_shape)
        value = value.expand(torch.broadcast_shapes(value.shape, self.batch_shape + self.event_shape))
        dim = value.ndim - event - 1
        lps = [part.log_prob(value.index_select(dim, ix)) for ix, part in zip(self.index, self.parts)]
        return self._scatter([lp.to(torch.float64) for lp in lps], value.shape[:dim], torch.Size())

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        sample_shape = torch.Size(sample_shape)
        return self._scatter([part.sample(sample_shape) for part in self.parts], sample_shape, self.event_shape)


def _object_groups(prior, models, sites: dict, num_particles: int) -> list[tuple[int, torch.Tensor]] | None:
    """``(k, index (N_k,))`` of the particles of each object when the prior has an ``object``
    site (its values index ``models.names``, an ``ObjectModels``); ``None`` without one."""
    site = sites.get(OBJECT_SITE)
    if site is None or site["type"] != "sample":
        if isinstance(models, ObjectModels):
            raise ValueError(f"ObjectModels {models!r} need a prior with an {OBJECT_SITE!r} site; prior {prior!r} has none")
        return None
    if not isinstance(models, ObjectModels):
        raise TypeError(f"prior {prior!r} has an {OBJECT_SITE!r} site: the models must be probgrasp.identity.ObjectModels of its objects "
                        f"(ObjectModels.load(prior.objects)), got {type(models).__name__}")
    names = getattr(prior, "objects", None)
    if names is not None and tuple(names) != models.names:
        raise ValueError(f"prior {prior!r} is over the objects {list(names)}, the models over {list(models.names)}: load them with "
                         f"ObjectModels.load(prior.objects)")
    labels = torch.as_tensor(site["value"]).long().expand(num_particles)
    if (labels < 0).any() or (labels >= len(models)).any():
        raise ValueError(f"the {OBJECT_SITE!r} site's values must index the {len(models)} objects {list(models.names)}, got "
                         f"{labels.unique().tolist()}")
    return object_groups(labels, len(models))


def _shift_posterior(readings_dist: sensing.ReadingDistribution, z: torch.Tensor) -> torch.Tensor | None:
    """The pose offset's shifts given an attempt's ``d`` and ``z`` (``None`` without an offset)."""
    return readings_dist.shift_log_posterior(z) if isinstance(readings_dist.pred, OffsetPrediction) else None


def predict_for_likelihood(models: GraspModels, r: torch.Tensor, kind: str, heads: tuple[str, ...]) -> Prediction | OffsetPrediction:
    """The ``heads`` at relative poses ``r (*B, 3)`` as an attempt's likelihood needs them: with
    the type's pose offset where the models have one (their ``predict_shifted``: an
    ``OffsetPrediction``), else ``models.predict``."""
    return getattr(models, "predict_shifted", models.predict)(r, kind, heads=heads)


def _predict_attempts(models: GraspModels, attempts: list[Attempt], pose: Pose2D) -> list[Prediction | OffsetPrediction]:
    """The likelihood heads at ``r_t = G_t^-1 * O`` for every attempt, ``(N,)`` each: one batched
    ``(T_type, N)`` call per grasp type rather than one per attempt (the MCMC target calls this
    for every move). A type with a ``stretch`` reads an attempt that touched at the stretched
    poses (``probgrasp.stretch``)."""
    groups: dict[str, list[int]] = {}
    for t, (grasp, _) in enumerate(attempts):
        groups.setdefault(grasp_type(grasp), []).append(t)
    preds: list = [None] * len(attempts)
    for kind, ts in groups.items():
        r = torch.stack([likelihood_poses(models, kind, attempts[t], pose) for t in ts])  # (T_type, N, 3)
        batch = predict_for_likelihood(models, r, kind, LIKELIHOOD_HEADS)
        for i, t in enumerate(ts):
            preds[t] = batch.map(lambda v, i=i: v[i])
    return preds


# models -> {(kind, readings bytes): peak (3,)}. The peak is the loaded models' (GPs and offset);
# changing either in place after a stretched likelihood was read needs forget_peaks(models).
_PEAKS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def forget_peaks(models: GraspModels) -> None:
    """Drop the likelihood peaks found for ``models`` (the next stretched read searches again)."""
    _PEAKS.pop(models, None)


def likelihood_poses(models: GraspModels, kind: str, attempt: Attempt, pose: Pose2D) -> torch.Tensor:
    """``(N, 3)``: the relative poses at which ``attempt``'s likelihood is read, ``G^-1 * O``, or
    with the type's ``stretch`` (of the attempt's outcome: ``stretch.for_outcome``) and readings
    that touched, those stretched about the peak of the readings' likelihood (found once per
    models and readings: ``stretch.find_peak``)."""
    grasp, readings = attempt
    r = grasp.relative(pose).as_tensor()
    factor = getattr(models, "stretch", lambda kind: None)(kind)
    if factor is None or readings is None or not bool(readings.pads.any()):
        return r
    return stretch.stretch_about(r, readings_peak(models, kind, readings), stretch.for_outcome(factor, bool(readings.stable)), models.symmetry)


def readings_peak(models: GraspModels, kind: str, readings: Readings) -> torch.Tensor:
    """``(3,)``: the relative pose at which ``readings``' untempered, unstretched likelihood under
    ``kind``'s models peaks (``stretch.find_peak``), found once per models and readings."""
    cache = _PEAKS.setdefault(models, {})
    key = (kind, torch.cat([readings.joint_angles, readings.pads, readings.approach[None], readings.stable[None]]).numpy().tobytes())
    if key not in cache:
        cache[key] = stretch.find_peak(lambda q: sensing.log_prob(predict_for_likelihood(models, q, kind, LIKELIHOOD_HEADS), readings),
                                       models.symmetry)
    return cache[key]


def attempt_rate(models: GraspModels, kind: str, readings: Readings | None, params: SensorParams):
    """The learning rate an observed attempt's readings count with: the type's
    (``sensing.learning_rate``), or ``params.temperature_far`` for readings that touched and
    whose likelihood peaks at least ``params.temperature_knee`` from the hand's centre
    (``readings_peak``; a function of the readings alone, so every move scores the same target);
    a ``(2,)`` far rate is read at the attempt's outcome (``STRETCH_OUTCOMES``: the shake test
    failed, it held). Unobserved attempts (``readings`` None) and misses keep the type's rate."""
    if params.temperature_far is None or readings is None or not bool(readings.pads.any()):
        return sensing.learning_rate(params)
    if float(readings_peak(models, kind, readings)[:2].norm()) < float(params.temperature_knee):
        return sensing.learning_rate(params)
    return stretch.for_outcome(params.temperature_far, bool(readings.stable), attempt_dims=0)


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
    ``theta``, using a reserved site name (``z_<t>``, ``d_<t>``, ``s_<t>``), or whose sites do not have the
    plate's batch shape.
    """
    trace = _run(prior, None, (), 2)
    reserved = [n for n in _sample_sites(trace) if _is_attempt_site(n)]
    if reserved:
        raise ValueError(f"prior {prior!r} uses reserved site name(s) {', '.join(map(repr, reserved))} (z_<t>, d_<t>, s_<t> are the attempts' sites)")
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
    """``(N,)`` unnormalised log posterior: ``log p(O) + sum_t log p(z_t, d_t, s_t | O)`` over the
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


def _conditioned_pose_and_object():
    """``_conditioned_pose`` with an ``object`` site too (always conditioned, log-density 0)."""
    pyro.sample(OBJECT_SITE, dist.ImproperUniform(constraints.nonnegative_integer, (), ()))
    _conditioned_pose()


SITE_PARTS = {"readings": "z", "approach": "d", "stable": "s"}  # an attempt's observed sites: joints and pads, the approach stop, the shake


def attempt_log_likelihoods(models: GraspModels, attempts: Sequence[Attempt], poses: torch.Tensor,
                            objects: torch.Tensor | None = None) -> torch.Tensor:
    """``(T, N)``: row ``t`` is ``log p(z_t, d_t, s_t | O_i)`` for the ``(N, 3)`` poses (0 for an
    attempt without readings). One trace for all attempts. ``objects (N,)``: each particle's
    object label (``models`` an ``ObjectModels``), or ``None`` for one object's models."""
    return sum(site_log_likelihoods(models, attempts, poses, objects).values())


def site_log_likelihoods(models: GraspModels, attempts: Sequence[Attempt], poses: torch.Tensor,
                         objects: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """``attempt_log_likelihoods`` by site: ``{part: (T, N)}`` for the parts of ``SITE_PARTS``
    (each tempered as in the model; they sum to the attempt's log-likelihood)."""
    poses = _check_poses(poses)
    values = {name: poses[:, i] for i, name in enumerate(POSE_SITES)}
    attempts = list(attempts)
    placeholder = _conditioned_pose
    if objects is not None:
        objects = torch.as_tensor(objects)
        if objects.shape != (len(poses),):
            raise ValueError(f"objects must be ({len(poses)},) labels, one per pose, got shape {tuple(objects.shape)}")
        values[OBJECT_SITE], placeholder = objects, _conditioned_pose_and_object
    trace, n = _observed_log_prob(placeholder, models, attempts, values)
    zero = torch.zeros(n, dtype=torch.float64)
    out = {}
    for part, site in SITE_PARTS.items():
        rows = [trace.nodes[f"{site}_{t}"]["log_prob"] if trace.nodes[f"z_{t}"]["is_observed"] else zero for t in range(len(attempts))]
        out[part] = torch.stack(rows) if rows else torch.zeros(0, n, dtype=torch.float64)
    return out


def log_likelihood(models: GraspModels, grasp: Grasp, readings: Readings, poses: torch.Tensor,
                   objects: torch.Tensor | None = None) -> torch.Tensor:
    """``(N,)`` ``log p(z, d, s | O_i)`` of one attempt's ``readings`` for the ``(N, 3)`` poses
    (of the objects ``objects (N,)`` with ``ObjectModels``), from a trace of ``grasp_model``. NaN
    or wrongly shaped readings raise ``ValueError``."""
    if readings is None:
        raise ValueError("log_likelihood needs readings (got None)")
    return attempt_log_likelihoods(models, [(grasp, readings)], poses, objects)[0]
