"""The sensor model's one density and one sampler: what the hand reads given a ``Prediction``.

Everything that scores or simulates readings goes through this module: the Pyro model's sites
(``ReadingDistribution``, ``ApproachDistribution`` and ``stability_distribution``, used by
``probgrasp.model``) and the planners' batched expected entropy (``log_prob`` with broadcast
shapes, ``sample`` with shared random numbers). The structure follows the hand:

* finger ``f`` closes to its limit with probability ``c_f``: its joints are then
  ``Normal(closed_mean, closed_scale)`` and its two pads touch nothing; otherwise it was
  stopped: each joint is ``StudentT(df, mu + s m, s v)``, where ``m`` and ``v`` are the
  conditional mean and spread of its standardised residual given those of the continuous
  readings before it (the approach stop, then the joints in finger order), from the fitted
  residual coupling (``SensorParams.coupling``: a Gaussian chain; the distal follows the
  proximal, a hand that stopped late closes less, one finger's error goes with another's), and
  each pad touches with ``pad_prob``;
* where fingers 1 and 2 are tied (``params.tied``), finger 2 reads finger 1's joints plus
  ``Normal(0, tie_scale)`` noise and finger 1's pads: it adds no evidence of its own;
* the palm pad touches with its own probability;
* the approach shortfall ``d``: with probability ``approach_free_prob`` the object did not stop
  the hand, ``d ~ Normal(free_mean, free_scale)``; otherwise ``d ~ StudentT(approach_df,
  approach_mean, approach_scale)``, and only then does its residual enter the chain;
* the shake outcome ``s ~ Bernoulli(stable_prob)``.

Beyond the chain, these groups are independent given the relative pose. Optionally
(``SensorParams.offset_scale``, fitted with ``--pose-offset``; the shipped models have none)
they share one error: the readings come from the models at ``r + delta``, one ``delta`` per
attempt, integrated out by a quadrature rule (an ``OffsetPrediction``,
``probgrasp.gp.prediction.offset_rule``). Every density below is then the mixture over the
shifts, each site's the conditional one given the sites before it (``d``, then ``z`` given
``d``, then ``s`` given both), and the sampler draws a shift first.

Probabilities are clamped to ``[PROB_EPS, 1 - PROB_EPS]``, so an outcome the model deems
impossible costs ``log(1e-6)`` rather than ``-inf``. ``log_prob`` is the density itself (held-out NLPD scores
it); updates raise it to the power ``learning_rate(params)`` (``probgrasp.gp.tempering``).

Shapes: a ``Prediction`` of batch ``B`` and ``Readings`` of batch ``R`` broadcast together; the
planners pass ``(G, 1, N)`` predictions and ``(G, K, 1)`` readings to get ``(G, K, N)``
log-likelihoods, and every term that depends only on the prediction is computed at its shape.
"""

from __future__ import annotations

import math

import pyro.distributions as dist
import torch
from torch.distributions import constraints

from probgrasp.gp.prediction import (CLOSED_MARGIN, NUM_FINGERS, NUM_JOINTS, NUM_PADS, READING_SIZE, OffsetPrediction, Prediction, Readings,
                                     SensorParams)

PROB_EPS = 1e-6
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def clamp_prob(p: torch.Tensor) -> torch.Tensor:
    return p.clamp(PROB_EPS, 1.0 - PROB_EPS)


def _normal_lp(x, mean, scale):
    e = (x - mean) / scale
    return -0.5 * e * e - torch.log(scale) - _HALF_LOG_2PI


def _student_lp(x, df, mean, scale):
    e = (x - mean) / scale
    const = torch.lgamma((df + 1) / 2) - torch.lgamma(df / 2) - 0.5 * torch.log(df * math.pi)
    return const - torch.log(scale) - (df + 1) / 2 * torch.log1p(e * e / df)


def bernoulli_log_prob(y, p):
    """``log P(y)`` for 0./1. ``y`` and probability ``p`` (clamped)."""
    p = clamp_prob(p)
    return torch.where(y == 1, torch.log(p), torch.log1p(-p))


