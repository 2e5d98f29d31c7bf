"""One attempt's readings at predictions of the learned models: the discrete readings'
log-probability, the continuous readings' warped residuals and Jacobian, the readings' regimes,
the outputs that cannot matter, and the sampler of an attempt's readings given warped deviates."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from probgrasp.gp import warping
from probgrasp.gp.prediction import CLOSED_MARGIN, NUM_CONTINUOUS, NUM_FINGERS, NUM_JOINTS, NUM_PADS, Prediction, Readings, SensorParams
from probgrasp.likelihood.gaussian import HALF_LOG_2PI, masked_gaussian_terms

PROB_EPS = 1e-6  # probabilities are clamped to [PROB_EPS, 1 - PROB_EPS]
# The heads an attempt's likelihood needs (probgrasp.gp.models.HEADS, less epsilon).
LIKELIHOOD_HEADS = ("closed", "joints", "pads", "approach_free", "approach", "stable")
SENSOR_HEADS = ("closed", "joints", "pads", "approach_free", "approach")
TIED_CHANNELS = (3, 4)  # finger 2's joints in NUM_CONTINUOUS order


def clamp_prob(p: torch.Tensor) -> torch.Tensor:
    return p.clamp(PROB_EPS, 1.0 - PROB_EPS)


def bernoulli_log_prob(y: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``log P(y)`` for 0./1. ``y`` and probability ``p`` (clamped)."""
    p = clamp_prob(p)
    return torch.where(y == 1, torch.log(p), torch.log1p(-p))


def _normal_lp(x, mean, scale):
    e = (x - mean) / scale
    return -0.5 * e * e - torch.log(scale) - HALF_LOG_2PI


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
