"""The likelihood of the object's pose given the grasp attempts made on it.

One object, ``GraspLikelihood``, scores and simulates readings for everything that needs them:
the Pyro model's sites (``probgrasp.model``), the belief's reweighting and MCMC moves, and every
planner's simulated updates (``next_attempt``). Its parts:

**One attempt.** At the relative pose ``r_t = G_t^-1 O`` an attempt's readings split in two.
The *discrete* ones are independent given ``r_t``, each from its GP classifier: whether each
finger closed to its limit touching nothing (its joints then Normal at the limit, its pads
silent) or was stopped (its pads each touch with their probability), whether the object stopped
the approach (else the shortfall is the free approach's Normal), the palm pad, and the shake
test's outcome. Which regime a finger or the approach was in is read off the readings
(``SensorParams.approach_stopped``, ``observed_stopped``), as the training data were labelled.
The *continuous* ones are the joints of the stopped fingers and the shortfall of a stopped
approach: each standardised residual ``e = (y - mu(r)) / s(r)`` is warped to a normal deviate
``z = g(e)`` (``probgrasp.gp.warping``: heavy tails, closed form). Where fingers 1 and 2 are
tied, finger 2 is finger 1's copy plus noise and adds no evidence.

**Errors shared across readings and attempts.** The ``z`` of all attempts of one grasp type are
jointly Gaussian, with covariance (rows and columns indexed by attempt ``s, t`` and reading
``c, c'``, in ``NUM_CONTINUOUS`` order)

    Sigma = C kron R,        R[s, t] = share * k(r_s, r_t) + (1 - share) [s = t],

* ``C``: the readings' correlation within an attempt (``SensorParams.reading_corr``): an
  attempt's readings err together;
* ``R``: a fraction ``share`` of each reading's error is a smooth function of the relative pose,
  the emulator's discrepancy (Kennedy and O'Hagan 2001), with a squared-exponential kernel ``k``
  of ``lengthscale`` (x, y in metres, theta in radians, modulo the object's symmetry), so
  attempts at nearby relative poses repeat each other's errors instead of counting as
  independent evidence (a grasp repeated at the same relative pose adds almost nothing).

``Sigma`` has a unit diagonal and is positive semi-definite (a Kronecker product of correlation
matrices). Attempts of different grasp types are independent. (The sparse GPs' own function
uncertainty, shared by attempts the same way, was measured as a term of its own and left out:
on 1,600 held-out episodes its log score was no better; it stays in each reading's variance.) An attempt's log-likelihood given the ones before it is its discrete terms,
its readings' log-Jacobian ``sum log g'(e) - log s`` and its rows of the Gaussian's sequential
factorisation; summed over attempts, that is the joint. ``share`` and ``lengthscale`` (and one
learning rate per grasp type, if any) are the ``Calibration`` record beside the checkpoint,
fitted by the recipe on simulated episodes; without one, ``share = 0`` and the rate is 1.

Shapes: ``N`` particles, ``T`` attempts, ``G`` candidate grasps, ``K`` simulated readings.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

from probgrasp.gp import warping
from probgrasp.gp.prediction import CLOSED_MARGIN, NUM_CONTINUOUS, NUM_FINGERS, NUM_JOINTS, NUM_PADS, Prediction, Readings, SensorParams
from probgrasp.io import atomic_write
from probgrasp.pose import Grasp, Pose2D, wrap_angle

PROB_EPS = 1e-6  # probabilities are clamped to [PROB_EPS, 1 - PROB_EPS]
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
# The heads an attempt's likelihood needs (probgrasp.gp.models.HEADS, less epsilon).
LIKELIHOOD_HEADS = ("closed", "joints", "pads", "approach_free", "approach", "stable")
SENSOR_HEADS = ("closed", "joints", "pads", "approach_free", "approach")
TIED_CHANNELS = (3, 4)  # finger 2's joints in NUM_CONTINUOUS order


# -- the calibration record -----------------------------------------------------------------
@dataclass(frozen=True)
class TypeCalibration:
    """What the recipe fits for one grasp type on simulated episodes: the ``share`` of the
    readings' non-function error that attempts at nearby relative poses repeat, its kernel's
    ``lengthscale`` ``(x m, y m, theta rad)``, and the learning rate ``rate`` (1: the likelihood
    as it is) with its 95% interval."""

    share: float = 0.0
    lengthscale: tuple[float, float, float] = (0.01, 0.01, 0.2)
    rate: float = 1.0
    rate_interval: tuple[float, float] | None = None

    def __post_init__(self):
        if not (isinstance(self.share, (int, float)) and 0.0 <= self.share < 1.0):
            raise ValueError(f"TypeCalibration.share must be in [0, 1), got {self.share!r}")
        if len(self.lengthscale) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in self.lengthscale):
            raise ValueError(f"TypeCalibration.lengthscale must be 3 positive numbers (x m, y m, theta rad), got {self.lengthscale!r}")
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"TypeCalibration.rate must be a positive number, got {self.rate!r}")
        object.__setattr__(self, "lengthscale", tuple(float(v) for v in self.lengthscale))
        if self.rate_interval is not None:
            object.__setattr__(self, "rate_interval", tuple(float(v) for v in self.rate_interval))


CALIBRATION_KIND = "probgrasp-likelihood-calibration"
CALIBRATION_VERSION = 1
CALIBRATION_FILE = "likelihood.json"


@dataclass(frozen=True)
class Calibration:
    """The typed, versioned record beside a checkpoint (``<object>/likelihood.json``) that says
    how the likelihood reads the models: a ``TypeCalibration`` per grasp type, the sha256 of the
    checkpoint it was fitted for and of the recipe that produced it, and what it was fitted on
    (``fit``: seeds, episodes, scores)."""

    types: dict[str, TypeCalibration]
    checkpoint_sha256: str | None = None
    recipe_sha256: str | None = None
    fit: dict = field(default_factory=dict)

    @classmethod
    def default(cls, grasp_types=()) -> "Calibration":
        """No shared error, rate 1, for every type (a checkpoint without a record; with no
        ``grasp_types``, for whatever type is asked)."""
        return cls({t: TypeCalibration() for t in grasp_types})

    def of(self, grasp_type: str) -> TypeCalibration:
        if not self.types:
            return TypeCalibration()
        try:
            return self.types[grasp_type]
        except KeyError:
            raise ValueError(f"the likelihood calibration has no grasp type {grasp_type!r}; it has {', '.join(self.types)}") from None

    def to_dict(self) -> dict:
        return {"kind": CALIBRATION_KIND, "format_version": CALIBRATION_VERSION, "checkpoint_sha256": self.checkpoint_sha256,
                "recipe_sha256": self.recipe_sha256, "fit": self.fit,
                "types": {t: {"share": c.share, "lengthscale": list(c.lengthscale), "rate": c.rate,
                              "rate_interval": None if c.rate_interval is None else list(c.rate_interval)} for t, c in self.types.items()}}

    def save(self, path) -> Path:
        return atomic_write(path, json.dumps(self.to_dict(), indent=2))

    @classmethod
    def from_dict(cls, data: dict, source: str = "the calibration record") -> "Calibration":
        if not isinstance(data, dict) or data.get("kind") != CALIBRATION_KIND:
            raise ValueError(f"{source} is not a likelihood calibration record (kind {CALIBRATION_KIND!r})")
        if data.get("format_version") != CALIBRATION_VERSION:
            raise ValueError(f"{source} has format version {data.get('format_version')!r}, this probgrasp reads {CALIBRATION_VERSION}")
        types = data.get("types")
        if not isinstance(types, dict) or not types:
            raise ValueError(f"{source} has no grasp types")
        try:
            parsed = {t: TypeCalibration(share=c["share"], lengthscale=tuple(c["lengthscale"]), rate=c["rate"],
                                         rate_interval=None if c.get("rate_interval") is None else tuple(c["rate_interval"]))
                      for t, c in types.items()}
        except (KeyError, TypeError) as e:
            raise ValueError(f"{source}: a grasp type's entry must have share, lengthscale and rate ({e})") from None
        return cls(parsed, data.get("checkpoint_sha256"), data.get("recipe_sha256"), data.get("fit") or {})

    @classmethod
    def load(cls, path) -> "Calibration":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"cannot read the likelihood calibration {path}: {e}") from None
        return cls.from_dict(data, str(path))


# -- one attempt ------------------------------------------------------------------------------
def clamp_prob(p: torch.Tensor) -> torch.Tensor:
    return p.clamp(PROB_EPS, 1.0 - PROB_EPS)


def bernoulli_log_prob(y: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``log P(y)`` for 0./1. ``y`` and probability ``p`` (clamped)."""
    p = clamp_prob(p)
    return torch.where(y == 1, torch.log(p), torch.log1p(-p))