def _fingers(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(..., 6)`` -> proximal and distal ``(..., 3)`` each."""
    return t[..., 0::2], t[..., 1::2]


# Chain components of each finger's joints, and which pairs of components belong to one finger
# (a finger's own residuals couple in its stopped branch; another finger's only if it was stopped).
_FINGER_OF = torch.tensor([-1] + [f for f in range(NUM_FINGERS) for _ in range(2)])
_SAME_FINGER = (_FINGER_OF[:, None] == _FINGER_OF[None, :]) & (_FINGER_OF[:, None] >= 0)
MIN_CHAIN_VAR = 0.05  # floor on a conditional variance (standardised units)


def observed_stopped(joints: torch.Tensor, params: SensorParams) -> torch.Tensor:
    """``(..., 3)`` booleans: finger ``f``'s proximal joint reads more than ``CLOSED_MARGIN``
    short of the closed finger's mean (it was stopped): the training data's rule
    (``probgrasp.gp.models.closed_fingers``), with the closed mean standing for the limit."""
    return joints[..., 0::2] < params.closed_mean[0::2] - CLOSED_MARGIN


def _split_chain(params: SensorParams) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The coupling's coefficients within a finger, across readings, and its correlations."""
    chain, corr = params.coupling()
    same = _SAME_FINGER.to(chain.device)
    return torch.where(same, chain, 0.0), torch.where(same, 0.0, chain), corr


def _chain_given(params: SensorParams, present: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The coupling given which readings are in their continuous regime, ``present (..., 7)``
    (0./1., chain order): the coefficients ``b (..., 7, 7)`` left once those on absent readings
    are dropped, and each reading's conditional standard deviation ``(..., 7)``,
    ``sqrt(1 - 2 b.c + b'Cb)`` (the variance of the regression residual under the fitted
    correlations ``C``)."""
    within, across, corr = _split_chain(params)
    b = within + across * present[..., None, :]
    var = 1.0 - 2.0 * (b * corr).sum(-1) + ((b @ corr) * b).sum(-1)
    return b, var.clamp_min(MIN_CHAIN_VAR).sqrt()


def finger_log_probs(pred: Prediction, joints: torch.Tensor, pads: torch.Tensor, approach_residual: torch.Tensor | None = None) -> torch.Tensor:
    """``(..., 3)``: ``log p(joints_f, pads_f | earlier readings, r)`` of each finger (finger 2's
    tie term where tied). ``joints (*R, 6)`` and ``pads (*R, 7)`` broadcast against the prediction
    ``(*B, ...)``. ``approach_residual (...,)``: the approach shortfall's standardised residual
    (clipped) when the object stopped the approach.

    A stopped finger's joints are Student-t about the GP mean shifted by the residual coupling
    (``SensorParams.coupling``): each joint's standardised residual regressed on those of the
    readings before it in ``CHAIN_ORDER`` that are in their continuous regime (the approach if the
    object stopped it, the fingers read as stopped), with the regression's residual spread. The
    factorisation is a chain, so the product over fingers is a joint density."""
    return _FingerTerms(pred, joints, pads).given_approach(approach_residual)


class _FingerTerms:
    """What the fingers' log-densities under both regimes of the approach share, computed once.

    The planners evaluate this on ``(G, K, N)`` batches, so each term is formed at the smallest
    shape it depends on: the reading's (``*R``: regimes, chain spreads, a closed finger's
    density), the prediction's (``*B``: log-probabilities, log-scales) or both (``*R x *B``: the
    standardised residuals and what follows from them). In standardised units a stopped joint's
    Student-t term is ``const - log s - log spread - (df + 1)/2 log1p(z^2 / df)`` with
    ``z = ((x - mu)/s - shift)/spread``, and ``shift`` is the joints' part of the chain plus, where
    the object stopped the approach, the approach's column times its residual."""

    def __init__(self, pred: Prediction, joints: torch.Tensor, pads: torch.Tensor):
        par = self.params = pred.params
        q1, q2 = _fingers(joints)
        cm1, cm2 = _fingers(par.closed_mean)
        cs1, cs2 = _fingers(par.closed_scale)
        finger_pads = pads[..., 1:].unflatten(-1, (NUM_FINGERS, 2))  # (*R, 3, 2)
        log_none = math.log1p(-PROB_EPS)
        closed = (math.log(PROB_EPS) - log_none) * finger_pads.sum(-1) + 2 * log_none  # pads of a closed finger: none
        c = clamp_prob(pred.closed_prob)
        self.closed = torch.log(c) + closed + _normal_lp(q1, cm1, cs1) + _normal_lp(q2, cm2, cs2)  # (*R x *B, 3)
        # Readings in their continuous regime, chain order (a function of the readings alone).
        self.present_joints = observed_stopped(joints, par).to(joints.dtype).repeat_interleave(2, dim=-1)  # (*R, 6)
        raw = (joints - pred.joint_mean) / pred.joint_scale  # (*R x *B, 6)
        within, across, _ = _split_chain(par)
        self.approach_column = across[1:, 0]  # how each joint's residual follows the approach's
        clipped = raw.clamp(-3.0, 3.0)
        self.raw = raw - (clipped @ within[1:, 1:].T + (clipped * self.present_joints) @ across[1:, 1:].T)
        df = par.joint_df
        const = torch.lgamma((df + 1) / 2) - torch.lgamma(df / 2) - 0.5 * torch.log(df * math.pi) - torch.log(pred.joint_scale)  # (*B, 6)
        pad_p = clamp_prob(pred.pad_prob[..., 1:].unflatten(-1, (NUM_FINGERS, 2)))
        pad_lp = torch.where(finger_pads == 1, torch.log(pad_p), torch.log1p(-pad_p)).sum(-1)
        p1, p2 = _fingers(const)
        self.stopped_base = torch.log1p(-c) + p1 + p2 + pad_lp  # (*R x *B, 3)
        if par.tied:
            self.tie = (_normal_lp(joints[..., 2:4], joints[..., 0:2], par.tie_scale).sum(-1)
                        + torch.where(pads[..., 3:5] == pads[..., 1:3], log_none, math.log(PROB_EPS)).sum(-1))  # (*R,)

    def given_approach(self, approach_residual: torch.Tensor | None) -> torch.Tensor:
        """``(..., 3)``: ``finger_log_probs`` given the approach's clipped standardised residual,
        or ``None`` where the object did not stop the approach."""
        par = self.params
        approach_on = torch.zeros_like(self.present_joints[..., :1]) + (0.0 if approach_residual is None else 1.0)
        _, spread = _chain_given(par, torch.cat([approach_on, self.present_joints], dim=-1))
        spread = spread[..., 1:]  # (*R, 6)
        z = self.raw if approach_residual is None else self.raw - self.approach_column * approach_residual[..., None]
        z = z / spread
        joint_lp = -(par.joint_df + 1) / 2 * torch.log1p(z * z / par.joint_df) - torch.log(spread)
        p1, p2 = _fingers(joint_lp)
        per_finger = torch.logaddexp(self.closed, self.stopped_base + p1 + p2)
        if par.tied:
            tie = self.tie.expand(per_finger.shape[:-1])[..., None]
            per_finger = torch.cat([per_finger[..., :1], tie, per_finger[..., 2:]], dim=-1)
        return per_finger


