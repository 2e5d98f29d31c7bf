"""What the learned models predict at relative poses, and the readings they predict.

This is the contract between the GPs (``probgrasp.gp``) and inference (``probgrasp.sensing``,
``probgrasp.model``, ``probgrasp.belief``, ``probgrasp.planning``): inference sees only
``Prediction`` tensors and ``Readings``; it never runs a GP itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

NUM_JOINTS = 6  # flexion joints, probgrasp.sim.hand.FLEX_JOINTS order
NUM_PADS = 7  # tactile pads, probgrasp.sim.hand.PAD_LINKS order
NUM_FINGERS = 3  # joints 2f and 2f+1 belong to finger f; its pads are 1 + 2f and 2 + 2f
READING_SIZE = NUM_JOINTS + NUM_PADS
# The continuous readings in the order of their residual coupling: the approach shortfall, then
# the joints (finger f's proximal at 1 + 2f, its distal at 2 + 2f).
CHAIN_ORDER = ("approach",) + tuple(f"joint_{j}" for j in range(NUM_JOINTS))
CHAIN_SIZE = len(CHAIN_ORDER)
# A finger whose proximal joint ends within this of its limit closed touching nothing.
CLOSED_MARGIN = 0.3  # rad; observed readings are either below 1.0 or above 2.3


@dataclass
class SensorParams:
    """The constants of one grasp type's sensor model (the same for every relative pose).

    * ``joint_df (6,)``: Student-t degrees of freedom of a stopped finger's joints;
    * ``joint_rho (3,)``: per finger, the regression of the distal joint's standardised residual
      on the proximal one's (the distal follows the proximal: their errors are correlated);
    * ``approach_beta (3,)``: per finger, the regression of the proximal joint's standardised
      residual on the approach shortfall's, when the object stopped the approach (a hand that
      stopped later than predicted closes its fingers less: their errors are correlated);
    * ``closed_mean, closed_scale (6,)``: the Normal of a finger closed to its limit;
    * ``tied``: fingers 1 and 2 sense the same (a side grasp of a vertical prism puts them one
      above the other on the same face): finger 2's readings are then finger 1's plus
      ``tie_scale (2,)`` noise, and carry no information of their own;
    * ``approach_df``: Student-t degrees of freedom of the approach shortfall when the object
      stopped the hand; ``free_mean``, ``free_scale``: the Normal of the shortfall when it did not
      (the hand reached the grasp point, or stopped on the table);
    * ``chain``, ``chain_corr (7, 7)`` (optional): the residual coupling of all continuous
      readings, in ``CHAIN_ORDER`` (the approach shortfall, then the six joints): ``chain[i, j]``
      regresses reading ``i``'s standardised residual on reading ``j``'s (``j < i``, strictly
      lower triangular), ``chain_corr`` their correlations (which give the conditional spreads,
      ``probgrasp.sensing``). Absent, the coupling is ``joint_rho`` and ``approach_beta`` alone
      (``coupling()``);
    * ``temperature`` (optional, scalar): the learning rate ``w`` of this type's likelihood: an
      update multiplies the log-likelihood of an attempt's readings by it
      (``probgrasp.gp.tempering``); absent, 1.
    * ``temperature_far``, ``temperature_knee`` (optional; the knee a scalar in metres): an
      attempt that touched and whose likelihood peaks at least ``temperature_knee`` from the
      hand's centre (``|r_hat_xy|``, the peak of ``probgrasp.stretch.find_peak``: a function of
      the readings alone) counts with the rate ``temperature_far`` instead: the models are
      fitted densely about the centre and err more together where the object sat off it
      (``probgrasp.gp.tempering.estimate_far_temperature``); absent, one rate for every attempt.
      ``temperature_far`` may be ``(2,)``: one far rate per outcome, ``STRETCH_OUTCOMES`` (the
      shake test failed, it held).
    * ``offset_scale`` (optional, ``(2,)`` metres): the spread of a pose error shared by all of
      an attempt's readings, along the hand frame's x and y: the readings come from the models
      at ``r + delta``, ``delta ~ Normal(0, diag(offset_scale^2))``, integrated out
      (``OffsetPrediction``, ``offset_rule``); absent or zero, none.
    * ``offset_knee`` (optional, scalar metres): with it the offset grows with the distance of
      the grasp from the object, ``offset_scale * min(1, |r_xy| / offset_knee)`` at ``r``
      (``shifted_poses``): where the hand meets the object centred the GPs are fitted densely
      and err little, where a finger catches an edge they err most; absent or zero, the scale
      is the same at every pose.
    * ``stretch`` (optional, ``(3,)`` or ``(2, 3)``): the likelihood of an attempt that touched is
      read at ``r_hat + (r - r_hat) / stretch`` (``probgrasp.stretch``: as wide as ``stretch``
      times its own along the hand frame's x, y and theta about its peak ``r_hat``); ``(2, 3)``:
      one row per outcome, ``STRETCH_OUTCOMES`` (the shake test failed, it held); absent, not
      stretched.
    """

    joint_df: torch.Tensor
    joint_rho: torch.Tensor
    approach_beta: torch.Tensor
    closed_mean: torch.Tensor
    closed_scale: torch.Tensor
    tied: bool
    tie_scale: torch.Tensor
    approach_df: torch.Tensor
    free_mean: torch.Tensor
    free_scale: torch.Tensor
    chain: torch.Tensor | None = None
    chain_corr: torch.Tensor | None = None
    temperature: torch.Tensor | None = None
    offset_scale: torch.Tensor | None = None
    offset_knee: torch.Tensor | None = None
    stretch: torch.Tensor | None = None
    temperature_far: torch.Tensor | None = None
    temperature_knee: torch.Tensor | None = None

    @property
    def has_offset(self) -> bool:
        """Whether the readings share a pose offset (``offset_scale`` present and not zero)."""
        return self.offset_scale is not None and bool((self.offset_scale > 0).any())

    def to(self, dtype: torch.dtype) -> "SensorParams":
        return SensorParams(**{f.name: (v.to(dtype) if isinstance(v := getattr(self, f.name), torch.Tensor) else v) for f in fields(self)})

    def coupling(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(chain, chain_corr)``, both ``(7, 7)``: the fitted ones, or those that
        ``joint_rho`` and ``approach_beta`` alone make (each finger's distal on its proximal,
        each proximal on the approach)."""
        if self.chain is not None:
            return self.chain, self.chain_corr
        b = torch.zeros(CHAIN_SIZE, CHAIN_SIZE, dtype=self.joint_rho.dtype)
        for f in range(NUM_FINGERS):
            b[1 + 2 * f, 0] = self.approach_beta[f]
            b[2 + 2 * f, 1 + 2 * f] = self.joint_rho[f]
        return b, torch.eye(CHAIN_SIZE, dtype=b.dtype) + b + b.T


@dataclass
class Prediction:
    """Predictive distributions at a batch of relative poses ``r`` of one grasp type, every
    tensor field ``(*B, ...)``; ``params`` holds the type's constants.

    A finger either closes to its limit touching nothing, or is stopped (by contact, or
    jammed); its readings are a mixture of the two regimes:

    * ``closed_prob (*B, 3)``: probability that finger ``f`` closed to its limit (its joints
      then ``~ Normal(params.closed_mean, params.closed_scale)`` and its pads touch nothing);
    * ``joint_mean``, ``joint_scale (*B, 6)``: the Student-t of a stopped finger's joints: GP
      mean, scale ``sqrt(GP variance + learned noise)``;
    * ``pad_prob (*B, 7)``: probability that each pad touches; for a finger's pads, given that
      the finger was stopped (a closed finger touches nothing); for the palm, unconditional;
    * ``approach_free_prob (*B,)``: probability that the object did not stop the approach;
      ``approach_mean``, ``approach_scale (*B,)``: the Student-t of the shortfall (metres) when
      it did;
    * ``stable_prob (*B,)``: probability that the shake test holds;
    * ``epsilon_mean``, ``epsilon_var (*B,)``: the Ferrari-Canny epsilon regression.

    A model asked for some heads only (``models.predict(r, type, heads=...)``) leaves the others
    ``None``.
    """

    params: SensorParams
    closed_prob: torch.Tensor | None = None
    joint_mean: torch.Tensor | None = None
    joint_scale: torch.Tensor | None = None
    pad_prob: torch.Tensor | None = None
    approach_free_prob: torch.Tensor | None = None
    approach_mean: torch.Tensor | None = None
    approach_scale: torch.Tensor | None = None
    stable_prob: torch.Tensor | None = None
    epsilon_mean: torch.Tensor | None = None
    epsilon_var: torch.Tensor | None = None

    TENSORS = ("closed_prob", "joint_mean", "joint_scale", "pad_prob", "approach_free_prob", "approach_mean", "approach_scale",
               "stable_prob", "epsilon_mean", "epsilon_var")

    @property
    def batch_shape(self) -> torch.Size:
        for name in ("stable_prob", "approach_free_prob", "approach_mean", "epsilon_mean"):  # (*B,) fields
            if getattr(self, name) is not None:
                return getattr(self, name).shape
        return next(t for t in (self.closed_prob, self.joint_mean, self.pad_prob) if t is not None).shape[:-1]

    def map(self, fn) -> "Prediction":
        """Apply ``fn`` to every tensor field (indexing, reshaping, moving); ``params`` stay."""
        return Prediction(self.params, **{n: (None if (t := getattr(self, n)) is None else fn(t)) for n in self.TENSORS})

    def to(self, dtype: torch.dtype) -> "Prediction":
        out = self.map(lambda t: t.to(dtype))
        out.params = self.params.to(dtype)
        return out

    @classmethod
    def cat(cls, parts: list["Prediction"], dim: int = 0) -> "Prediction":
        """Concatenate predictions of the same grasp type along a batch dimension."""
        first = parts[0]
        return cls(first.params, **{n: (None if getattr(first, n) is None else torch.cat([getattr(p, n) for p in parts], dim))
                                    for n in cls.TENSORS})


# The 3-point Gauss-Hermite rule of a standard normal (exact for polynomials up to degree 5).
OFFSET_NODES = (-math.sqrt(3.0), 0.0, math.sqrt(3.0))
OFFSET_WEIGHTS = (1 / 6, 2 / 3, 1 / 6)


def offset_rule(params: SensorParams) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The shifts ``(Q, 3)`` of the relative pose and their log-weights ``(Q,)`` that integrate
    ``params.offset_scale`` out: the product of the 3-point rule over each axis with a nonzero
    scale (``Q = 3`` for one, 9 for two); ``None`` without an offset."""
    if not params.has_offset:
        return None
    scale = params.offset_scale
    nodes = torch.tensor(OFFSET_NODES, dtype=torch.float64)
    log_w = torch.tensor(OFFSET_WEIGHTS, dtype=torch.float64).log()
    zero = torch.zeros(1, dtype=torch.float64)
    (x, wx), (y, wy) = [(nodes * float(s), log_w) if float(s) > 0 else (zero, zero) for s in scale]
    gx, gy = torch.meshgrid(x, y, indexing="ij")
    return torch.stack([gx, gy, torch.zeros_like(gx)], -1).reshape(-1, 3), (wx[:, None] + wy[None, :]).reshape(-1)


def shifted_poses(r: torch.Tensor, params: SensorParams) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The relative poses ``(*B, Q, 3)`` at which an attempt's readings are scored under the
    pose offset of ``params``, for poses ``r (*B, 3)``, and the shifts' log-weights ``(Q,)``:
    ``offset_rule``'s shifts, scaled at each pose by ``min(1, |r_xy| / offset_knee)`` where the
    offset has a knee; ``None`` without an offset."""
    rule = offset_rule(params)
    if rule is None:
        return None
    shifts, log_w = rule[0].to(r.dtype), rule[1]
    knee = params.offset_knee
    if knee is None or float(knee) <= 0:
        return r[..., None, :] + shifts, log_w
    ramp = (r[..., :2].norm(dim=-1) / float(knee)).clamp(max=1.0)  # (*B,)
    return r[..., None, :] + ramp[..., None, None] * shifts, log_w


@dataclass
class OffsetPrediction:
    """An attempt's prediction under a pose error shared by all its readings
    (``SensorParams.offset_scale``): ``pred`` at the ``Q`` shifted relative poses
    ``r + delta_q``, batch ``(*B, Q)``, and the shifts' ``log_weights (Q,)``. The readings'
    density is the mixture ``sum_q w_q p(z | r + delta_q)`` (``probgrasp.sensing``); the batch
    shape is ``B``, and ``map(fn)`` may index or expand ``B`` (the leading dimensions).
    ``stable_prob`` and ``epsilon_mean`` read as their mixtures over the shifts."""

    pred: Prediction
    log_weights: torch.Tensor

    @property
    def params(self) -> SensorParams:
        return self.pred.params

    @property
    def batch_shape(self) -> torch.Size:
        return self.pred.batch_shape[:-1]

    def _mixed(self, t: torch.Tensor | None) -> torch.Tensor | None:
        return None if t is None else t @ self.log_weights.exp().to(t.dtype)

    @property
    def stable_prob(self) -> torch.Tensor | None:
        return self._mixed(self.pred.stable_prob)

    @property
    def epsilon_mean(self) -> torch.Tensor | None:
        return self._mixed(self.pred.epsilon_mean)

    def map(self, fn) -> "OffsetPrediction":
        return OffsetPrediction(self.pred.map(fn), self.log_weights)

    def to(self, dtype: torch.dtype) -> "OffsetPrediction":
        return OffsetPrediction(self.pred.to(dtype), self.log_weights.to(dtype))


@dataclass
class Readings:
    """Sensor readings of one attempt, as tensors: ``joint_angles (*B, 6)``, ``pads (*B, 7)``
    (0./1.), ``approach (*B,)`` (metres short of the grasp point where the guarded approach
    stopped) and the shake-test outcome ``stable (*B,)`` (0./1.).

    Construction checks (one vectorised pass, so simulated batches of readings stay cheap):
    real floating tensors (numbers and sequences are converted, to float64), those widths and
    a common batch shape ``B``, finite joint angles and approach, pads and stable exactly 0 or
    1. Anything else raises ``TypeError`` or ``ValueError`` naming the field.
    """

    joint_angles: torch.Tensor
    pads: torch.Tensor
    approach: torch.Tensor
    stable: torch.Tensor

    def __post_init__(self) -> None:
        for name in ("joint_angles", "pads", "approach", "stable"):
            setattr(self, name, _reading_tensor(getattr(self, name), f"Readings.{name}"))
        j, p, a, s = self.joint_angles, self.pads, self.approach, self.stable
        if j.shape[-1:] != (NUM_JOINTS,):
            raise ValueError(f"Readings.joint_angles must hold {NUM_JOINTS} joint angles (shape (*B, {NUM_JOINTS})), got shape {tuple(j.shape)}")
        if p.shape[-1:] != (NUM_PADS,):
            raise ValueError(f"Readings.pads must hold {NUM_PADS} pad contacts (shape (*B, {NUM_PADS})), got shape {tuple(p.shape)}")
        if not j.shape[:-1] == p.shape[:-1] == a.shape == s.shape:
            raise ValueError(f"Readings need one batch shape B: joint_angles (*B, {NUM_JOINTS}), pads (*B, {NUM_PADS}), approach (*B,), "
                             f"stable (*B,); got {tuple(j.shape)}, {tuple(p.shape)}, {tuple(a.shape)} and {tuple(s.shape)}")
        for name, t in (("joint_angles", j), ("approach", a)):
            if not torch.isfinite(t).all():
                raise ValueError(f"Readings.{name} must be finite (no NaN or inf), got {t.tolist() if t.numel() <= 12 else 'NaN or inf among them'}")
        for name, t in (("pads", p), ("stable", s)):
            if not ((t == 0) | (t == 1)).all():
                raise ValueError(f"Readings.{name} must be 0 or 1, got {t.tolist() if t.numel() <= 12 else 'other values'}")

    @classmethod
    def from_result(cls, result, dtype: torch.dtype = torch.float64) -> "Readings":
        """From a ``GraspResult`` (or anything with ``joint_angles``, ``pad_contacts``,
        ``approach_shortfall`` and ``stable``).

        NaN, infinite or wrongly sized readings, pads or a ``stable`` that is not a boolean
        raise ``ValueError``/``TypeError``.
        """
        missing = [k for k in ("joint_angles", "pad_contacts", "approach_shortfall", "stable") if not hasattr(result, k)]
        if missing:
            raise TypeError(f"readings must be Readings or a GraspResult; {type(result).__name__} has no {', '.join(missing)}")
        for name, values in (("pad_contacts", result.pad_contacts), ("stable", [result.stable])):
            if isinstance(values, (str, bytes)) or not all(isinstance(b, (bool, int)) or getattr(b, "dtype", None) == bool for b in values):
                raise TypeError(f"{type(result).__name__}.{name} must be booleans, got {values!r}")
        joints = _reading_tensor(result.joint_angles, "joint_angles", dtype)
        pads = torch.as_tensor([float(b) for b in result.pad_contacts], dtype=dtype)
        approach = _reading_tensor(result.approach_shortfall, "approach_shortfall", dtype)
        return cls(joints, pads, approach, torch.tensor(float(result.stable), dtype=dtype))

    def vector(self) -> torch.Tensor:
        """``(*B, 13)``: joint angles then pads, the value of a ``z_t`` site."""
        return torch.cat([self.joint_angles, self.pads], dim=-1)

    def map(self, fn) -> "Readings":
        return Readings(fn(self.joint_angles), fn(self.pads), fn(self.approach), fn(self.stable))


def _reading_tensor(value, name: str, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if not value.is_floating_point():
            if value.dtype == torch.bool or value.is_complex():
                raise TypeError(f"{name} must be a real tensor, got dtype {value.dtype}")
            value = value.to(dtype)
        return value
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise TypeError(f"{name} must be a tensor or a sequence of numbers, got {type(value).__name__}: {value!r}")
    try:
        return torch.as_tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a tensor or a sequence of numbers, got {value!r}") from e