def _normal_lp(x, mean, scale):
    e = (x - mean) / scale
    return -0.5 * e * e - torch.log(scale) - _HALF_LOG_2PI


def observed_stopped(joints: torch.Tensor, params: SensorParams) -> torch.Tensor:
    """``(..., 3)`` booleans: finger ``f``'s proximal joint reads more than ``CLOSED_MARGIN``
    short of the closed finger's mean (it was stopped): the training data's rule
    (``probgrasp.gp.models.closed_fingers``), with the closed mean standing for the limit."""
    return joints[..., 0::2] < params.closed_mean[0::2] - CLOSED_MARGIN


def present_readings(readings: Readings, params: SensorParams) -> torch.Tensor:
    """``(*R, 7)`` booleans, ``NUM_CONTINUOUS`` order: which continuous readings are in their
    continuous regime (the approach if the object stopped it, the joints of stopped fingers;
    never finger 2's where fingers 1 and 2 are tied)."""
    stopped = observed_stopped(readings.joint_angles, params).repeat_interleave(2, dim=-1)
    present = torch.cat([params.approach_stopped(readings.approach)[..., None], stopped], dim=-1)
    if params.tied:
        present[..., list(TIED_CHANNELS)] = False
    return present


def unused_outputs(params: SensorParams, readings: Readings | None = None) -> frozenset:
    """The ``(head, output)`` pairs of the models that cannot change an attempt's likelihood, so
    are not predicted: a tied finger 2's (its readings are finger 1's copy), and with the
    ``readings`` of a type's attempts ``(T, ...)``, the joints and pads of a finger closed in every
    one and the approach stop's where the object stopped the approach in none."""
    skip = set()
    if params.tied:
        skip |= {("closed", 1), ("joints", 2), ("joints", 3), ("pads", 3), ("pads", 4)}
    if readings is not None:
        stopped = observed_stopped(readings.joint_angles, params).reshape(-1, NUM_FINGERS).any(0)
        for f in range(NUM_FINGERS):
            if not stopped[f]:
                skip |= {("joints", 2 * f), ("joints", 2 * f + 1), ("pads", 1 + 2 * f), ("pads", 2 + 2 * f)}
        if not bool(params.approach_stopped(readings.approach).any()):
            skip.add(("approach", 0))
    return frozenset(skip)