def _approach_branches(pred: Prediction, shortfall: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``log P(free) + log p(d | free)``, ``log P(stopped) + log p(d | stopped)`` and the
    standardised residual of ``d`` under the stopped branch (clipped), all ``(...,)``."""
    par = pred.params
    a = clamp_prob(pred.approach_free_prob)
    free = torch.log(a) + _normal_lp(shortfall, par.free_mean, par.free_scale)
    stopped = torch.log1p(-a) + _student_lp(shortfall, par.approach_df, pred.approach_mean, pred.approach_scale)
    residual = ((shortfall - pred.approach_mean) / pred.approach_scale).clamp(-3.0, 3.0)
    return free, stopped, residual


def _fingers_and_approach(pred: Prediction, joints: torch.Tensor, pads: torch.Tensor, shortfall: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``log p(d | r)`` and ``log p(d | r) + log p(fingers | d, r)``, both ``(...,)``: the fingers
    under each regime of the approach, weighted by that regime's joint probability with ``d``."""
    free, stopped, residual = _approach_branches(pred, shortfall)
    terms = _FingerTerms(pred, joints, pads)
    both = torch.logaddexp(free + terms.given_approach(None).sum(-1), stopped + terms.given_approach(residual).sum(-1))
    return torch.logaddexp(free, stopped), both


# -- the pose offset: mixtures over the shifts (the last batch dimension of pred.pred) --------------
def _shift_axis(t: torch.Tensor, event_dims: int) -> torch.Tensor:
    """A reading tensor with a shift axis of size 1 before its ``event_dims``."""
    return t.unsqueeze(-1 - event_dims)


def _mix(terms: torch.Tensor, log_weights: torch.Tensor) -> torch.Tensor:
    """``log sum_q w_q exp(terms[..., q])``."""
    return torch.logsumexp(terms + log_weights.to(terms.dtype), -1)


def _fingers_and_palm(pred: Prediction, joints: torch.Tensor, pads: torch.Tensor, shortfall: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``log p(d | r)`` and ``log p(d | r) + log p(z | d, r)`` (fingers and palm), ``(...,)``."""
    approach, both = _fingers_and_approach(pred, joints, pads, shortfall)
    return approach, both + bernoulli_log_prob(pads[..., 0], pred.pad_prob[..., 0])


def _offset_terms(pred: OffsetPrediction, joints: torch.Tensor, pads: torch.Tensor, shortfall: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``_fingers_and_palm`` at every shift, each plus its log-weight: ``(..., Q)`` twice."""
    approach, both = _fingers_and_palm(pred.pred, _shift_axis(joints, 1), _shift_axis(pads, 1), _shift_axis(shortfall, 0))
    w = pred.log_weights.to(approach.dtype)
    return approach + w, both + w


def at_shifts(pred: OffsetPrediction, shift: torch.Tensor) -> Prediction:
    """The prediction at shift ``shift`` (ints in ``[0, Q)``, broadcasting against the batch
    ``B``): a ``Prediction`` of the broadcast batch shape."""
    lead = pred.batch_shape
    out = {}
    for name in Prediction.TENSORS:
        t = getattr(pred.pred, name)
        if t is None:
            out[name] = None
            continue
        event = t.ndim - len(lead) - 1
        index = shift.reshape(shift.shape + (1,) * (1 + event))
        ndim = max(index.ndim, t.ndim)  # take_along_dim broadcasts tensors of equal rank
        t, index = t.reshape((1,) * (ndim - t.ndim) + t.shape), index.reshape((1,) * (ndim - index.ndim) + index.shape)
        out[name] = torch.take_along_dim(t, index, dim=-1 - event).squeeze(-1 - event)
    return Prediction(pred.params, **out)


def _draw_shift(log_weights: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """The shift whose cumulative weight first exceeds the uniform ``u``: ``log_weights (..., Q)``
    broadcast against ``u (...)``."""
    cdf = torch.softmax(log_weights, -1).cumsum(-1)
    return (u[..., None].to(cdf.dtype) > cdf).sum(-1).clamp_max(cdf.shape[-1] - 1)


def reading_log_prob(pred: Prediction | OffsetPrediction, joints: torch.Tensor, pads: torch.Tensor, shortfall: torch.Tensor) -> torch.Tensor:
    """``log p(z | d, r)`` of joint angles ``(*R, 6)`` and pads ``(*R, 7)`` given the approach
    shortfall ``d (*R,)``: fingers (conditioned on the approach where the object stopped it, with
    that branch's posterior probability given ``d``) and palm; with an offset, the mixture over
    the shifts weighted by their probability given ``d``."""
    if isinstance(pred, OffsetPrediction):
        approach, both = _offset_terms(pred, joints, pads, shortfall)
        return torch.logsumexp(both, -1) - torch.logsumexp(approach, -1)
    approach, both = _fingers_and_palm(pred, joints, pads, shortfall)
    return both - approach


def approach_log_prob(pred: Prediction | OffsetPrediction, shortfall: torch.Tensor) -> torch.Tensor:
    """``log p(d | r)`` of the approach shortfall (metres), ``(*R,)``."""
    if isinstance(pred, OffsetPrediction):
        return _mix(approach_log_prob(pred.pred, _shift_axis(shortfall, 0)), pred.log_weights)
    free, stopped, _ = _approach_branches(pred, shortfall)
    return torch.logaddexp(free, stopped)


def _per_shift(readings: Readings) -> Readings:
    return Readings(_shift_axis(readings.joint_angles, 1), _shift_axis(readings.pads, 1), _shift_axis(readings.approach, 0),
                    _shift_axis(readings.stable, 0))


def log_prob(pred: Prediction | OffsetPrediction, readings: Readings, include_stable: bool = True) -> torch.Tensor:
    """``log p(z, d, s | r)`` of ``readings`` (batch ``R``) under ``pred`` (batch ``B``), broadcast;
    ``include_stable=False`` leaves out the shake outcome."""
    if isinstance(pred, OffsetPrediction):
        return _mix(log_prob(pred.pred, _per_shift(readings), include_stable), pred.log_weights)
    _, total = _fingers_and_palm(pred, readings.joint_angles, readings.pads, readings.approach)
    if include_stable:
        total = total + bernoulli_log_prob(readings.stable, pred.stable_prob)
    return total


SITES = ("approach", "fingers", "stable")  # an attempt's sites: d_t, z_t given d_t (the fingers and the palm pad), s_t


def site_log_probs(pred: Prediction | OffsetPrediction, readings: Readings) -> dict[str, torch.Tensor]:
    """``log p`` of each site of an attempt under ``pred``, broadcast as ``log_prob``: the approach
    stop ``d``, the fingers and palm given it, the shake outcome given both (they sum to ``log_prob``)."""
    if isinstance(pred, OffsetPrediction):
        approach, both = _offset_terms(pred, readings.joint_angles, readings.pads, readings.approach)
        shake = both + bernoulli_log_prob(_shift_axis(readings.stable, 0), pred.pred.stable_prob)
        d, dz, dzs = (torch.logsumexp(t, -1) for t in (approach, both, shake))
        return {"approach": d, "fingers": dz - d, "stable": dzs - dz}
    approach, both = _fingers_and_palm(pred, readings.joint_angles, readings.pads, readings.approach)
    return {"approach": approach, "fingers": both - approach, "stable": bernoulli_log_prob(readings.stable, pred.stable_prob)}


def learning_rate(params: SensorParams):
    """The power of the likelihood that updates use (``SensorParams.temperature``; 1 if absent):
    a tensor or the float 1.0."""
    return 1.0 if params.temperature is None else params.temperature


def common_learning_rate(params: list[SensorParams]):
    """The learning rate of one update over several objects' models: the smallest of theirs.
    Their likelihoods are compared with each other (which object is it?), and a tempered
    likelihood's scale is its power: each object's own would favour the objects believed most."""
    rates = [learning_rate(p) for p in params]
    return min(rates, key=float)


# -- the sampler ------------------------------------------------------------------------------
def standard_noise(shape: torch.Size | tuple, params: SensorParams, generator: torch.Generator | None = None,
                   dtype: torch.dtype = torch.float64) -> dict[str, torch.Tensor]:
    """The random numbers of one batch ``shape`` of readings: uniforms (``closed (*S, 3)``,
    ``pads (*S, 7)``, ``free (*S,)``, ``stable (*S,)``), standard normals (``normal (*S, 6)``,
    ``tie (*S, 2)``, ``free_normal (*S,)``) and standard Student-t draws with the type's degrees
    of freedom (``student (*S, 6)``, ``approach (*S,)``), and for a type with a pose offset a
    uniform for its shift (``offset (*S,)``)."""
    shape = torch.Size(shape)
    u = lambda *tail: torch.rand(shape + tail, generator=generator, dtype=dtype)  # noqa: E731
    n = lambda *tail: torch.randn(shape + tail, generator=generator, dtype=dtype)  # noqa: E731

    def student(df: torch.Tensor, tail: tuple) -> torch.Tensor:
        df = df.to(dtype).expand(shape + tail).contiguous()
        chi2 = torch._standard_gamma(df / 2, generator=generator) * 2
        return n(*tail) / torch.sqrt(chi2 / df)

    noise = {"closed": u(NUM_FINGERS), "pads": u(NUM_PADS), "free": u(), "stable": u(), "normal": n(NUM_JOINTS), "tie": n(2),
             "free_normal": n(), "student": student(params.joint_df, (NUM_JOINTS,)), "approach": student(params.approach_df, ())}
    if params.has_offset:
        noise["offset"] = u()  # drawn last: the other draws do not depend on whether a type has an offset
    return noise


def sample(pred: Prediction | OffsetPrediction, noise: dict[str, torch.Tensor]) -> Readings:
    """Readings drawn from ``pred`` with the given random numbers (``standard_noise``); the
    noise's batch broadcasts against the prediction's, e.g. ``(K,)`` noise shared by every
    grasp against ``(G, K)`` predictions (common random numbers). With an offset, a shift is
    drawn first (``noise["offset"]``) and the readings come from the prediction there. Heads the
    prediction lacks (the shake outcome of a sensor-only prediction) come out as zeros."""
    if isinstance(pred, OffsetPrediction):
        return sample(at_shifts(pred, _draw_shift(pred.log_weights, noise["offset"])), noise)
    par = pred.params
    free = noise["free"] < pred.approach_free_prob
    approach = torch.where(free, par.free_mean + par.free_scale * noise["free_normal"], pred.approach_mean + pred.approach_scale * noise["approach"])
    closed = noise["closed"] < pred.closed_prob  # (..., 3)
    # The continuous readings in chain order, each given those before it (finger_log_probs).
    present = torch.cat([(~free)[..., None], (~closed).repeat_interleave(2, dim=-1)], dim=-1).to(approach.dtype)
    b, spread = _chain_given(par, present)  # (..., 7, 7), (..., 7)
    clipped = [((approach - pred.approach_mean) / pred.approach_scale).clamp(-3.0, 3.0)]
    raw = []
    for i in range(1, 1 + NUM_JOINTS):
        mean = (b[..., i, :i] * torch.stack(clipped, dim=-1)).sum(-1)
        raw.append(mean + spread[..., i] * noise["student"][..., i - 1])
        clipped.append(raw[-1].clamp(-3.0, 3.0))
    stopped = pred.joint_mean + pred.joint_scale * torch.stack(raw, dim=-1)
    at_limit = par.closed_mean + par.closed_scale * noise["normal"]
    joints = torch.where(closed.repeat_interleave(2, dim=-1), at_limit, stopped)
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


# -- Pyro distributions of the model's sites -------------------------------------------------
class _ReadingSupport(constraints.Constraint):
    """13-vectors: 6 finite joint angles, then 7 pads in {0, 1}."""

    event_dim = 1

    def check(self, value: torch.Tensor) -> torch.Tensor:
        joints, pads = value[..., :NUM_JOINTS], value[..., NUM_JOINTS:]
        return torch.isfinite(joints).all(-1) & ((pads == 0) | (pads == 1)).all(-1)


class _PredictionDistribution(dist.TorchDistribution):
    """A distribution whose parameters are a ``Prediction`` of batch ``B``."""

    arg_constraints: dict = {}
    has_rsample = False

    def __init__(self, pred: Prediction | OffsetPrediction, event_shape: torch.Size, validate_args=None):
        self.pred = pred
        super().__init__(pred.batch_shape, event_shape, validate_args=validate_args)

    @property
    def _dtype(self) -> torch.dtype:
        return (self.pred.pred if isinstance(self.pred, OffsetPrediction) else self.pred).joint_mean.dtype

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        pred = self.pred.map(lambda t: t.expand(batch_shape + t.shape[len(self.batch_shape):]))
        return type(self)(pred, validate_args=False)

    def _noise(self, sample_shape) -> dict:
        return standard_noise(torch.Size(sample_shape) + self.batch_shape, self.pred.params, dtype=self._dtype)


class ReadingDistribution(_PredictionDistribution):
    """The ``z_t`` site: one attempt's readings as a 13-vector ``[joint_angles (6), pads (7)]``
    given where the approach stopped (``approach``: the ``d_t`` site's value, broadcasting
    against ``B``); batch shape ``B``, event shape ``(13,)``. Needs the sensor heads. With an
    offset, ``shift_log_posterior(value)`` gives the shifts' log-probabilities given ``d`` and
    the readings (what the ``s_t`` site is conditioned on: ``stability_distribution``)."""

    support = _ReadingSupport()

    def __init__(self, pred: Prediction | OffsetPrediction, approach: torch.Tensor, validate_args=None):
        super().__init__(pred, torch.Size([READING_SIZE]), validate_args=validate_args)
        self.approach = torch.as_tensor(approach, dtype=self._dtype)

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        pred = self.pred.map(lambda t: t.expand(batch_shape + t.shape[len(self.batch_shape):]))
        return ReadingDistribution(pred, self.approach.expand(batch_shape), validate_args=False)

    def shift_log_posterior(self, value: torch.Tensor) -> torch.Tensor:
        """``(*B, Q)``: ``log P(shift q | d, z)`` (an ``OffsetPrediction``'s only). Its terms are
        those of ``log_prob``, computed again (the Pyro site scores a copy of this distribution)."""
        _, both = _offset_terms(self.pred, value[..., :NUM_JOINTS], value[..., NUM_JOINTS:], self.approach)
        return both - torch.logsumexp(both, -1, keepdim=True)

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        if isinstance(self.pred, OffsetPrediction):
            # The shift from its posterior given d, then the readings from the prediction there.
            with torch.no_grad():
                log_w = self.pred.log_weights + approach_log_prob(self.pred.pred, _shift_axis(self.approach, 0))
                u = torch.rand(torch.Size(sample_shape) + self.batch_shape, dtype=log_w.dtype)
                return ReadingDistribution(at_shifts(self.pred, _draw_shift(log_w, u)), self.approach).sample()
        # Given d: the approach's regime from its posterior P(regime | d), then the fingers given
        # that regime and d's residual (noise set so that ``sample`` reproduces both).
        with torch.no_grad():
            noise = self._noise(sample_shape)
            free, stopped, residual = _approach_branches(self.pred, self.approach)
            is_free = torch.rand(noise["free"].shape, dtype=free.dtype) < torch.sigmoid(free - stopped)
            noise["free"] = torch.where(is_free, -1.0, 2.0)  # below / above any probability
            noise["approach"] = residual.expand(noise["approach"].shape)
            return sample(self.pred, noise).vector()

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        return reading_log_prob(self.pred, value[..., :NUM_JOINTS], value[..., NUM_JOINTS:], self.approach)


class ApproachDistribution(_PredictionDistribution):
    """The ``d_t`` site: where the guarded approach stopped, metres short of the grasp point;
    batch shape ``B``, scalar events."""

    support = constraints.real

    def __init__(self, pred: Prediction | OffsetPrediction, validate_args=None):
        super().__init__(pred, torch.Size([]), validate_args=validate_args)

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        with torch.no_grad():
            return sample(self.pred, self._noise(sample_shape)).approach

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        return approach_log_prob(self.pred, value)


def stability_distribution(pred: Prediction | OffsetPrediction, shift_log_posterior: torch.Tensor | None = None,
                           validate_args=None) -> dist.Bernoulli:
    """The ``s_t`` site: ``Bernoulli(stable_prob)``, probability clamped; batch shape ``B``. With
    an offset, the mixture over the shifts weighted by ``shift_log_posterior (*B, Q)`` (given the
    attempt's other readings: ``ReadingDistribution.shift_log_posterior``; by default the shifts'
    own weights)."""
    if isinstance(pred, OffsetPrediction):
        log_w = pred.log_weights if shift_log_posterior is None else shift_log_posterior
        prob = (torch.softmax(log_w, -1) * pred.pred.stable_prob).sum(-1)
        return dist.Bernoulli(probs=clamp_prob(prob), validate_args=validate_args)
    return dist.Bernoulli(probs=clamp_prob(pred.stable_prob), validate_args=validate_args)
