"""What the learned models predict at relative poses, and the readings they predict.

This is the contract between the GPs (``probgrasp.gp``) and the likelihood
(``probgrasp.likelihood``), which the Pyro model, inference and the planners call: they see only
``Prediction`` tensors and ``Readings``; they never run a GP themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

NUM_JOINTS = 6  # flexion joints, probgrasp.sim.hand.FLEX_JOINTS order
NUM_PADS = 7  # tactile pads, probgrasp.sim.hand.PAD_LINKS order
NUM_FINGERS = 3  # joints 2f and 2f+1 belong to finger f; its pads are 1 + 2f and 2 + 2f
READING_SIZE = NUM_JOINTS + NUM_PADS
# The continuous readings, in the order the likelihood stacks them: the approach shortfall, then
# the joints (finger f's proximal at 1 + 2f, its distal at 2 + 2f).
CONTINUOUS_READINGS = ("approach",) + tuple(f"joint_{j}" for j in range(NUM_JOINTS))
NUM_CONTINUOUS = len(CONTINUOUS_READINGS)
# The readings the hand can produce (an update refuses others: ``probgrasp.model.check_readings``).
# Joint angles are as measured, in [-pi, pi] (the World protocol's range), not within the joints'
# limits: an object pushes a finger back beyond them (PyBullet's limits are soft: a distal joint
# reads down to -0.74 rad against its limit 0 in 0.9% of the report seed's attempts).
JOINT_RANGE = (-math.pi, math.pi)  # rad
# The approach shortfall is PREGRASP_DISTANCE (0.3 m) less the depth reached, which lies between
# -PREGRASP_DISTANCE (a hand started further back) less the table backoff, and PREGRASP_DISTANCE.
APPROACH_SHORTFALL_RANGE = (-0.01, 0.7)  # m
# A finger whose proximal joint ends within this of its limit closed touching nothing.
CLOSED_MARGIN = 0.3  # rad; observed readings are either below 1.0 or above 2.3
APPROACH_BAND_SCALES = 4.0  # a shortfall within this many free_scale of free_mean reads as a free approach ...
MIN_APPROACH_BAND = 1e-3  # m ... and within at least 1 mm


def free_band(free_scale) -> float:
    """Half-width (m) about the free approach's mean within which a shortfall reads as free."""
    return max(APPROACH_BAND_SCALES * float(free_scale), MIN_APPROACH_BAND)


@dataclass
class SensorParams:
    """The constants of one grasp type's sensor model (the same for every relative pose), fitted
    with the GPs on the training data (``probgrasp.gp.models``).

    * ``joint_df (6,)``, ``approach_df``: the degrees of freedom of each continuous reading's
      heavy-tailed marginal (a warped Gaussian close to Student's t: ``probgrasp.gp.warping``);
    * ``closed_mean, closed_scale (6,)``: the Normal of a finger closed to its limit;
    * ``tied``: fingers 1 and 2 sense the same (a side grasp of a vertical prism puts them one
      above the other on the same face): finger 2's readings are then finger 1's plus
      ``tie_scale (2,)`` noise, and carry no information of their own;
    * ``free_mean``, ``free_scale``: the Normal of the approach shortfall when the object did not
      stop the hand (it reached the grasp point, or stopped on the table). Which regime an
      attempt was in is read off its shortfall (``approach_stopped``), in training and in use;
    * ``reading_corr (7, 7)``: the correlation of the continuous readings' warped residuals
      within one attempt, in ``CONTINUOUS_READINGS`` (the approach stop, then the six joints), over the
      training grasps where both readings of a pair are present (positive definite).
    """

    joint_df: torch.Tensor
    approach_df: torch.Tensor
    closed_mean: torch.Tensor
    closed_scale: torch.Tensor
    tied: bool
    tie_scale: torch.Tensor
    free_mean: torch.Tensor
    free_scale: torch.Tensor
    reading_corr: torch.Tensor

    def to(self, dtype: torch.dtype) -> "SensorParams":
        return SensorParams(**{f.name: (v.to(dtype) if isinstance(v := getattr(self, f.name), torch.Tensor) else v) for f in fields(self)})

    @property
    def continuous_df(self) -> torch.Tensor:
        """``(7,)``: the degrees of freedom of the continuous readings in ``CONTINUOUS_READINGS``."""
        return torch.cat([self.approach_df.reshape(1), self.joint_df])

    @property
    def free_band(self) -> float:
        """Half-width (m) about ``free_mean`` within which a shortfall reads as a free approach."""
        return free_band(self.free_scale)

    def approach_stopped(self, shortfall: torch.Tensor) -> torch.Tensor:
        """Booleans ``(...)``: the object stopped the approach (the shortfall lies outside the
        free approach's band)."""
        return (shortfall - self.free_mean).abs() > self.free_band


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