def _params_of(models, kind: str) -> SensorParams | None:
    types = getattr(models, "types", None)
    return None if types is None or kind not in types else types[kind].params


@dataclass
class AttemptTerms:
    """What one attempt's readings (batch ``R``) contribute at predictions of batch ``B``, broadcast
    to ``S``: ``discrete (*S,)`` the discrete readings' log-probability (the closed fingers' and
    free approach's readings and the tie included), ``jacobian (*S,)`` the continuous readings'
    ``sum log g'(e) - log s``, ``z (*S, 7)`` their warped residuals (0 where absent) and
    ``present (*R, 7)`` which are present."""

    discrete: torch.Tensor
    jacobian: torch.Tensor
    z: torch.Tensor
    present: torch.Tensor
    reading_corr: torch.Tensor  # the readings' correlation within an attempt (SensorParams.reading_corr)


def attempt_terms(pred: Prediction, readings: Readings, include_stable: bool = True) -> AttemptTerms:
    """``AttemptTerms`` of ``readings (*R)`` under ``pred (*B)`` (the sensor heads, and the shake head
    if ``include_stable``)."""
    par = pred.params
    joints, pads, shortfall = readings.joint_angles, readings.pads, readings.approach
    q1, q2 = joints[..., 0::2], joints[..., 1::2]
    finger_pads = pads[..., 1:].unflatten(-1, (NUM_FINGERS, 2))  # (*R, 3, 2)
    log_none = math.log1p(-PROB_EPS)
    silent = (math.log(PROB_EPS) - log_none) * finger_pads.sum(-1) + 2 * log_none  # a closed finger's pads: none touch
    c = clamp_prob(pred.closed_prob)
    closed = torch.log(c) + silent + _normal_lp(q1, par.closed_mean[0::2], par.closed_scale[0::2]) \
        + _normal_lp(q2, par.closed_mean[1::2], par.closed_scale[1::2])
    pad_p = clamp_prob(pred.pad_prob[..., 1:].unflatten(-1, (NUM_FINGERS, 2)))
    stopped_pads = torch.where(finger_pads == 1, torch.log(pad_p), torch.log1p(-pad_p)).sum(-1)
    stopped = observed_stopped(joints, par)
    per_finger = torch.where(stopped, torch.log1p(-c) + stopped_pads, closed)  # (*S, 3)
    if par.tied:
        tie = (_normal_lp(joints[..., 2:4], joints[..., 0:2], par.tie_scale).sum(-1)
               + torch.where(pads[..., 3:5] == pads[..., 1:3], log_none, math.log(PROB_EPS)).sum(-1))
        per_finger = torch.cat([per_finger[..., :1], tie.expand(per_finger.shape[:-1])[..., None], per_finger[..., 2:]], dim=-1)
    a = clamp_prob(pred.approach_free_prob)
    approach_stopped = par.approach_stopped(shortfall)
    approach = torch.where(approach_stopped, torch.log1p(-a), torch.log(a) + _normal_lp(shortfall, par.free_mean, par.free_scale))
    discrete = per_finger.sum(-1) + bernoulli_log_prob(pads[..., 0], pred.pad_prob[..., 0]) + approach
    if include_stable:
        discrete = discrete + bernoulli_log_prob(readings.stable, pred.stable_prob)
    e = torch.cat([((shortfall - pred.approach_mean) / pred.approach_scale)[..., None], (joints - pred.joint_mean) / pred.joint_scale], dim=-1)
    log_scale = torch.cat([torch.log(pred.approach_scale)[..., None], torch.log(pred.joint_scale)], dim=-1)
    present = present_readings(readings, par)
    df = par.continuous_df.to(e.dtype)
    z = torch.where(present, warping.warp(e, df), 0.0)
    jacobian = torch.where(present, warping.log_slope(e, df) - log_scale, 0.0).sum(-1)
    return AttemptTerms(discrete, jacobian, z, present, par.reading_corr)


def attempt_log_prob(pred: Prediction, readings: Readings, include_stable: bool = True) -> torch.Tensor:
    """``(*S,)``: the log density of one attempt's readings taken alone (no attempt before it)
    under ``pred``, broadcast against ``readings``: its discrete terms, Jacobian and the Gaussian
    of its warped residuals with the readings' correlation ``C`` (the held-out NLPD's density)."""
    terms = attempt_terms(pred, readings, include_stable)
    C = pred.params.reading_corr.to(terms.z.dtype)
    return terms.discrete + terms.jacobian + masked_gaussian_terms(terms.z, C, terms.present).sum(-1)


# -- errors shared across attempts -------------------------------------------------------------
def pose_kernel(r1: torch.Tensor, r2: torch.Tensor, lengthscale: tuple[float, float, float], symmetry: int) -> torch.Tensor:
    """``(...)``: the squared-exponential kernel between relative poses ``r1, r2 (..., 3)``, the
    heading difference taken modulo the object's symmetry (``k`` turns of ``2 pi / k`` map it onto
    itself; none for ``k = 0``, a body of revolution)."""
    d = r1 - r2
    q = (d[..., 0] / lengthscale[0]) ** 2 + (d[..., 1] / lengthscale[1]) ** 2
    if symmetry >= 1:
        q = q + (wrap_angle(symmetry * d[..., 2]) / symmetry / lengthscale[2]) ** 2
    return torch.exp(-0.5 * q)


def joint_covariance(kernel: torch.Tensor, reading_corr: torch.Tensor, share: float) -> torch.Tensor:
    """``(*N, 7T, 7T)``: ``Sigma = C kron R`` of the module docstring for ``T`` attempts of one type,
    rows ordered attempt by attempt, from the pose kernel between the attempts ``kernel (*N, T, T)``,
    ``reading_corr (7, 7)`` and the shared fraction ``share``."""
    T = kernel.shape[-1]
    R = share * kernel + (1.0 - share) * torch.eye(T, dtype=kernel.dtype)  # (*N, T, T)
    sigma = R[..., :, None, :, None] * reading_corr.to(kernel.dtype)[:, None, :]  # (*N, T, 7, T, 7)
    return sigma.reshape(sigma.shape[:-4] + (T * NUM_CONTINUOUS, T * NUM_CONTINUOUS))


def masked_gaussian_terms(z: torch.Tensor, sigma: torch.Tensor, present: torch.Tensor, mean: torch.Tensor | None = None) -> torch.Tensor:
    """``(..., n)``: the terms of ``log N(z; mean, sigma)`` restricted to the ``present`` entries,
    in the sequential factorisation of the entries' order (entry ``i``'s term is
    ``log p(z_i | z_j, j < i present)``; absent entries 0). ``z (..., n)``, ``sigma (..., n, n)``,
    ``present (..., n)`` booleans, broadcast; ``mean`` 0 if ``None``."""
    both = present[..., :, None] & present[..., None, :]
    eye = torch.eye(sigma.shape[-1], dtype=sigma.dtype)
    masked = torch.where(both, sigma, eye)
    x = z if mean is None else z - mean
    x = torch.where(present, x, 0.0)
    L, info = torch.linalg.cholesky_ex(masked)
    if bool((info > 0).any()):  # rounding made a nearly singular Sigma indefinite: a little jitter
        L = torch.linalg.cholesky(masked + 1e-4 * eye)
    w = torch.linalg.solve_triangular(L, x[..., None], upper=False)[..., 0]
    terms = -0.5 * w * w - torch.log(torch.diagonal(L, dim1=-2, dim2=-1)) - _HALF_LOG_2PI
    return torch.where(present, terms, 0.0)


def kronecker_gaussian_terms(z: torch.Tensor, R: torch.Tensor, C: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """``masked_gaussian_terms`` of ``z (*N, T, 7)`` under ``Sigma = R kron C`` (attempt-major), when
    every attempt has the same ``present (7,)`` readings: then ``Sigma_PP = R kron C_PP`` and its
    Cholesky factor ``L_R kron L_C``, so one ``T x T`` factor per particle and one ``7 x 7`` serve
    (``w = L_R^-1 Z L_C^-T``). Returns ``(*N, T, 7)``, 0 at absent readings."""
    keep = present.nonzero().reshape(-1)
    out = torch.zeros_like(z)
    if len(keep) == 0:
        return out
    L_C = torch.linalg.cholesky(C.to(z.dtype)[keep][:, keep])
    L_R, info = torch.linalg.cholesky_ex(R)
    if bool((info > 0).any()):
        L_R = torch.linalg.cholesky(R + 1e-6 * torch.eye(R.shape[-1], dtype=R.dtype))
    Z = z[..., keep]  # (*N, T, P)
    W = torch.linalg.solve_triangular(L_R, torch.linalg.solve_triangular(L_C, Z.mT, upper=False).mT, upper=False)
    log_diag = torch.log(torch.diagonal(L_R, dim1=-2, dim2=-1))[..., :, None] + torch.log(torch.diagonal(L_C))
    out[..., keep] = -0.5 * W * W - log_diag - _HALF_LOG_2PI
    return out


def grouped_gaussian_log_prob(x: torch.Tensor, cov: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """``(G, K, N)``: ``log N(x_P; 0, cov_PP)`` over the present entries ``P`` of ``x (G, K, N, 7)``, with
    ``present (G, K, 7)`` the same for every particle and ``cov`` either ``(7, 7)`` for every grasp
    and particle or ``(G, N, 7, 7)``. A Cholesky factor per distinct pattern of present readings
    (per grasp, when ``cov`` varies), not per reading: the planners score thousands of simulated
    readings that share a handful of patterns."""
    n = x.shape[-1]
    codes = (present.long() << torch.arange(n)).sum(-1)  # (G, K)
    eye = torch.eye(n, dtype=x.dtype)
    if cov.ndim == 2:
        unique, inverse = torch.unique(codes, return_inverse=True)
        masks = ((unique[:, None] >> torch.arange(n)) & 1).bool()  # (U, 7)
        masked = torch.where(masks[:, :, None] & masks[:, None, :], cov.to(x.dtype), eye)  # (U, 7, 7)
        L = torch.linalg.cholesky(masked)
        inv = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (U,)
        w = torch.einsum("gkij,gknj->gkni", inv[inverse], x)
        half_logdet = logdet[inverse][..., None]  # (G, K, 1)
    else:
        G = x.shape[0]
        keys = torch.arange(G)[:, None] * (1 << n) + codes
        unique, inverse = torch.unique(keys, return_inverse=True)
        grasp, code = unique // (1 << n), unique % (1 << n)
        masks = ((code[:, None] >> torch.arange(n)) & 1).bool()  # (U, 7)
        both = (masks[:, :, None] & masks[:, None, :])[:, None]  # (U, 1, 7, 7)
        masked = torch.where(both, cov[grasp].to(x.dtype), eye)  # (U, N, 7, 7)
        L, info = torch.linalg.cholesky_ex(masked)
        if bool((info > 0).any()):
            L = torch.linalg.cholesky(masked + 1e-4 * eye)
        inv = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (U, N)
        w = torch.einsum("gknij,gknj->gkni", inv[inverse], x)
        half_logdet = logdet[inverse]  # (G, K, N)
    count = present.sum(-1).to(x.dtype)[..., None]  # (G, K, 1)
    return -0.5 * (w * w).sum(-1) - half_logdet - count * _HALF_LOG_2PI


# -- the likelihood object ----------------------------------------------------------------------
def grasp_type(grasp: Grasp) -> str:
    """The models' key for a grasp: ``"side"``, ``"top"``, or e.g. ``"side@0.50"`` with a spread."""
    return grasp.approach if grasp.spread == 0 else f"{grasp.approach}@{grasp.spread:.2f}"


class GraspLikelihood:
    """The likelihood of one object's learned models (``LearnedGraspModels``) read with their
    ``Calibration`` (``Calibration.default`` without one).

    >>> lik = GraspLikelihood(load_models("box"), calibration)                     # doctest: +SKIP
    >>> lik.log_likelihood([(grasp, readings)], poses).shape                         # doctest: +SKIP
    torch.Size([1000])
    """

    def __init__(self, models, calibration: Calibration | None = None):
        self.models = models
        self.calibration = calibration if calibration is not None else Calibration.default(getattr(models, "grasp_types", ()))
        missing = [t for t in getattr(models, "grasp_types", ()) if self.calibration.types and t not in self.calibration.types]
        if missing:
            raise ValueError(f"the likelihood calibration of the {models.object_name} lacks grasp type(s) {missing}")

    @property
    def object_name(self) -> str:
        return self.models.object_name

    @property
    def grasp_types(self) -> tuple[str, ...]:
        return tuple(getattr(self.models, "grasp_types", ("side", "top")))

    @property
    def symmetry(self) -> int:
        return int(getattr(self.models, "symmetry", 1))

    def rate(self, kind: str) -> float:
        """The learning rate an update counts ``kind``'s readings with."""
        return self.calibration.of(kind).rate

    def _groups(self, attempts: list) -> dict[str, list[int]]:
        groups: dict[str, list[int]] = {}
        for t, (grasp, _) in enumerate(attempts):
            groups.setdefault(grasp_type(grasp), []).append(t)
        return groups

    def _type_terms(self, kind: str, attempts: list, poses: torch.Tensor, include_stable: bool):
        """One type's attempts at ``poses (N, 3)``: relative poses ``(N, T, 3)``, ``AttemptTerms``
        stacked ``(N, T, ...)`` and a function that builds ``Sigma (N, 7T, 7T)`` when asked."""
        frame = Pose2D.from_tensor(poses)
        r = torch.stack([g.relative(frame).as_tensor() for g, _ in attempts], dim=1)  # (N, T, 3)
        readings = Readings(*(torch.stack([getattr(z, name) for _, z in attempts]) for name in ("joint_angles", "pads", "approach", "stable")))
        params = _params_of(self.models, kind)
        pred = self.models.predict(r, kind, heads=LIKELIHOOD_HEADS, skip=frozenset() if params is None else unused_outputs(params, readings))
        terms = attempt_terms(pred, readings, include_stable)  # z (N, T, 7), present (T, 7)
        return r, terms, lambda: joint_covariance(self._kernel(kind, r), pred.params.reading_corr, self.calibration.of(kind).share)

    def _kernel(self, kind: str, r: torch.Tensor) -> torch.Tensor:
        return pose_kernel(r[..., :, None, :], r[..., None, :, :], self.calibration.of(kind).lengthscale, self.symmetry)

    def attempt_log_likelihoods(self, attempts: list, poses: torch.Tensor, tempered: bool = True, include_stable: bool = True) -> torch.Tensor:
        """``(T, N)``: row ``t`` is ``log p(readings_t | readings of the attempts before t, O_i)`` at
        the poses ``(N, 3)``, each times its type's rate if ``tempered``; they sum to the joint
        ``log_likelihood``. ``attempts``: ``(Grasp, Readings)`` pairs, every one with readings."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        out = torch.zeros(len(attempts), poses.shape[0], dtype=torch.float64)
        for kind, ts in self._groups(attempts).items():
            r, terms, sigma = self._type_terms(kind, [attempts[t] for t in ts], poses, include_stable)
            N, T = terms.z.shape[:2]
            if bool((terms.present == terms.present[:1]).all()):  # the same readings present in every attempt: Kronecker factors
                share = self.calibration.of(kind).share
                R = share * self._kernel(kind, r) + (1.0 - share) * torch.eye(T, dtype=terms.z.dtype)
                gauss = kronecker_gaussian_terms(terms.z, R, terms.reading_corr, terms.present[0]).sum(-1)
            else:
                gauss = masked_gaussian_terms(terms.z.reshape(N, -1), sigma(), terms.present.reshape(-1)).reshape(N, T, NUM_CONTINUOUS).sum(-1)
            rows = terms.discrete + terms.jacobian + gauss  # (N, T)
            out[ts] = (rows * (self.rate(kind) if tempered else 1.0)).T
        return out

    def log_likelihood(self, attempts: list, poses: torch.Tensor, tempered: bool = True) -> torch.Tensor:
        """``(N,)``: ``log p(readings of every attempt | O_i)`` (tempered by the rates if asked)."""
        return self.attempt_log_likelihoods(attempts, poses, tempered).sum(0)

    def stable_prob(self, grasps, poses: torch.Tensor) -> torch.Tensor:
        """``(G, N)``: the probability that the shake test holds at each of ``grasps`` (a ``GraspSet``)
        for each particle pose ``(N, 3)``."""
        r = grasps.relative(torch.as_tensor(poses, dtype=torch.float64))
        out = torch.empty(r.shape[:2], dtype=torch.float64)
        for kind, index in grasps.types().items():
            out[index] = self.models.predict(r[index], kind, heads=("stable",)).stable_prob.to(torch.float64)
        return out

    def next_attempt(self, attempts: list, grasps, poses: torch.Tensor, heads: tuple[str, ...] = LIKELIHOOD_HEADS) -> "NextAttempts":
        """The predictive of one more attempt at each of the ``G`` candidate ``grasps`` (a
        ``GraspSet``) at the particles ``poses (N, 3)``, given ``attempts`` so far: per candidate
        type, the predictions ``(G_t, N)`` and the conditional mean ``(G_t, N, 7)`` and covariance
        ``(G_t, N, 7, 7)`` of its readings' warped residuals given the earlier attempts' of that type."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        r_all = grasps.relative(poses)  # (G, N, 3)
        groups = self._groups(attempts)
        parts = []
        for kind, index in grasps.types().items():
            r = r_all[index]
            params = _params_of(self.models, kind)
            pred = self.models.predict(r, kind, heads=heads, skip=frozenset() if params is None else unused_outputs(params))
            past = [attempts[t] for t in groups.get(kind, [])]
            mean, cov = self._conditional(kind, r, pred, past, poses)
            parts.append((index, NextAttempt(pred, mean, cov, self.rate(kind))))
        return NextAttempts(parts, len(grasps))

    def _conditional(self, kind: str, r: torch.Tensor, pred: Prediction, past: list, poses: torch.Tensor):
        """Mean ``(G, N, 7)`` and covariance ``(G, N, 7, 7)`` of a new attempt's ``z`` at ``r (G, N, 3)``
        given the ``past`` attempts of the same type (``poses (N, 3)``): the Gaussian conditional of
        ``Sigma``, whose cross-covariance with attempt ``t`` is ``share k(r, r_t) C``."""
        C = pred.params.reading_corr.to(torch.float64)
        G, N = r.shape[:2]
        share = self.calibration.of(kind).share
        if not past or share == 0.0:
            return None, C  # the readings' own correlation, the same at every candidate and particle
        r_past, terms, sigma = self._type_terms(kind, past, poses, include_stable=False)
        sigma = sigma()
        T = r_past.shape[1]
        eye = torch.eye(T * NUM_CONTINUOUS, dtype=sigma.dtype)
        present = terms.present.reshape(-1)  # (7T,)
        L = torch.linalg.cholesky(torch.where(present[:, None] & present[None, :], sigma, eye) + 1e-9 * eye)  # (N, 7T, 7T)
        w = torch.linalg.solve_triangular(L, terms.z.reshape(N, -1)[..., None], upper=False)[..., 0]  # (N, 7T)
        kernel = pose_kernel(r[:, :, None, :], r_past[None], self.calibration.of(kind).lengthscale, self.symmetry)  # (G, N, T)
        cross = share * kernel[..., None, :, None] * C[:, None, :]  # (G, N, 7, T, 7)
        cross = torch.where(present.reshape(T, NUM_CONTINUOUS), cross, 0.0).reshape(G, N, NUM_CONTINUOUS, -1)  # (G, N, 7, 7T)
        A = torch.linalg.solve_triangular(L[None], cross.transpose(-1, -2), upper=False)  # (G, N, 7T, 7)
        mean = (A * w[None, :, :, None]).sum(-2)
        return mean, C - A.transpose(-1, -2) @ A


def likelihood_for(models) -> GraspLikelihood:
    """The likelihood of one object's learned models read with the calibration record beside
    their checkpoint (``<dir>/likelihood.json``, written by the recipe); the default one (no shared
    error, rate 1) where there is none. A record fitted for another checkpoint is refused."""
    directory = getattr(models, "directory", None)
    path = None if directory is None else Path(directory) / CALIBRATION_FILE
    if path is None or not path.is_file():
        return GraspLikelihood(models)
    calibration = Calibration.load(path)
    sha = getattr(models, "metadata", {}).get("checkpoint_sha256")
    if calibration.checkpoint_sha256 is not None and sha is not None and calibration.checkpoint_sha256 != sha:
        raise ValueError(f"{path} was fitted for another checkpoint than {Path(directory) / 'models.pt'} (sha256 differs); "
                         f"rebuild both with `probgrasp build-models`")
    return GraspLikelihood(models, calibration)


@dataclass
class NextAttempt:
    """The predictive of one more attempt of one grasp type at ``G`` candidates and ``N``
    particles: ``pred (G, N)``, the warped residuals' conditional ``mean (G, N, 7)`` and ``cov
    (G, N, 7, 7)`` given the earlier attempts (``mean`` ``None`` and ``cov`` the readings' own
    ``(7, 7)`` correlation where no earlier attempt shares its errors), and the type's ``rate``."""

    pred: Prediction
    mean: torch.Tensor | None
    cov: torch.Tensor
    rate: float

    @property
    def num_grasps(self) -> int:
        return self.pred.batch_shape[0]

    def _conditioned(self) -> bool:
        return self.mean is not None

    def rows(self, index) -> "NextAttempt":
        """The candidates ``index`` (a slice or indices) alone."""
        if not self._conditioned():
            return NextAttempt(self.pred.map(lambda t: t[index]), None, self.cov, self.rate)
        return NextAttempt(self.pred.map(lambda t: t[index]), self.mean[index], self.cov[index], self.rate)

    def to(self, dtype: torch.dtype) -> "NextAttempt":
        return NextAttempt(self.pred.to(dtype), None if self.mean is None else self.mean.to(dtype), self.cov.to(dtype), self.rate)

    def log_prob(self, readings: Readings, include_stable: bool = True, tempered: bool = True) -> torch.Tensor:
        """``(G, K, N)``: ``log p(readings_gk | earlier attempts, O_n)`` of readings ``(G, K)`` under every
        particle (times the rate if ``tempered``)."""
        pred = self.pred.map(lambda t: t[:, None])
        terms = attempt_terms(pred, readings.map(lambda t: t[:, :, None]), include_stable)  # z (G, K, N, 7)
        present = terms.present[:, :, 0]  # (G, K, 7)
        x = torch.where(present[:, :, None], terms.z - (0.0 if self.mean is None else self.mean[:, None].to(terms.z.dtype)), 0.0)
        gauss = grouped_gaussian_log_prob(x, self.cov, present)
        out = terms.discrete + terms.jacobian + gauss
        return out * self.rate if tempered else out

    @property
    def stable_prob(self) -> torch.Tensor:
        """``(G, N)``: the shake test's probability of holding at every candidate and particle."""
        return self.pred.stable_prob

    def sample(self, particle_index: torch.Tensor, seed: int, dtype: torch.dtype = torch.float64) -> Readings:
        """Readings ``(G, K)`` drawn at the particles ``particle_index`` (``(K,)`` for every
        candidate, or ``(G, K)``), with random numbers seeded by ``seed`` alone and shared by every
        candidate (common random numbers: candidates' expected values are comparable with little
        noise, and a candidate's readings do not depend on which others are scored beside it).
        They are drawn in float64 whatever ``dtype``: the same seed gives the same readings."""
        noise = standard_noise((particle_index.shape[-1],), self.pred.params.to(torch.float64), torch.Generator().manual_seed(seed + 1))
        return self.sample_with(particle_index, {k: v.to(dtype) for k, v in noise.items()})

    def sample_with(self, particle_index: torch.Tensor, noise: dict[str, torch.Tensor]) -> Readings:
        """``sample`` with the given random numbers (``standard_noise((K,), ...)``)."""
        G = self.num_grasps
        index = particle_index.expand(G, particle_index.shape[-1])
        rows = torch.arange(G)[:, None]
        pred = self.pred.map(lambda t: t[rows, index])  # (G, K)
        eye = torch.eye(NUM_CONTINUOUS, dtype=self.cov.dtype)
        if not self._conditioned():
            z = (torch.linalg.cholesky(self.cov + 1e-9 * eye) @ noise["normal"].to(self.cov.dtype)[..., None])[..., 0].expand(pred.batch_shape + (NUM_CONTINUOUS,))
        else:
            L = torch.linalg.cholesky(self.cov[rows, index] + 1e-9 * eye)
            z = self.mean[rows, index] + (L @ noise["normal"].to(L.dtype)[..., None])[..., 0]
        return sample_readings(pred, z, noise)


@dataclass
class NextAttempts:
    """``next_attempt``'s result over every candidate type: ``parts`` lists ``(index (G_t,),
    NextAttempt)``, ``index`` the candidates of that type."""

    parts: list[tuple[torch.Tensor, NextAttempt]]
    num_grasps: int

    def scatter(self, fn) -> torch.Tensor:
        """``(G,)`` from ``fn(NextAttempt) -> (G_t,)`` per type, in candidate order."""
        out = torch.empty(self.num_grasps, dtype=torch.float64)
        for index, part in self.parts:
            out[index] = fn(part).to(torch.float64)
        return out

    def scatter_rows(self, fn, num_particles: int) -> torch.Tensor:
        """``(G, N)`` from ``fn(NextAttempt) -> (G_t, N)`` per type, in candidate order."""
        out = torch.empty(self.num_grasps, num_particles, dtype=torch.float64)
        for index, part in self.parts:
            out[index] = fn(part).to(torch.float64)
        return out


def standard_noise(shape, params: SensorParams, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float64) -> dict:
    """The random numbers of one batch ``shape`` of simulated readings: uniforms (``closed (*S, 3)``,
    ``pads (*S, 7)``, ``free (*S,)``, ``stable (*S,)``) and standard normals (``normal (*S, 7)`` of the
    continuous readings, ``closed_normal (*S, 6)``, ``tie (*S, 2)``, ``free_normal (*S,)``)."""
    shape = torch.Size(shape)
    u = lambda *tail: torch.rand(shape + tail, generator=generator, dtype=dtype)  # noqa: E731
    n = lambda *tail: torch.randn(shape + tail, generator=generator, dtype=dtype)  # noqa: E731
    return {"closed": u(NUM_FINGERS), "pads": u(NUM_PADS), "free": u(), "stable": u(), "normal": n(NUM_CONTINUOUS),
            "closed_normal": n(NUM_JOINTS), "tie": n(2), "free_normal": n()}


def sample_readings(pred: Prediction, z: torch.Tensor, noise: dict) -> Readings:
    """Readings ``(*S)`` from ``pred (*S)`` with the continuous readings' warped residuals ``z (*S, 7)``
    and the discrete draws from ``noise``. A head the prediction lacks (the shake outcome of a
    sensor-only prediction) comes out as zeros."""
    par = pred.params
    e = warping.unwarp(z, par.continuous_df.to(z.dtype))
    free = noise["free"] < pred.approach_free_prob
    band = par.free_band
    free_draw = par.free_mean + (par.free_scale * noise["free_normal"]).clamp(-band, band)
    approach = torch.where(free, free_draw, pred.approach_mean + pred.approach_scale * e[..., 0])
    closed = noise["closed"] < pred.closed_prob  # (..., 3)
    if par.tied:
        closed = torch.cat([closed[..., :1], closed[..., :1], closed[..., 2:]], dim=-1)
    at_limit = par.closed_mean + par.closed_scale * noise["closed_normal"]
    joints = torch.where(closed.repeat_interleave(2, dim=-1), at_limit, pred.joint_mean + pred.joint_scale * e[..., 1:])
    pads = noise["pads"] < pred.pad_prob
    pads = torch.cat([pads[..., :1], pads[..., 1:] & ~closed.repeat_interleave(2, dim=-1)], dim=-1)
    if par.tied:
        joints = torch.cat([joints[..., :2], joints[..., :2] + par.tie_scale * noise["tie"], joints[..., 4:]], dim=-1)
        pads = torch.cat([pads[..., :3], pads[..., 1:3], pads[..., 5:]], dim=-1)
    if pred.stable_prob is not None:
        stable = (noise["stable"] < pred.stable_prob).to(joints.dtype)
    else:
        stable = torch.zeros(approach.shape, dtype=joints.dtype)
    return Readings(joints, pads.to(joints.dtype), approach, stable)
