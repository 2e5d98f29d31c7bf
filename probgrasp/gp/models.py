"""The learned models of one object: stability and sensor readings per grasp type.

For each grasp type (``"side"``, ``"top"``) seven batched SVGPs share the input encoding
``features(r, symmetry)``; their structure follows the hand:

* ``closed``: 3 outputs, Bernoulli-probit: did finger ``f`` close to its limit (touching
  nothing)? A finger's readings are bimodal, either near the limit or wherever contact stopped
  it, and a single smooth GP through both regimes would be wrong in both;
* ``joints``: 6 outputs, Student-t likelihood (learned scale and degrees of freedom per joint),
  each joint trained only on the grasps where its finger was stopped;
* ``pads``: 7 outputs, Bernoulli-probit; a finger's two pads trained only on the grasps where
  that finger was stopped (a closed finger touches nothing: its pads carry no evidence beyond
  its joints), the palm on all;
* ``approach_free``: 1 output, Bernoulli-probit: the guarded approach was not stopped by the
  object (it reached the grasp point, or stopped on the table);
* ``approach``: 1 output, Student-t: where the object stopped the approach (the shortfall, in
  units of ``APPROACH_SCALE``), trained on the grasps it stopped;
* ``stable``: 1 output, Bernoulli-probit on the shake-test outcome;
* ``epsilon``: 1 output, Gaussian (the Ferrari-Canny epsilon regression).

Constants fitted beside the GPs (``SensorParams``): the closed-finger and free-approach Normals,
whether fingers 1 and 2 are *tied* (sense the same in this grasp type's data), each continuous
reading's scale factor and degrees of freedom of its heavy-tailed marginal (a warped Gaussian,
``probgrasp.gp.warping``; ``fit_noise_shape``), and the correlation of the continuous readings'
warped residuals within an attempt (``fit_correlations``). What attempts share across relative
poses and how much to believe the likelihood are not the learned models' business: they are
fitted on simulated episodes by the recipe and read by ``probgrasp.likelihood``.

``LearnedGraspModels.predict(r, grasp_type, heads=...)`` runs the fused fast path
(``FastSVGP``) over any batch shape, in chunks so that memory stays bounded, for the heads asked
for (all by default). ``predict_with_model`` gives the same numbers through the GPyTorch model
calls (used to check the fast path and as the unbatched baseline).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from probgrasp.gp import warping
from probgrasp.gp.dataset import APPROACH_STOPS, GraspDataset
from probgrasp.gp.prediction import CLOSED_MARGIN, NUM_CONTINUOUS, NUM_FINGERS, NUM_JOINTS, NUM_PADS, Prediction, SensorParams, free_band
from probgrasp.gp.svgp import BatchSVGP, FastSVGP, fit_svgp, make_likelihood, model_predict
from probgrasp.sim.hand import DISTAL_LIMIT, PROXIMAL_LIMIT

POSITION_SCALE = 0.04  # m; positions enter the GPs as x / POSITION_SCALE
APPROACH_SCALE = 0.01  # m; the approach shortfall is learned in centimetres
HEADS = ("closed", "joints", "pads", "stable", "epsilon", "approach_free", "approach", "joint_logscale", "approach_logscale")
# Each continuous reading's noise scale varies with the pose (heteroscedastic): a companion GP of
# its log absolute standardised residual rescales it, predicted whenever the reading is.
COMPANIONS = {"joints": "joint_logscale", "approach": "approach_logscale"}
LOGSCALE_DELTA = 0.1  # the regression target is log(|residual| + delta): finite at zero residuals
SENSOR_HEADS = ("closed", "joints", "pads", "approach_free", "approach")
STABILITY_HEADS = ("stable",)
HEAD_OUTPUTS = {"closed": NUM_FINGERS, "joints": NUM_JOINTS, "pads": NUM_PADS, "stable": 1, "epsilon": 1, "approach_free": 1, "approach": 1,
                "joint_logscale": NUM_JOINTS, "approach_logscale": 1}
HEAD_LIKELIHOOD = {"closed": "bernoulli", "joints": "studentt", "pads": "bernoulli", "stable": "bernoulli", "epsilon": "gaussian",
                   "joint_logscale": "gaussian", "approach_logscale": "gaussian",
                   "approach_free": "bernoulli", "approach": "studentt"}
MIN_CLOSED_SCALE = 0.005  # rad, floor on the spread of readings at the limit
MIN_FREE_SCALE = 5e-4  # m, floor on the spread of a free approach's shortfall
TIE_TOLERANCE = 0.02  # rad: fingers 1 and 2 agree when both joints are this close and the pads equal
TIE_FRACTION = 0.97  # ... in at least this fraction of the data: they are tied
MIN_TIE_SCALE = 1e-3  # rad
MIN_PAIRS = 20  # fewer grasps with both readings present: no correlation is estimated
MIN_EIGEN = 0.05  # floor on the residual correlation matrix's eigenvalues
# The continuous readings' heads, in NUM_CONTINUOUS order (the approach stop, then the joints).
CONTINUOUS_HEADS = ("approach", "joints")


def features(r: torch.Tensor, symmetry: int = 1) -> torch.Tensor:
    """``(..., 3)`` relative poses -> GP inputs ``(x/s, y/s, cos k theta, sin k theta)``.

    ``symmetry = k``: the object looks the same after a turn of ``2 pi / k`` (box: 2), so the
    models are periodic in ``k theta``; ``k = 0`` for an object of full rotational symmetry
    (cylinder): the inputs are then ``(x/s, y/s)`` only.
    """
    if r.shape[-1] != 3:
        raise ValueError(f"relative poses must have shape (..., 3), got {tuple(r.shape)}")
    position = [r[..., 0] / POSITION_SCALE, r[..., 1] / POSITION_SCALE]
    if symmetry == 0:
        return torch.stack(position, dim=-1)
    angle = symmetry * r[..., 2]
    return torch.stack(position + [torch.cos(angle), torch.sin(angle)], dim=-1)


def feature_dim(symmetry: int) -> int:
    return 2 if symmetry == 0 else 4


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of one grasp type's models (stored in the checkpoint and sidecar).
    ``symmetry``: the object's rotational symmetry order (``features``)."""

    num_inducing: int = 32
    iterations: int = 400
    lr: float = 0.03
    symmetry: int = 1

    def __post_init__(self):
        if not (isinstance(self.symmetry, int) and self.symmetry >= 0):
            raise ValueError(f"symmetry must be a non-negative int (0: full rotational symmetry), got {self.symmetry!r}")


def _probit(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """``P(y = 1) = Phi(mean / sqrt(1 + var))``: the Bernoulli-probit marginal."""
    return 0.5 * (1.0 + torch.erf(mean / torch.sqrt(2.0 * (1.0 + var))))


def closed_fingers(joint_angles: torch.Tensor) -> torch.Tensor:
    """``(n, 6)`` readings -> ``(n, 3)`` booleans: finger closed to its limit."""
    return joint_angles[:, 0::2] > PROXIMAL_LIMIT - CLOSED_MARGIN


def finger_pad_mask(stopped: torch.Tensor) -> torch.Tensor:
    """``(n, 3)`` stopped fingers -> ``(n, 7)``: which pad readings each pad GP learns from (the
    palm from every grasp, a finger's pads where that finger was stopped)."""
    return torch.cat([torch.ones_like(stopped[:, :1]), stopped.repeat_interleave(2, dim=1)], dim=1)


def _head_slices() -> dict[str, slice]:
    out, start = {}, 0
    for head in HEADS:
        out[head] = slice(start, start + HEAD_OUTPUTS[head])
        start += HEAD_OUTPUTS[head]
    return out


HEAD_SLICES = _head_slices()


def tie_statistics(joints: torch.Tensor, pads: torch.Tensor) -> tuple[bool, torch.Tensor]:
    """Whether fingers 1 and 2 are tied in this data (``joints (n, 6)``, ``pads (n, 7)``), and
    the spread of their joints' differences ``(2,)`` (median absolute deviation, floored)."""
    diff = joints[:, 2:4] - joints[:, 0:2]
    agree = (diff.abs() < TIE_TOLERANCE).all(1) & (pads[:, 3:5] == pads[:, 1:3]).all(1)
    tied = bool(agree.double().mean() >= TIE_FRACTION)
    scale = (1.4826 * (diff - diff.median(0).values).abs().median(0).values).clamp_min(MIN_TIE_SCALE)
    return tied, scale


def approach_regime(shortfall: torch.Tensor, approach_stop: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The free approach's Normal ``(free_mean, free_scale)`` from the grasps the object did not
    stop (``approach_stop``, ``APPROACH_STOPS`` codes), and which grasps the object stopped *as the
    readings say* (``SensorParams.approach_stopped``: outside the free band), the rule inference
    reads an attempt by: ``(n,)`` booleans."""
    by_object = approach_stop == APPROACH_STOPS.index("object")
    free = shortfall[~by_object]
    free_mean = free.mean() if len(free) else torch.tensor(0.0, dtype=torch.float64)
    free_scale = (free.std() if len(free) > 1 else torch.tensor(0.0, dtype=torch.float64)).clamp_min(MIN_FREE_SCALE)
    band = free_band(free_scale)
    return free_mean, free_scale, (shortfall - free_mean).abs() > band


def reading_correlation(z: torch.Tensor, present: torch.Tensor, exclude: tuple[int, ...] = ()) -> torch.Tensor:
    """``(7, 7)``: the correlation of the continuous readings' warped residuals ``z (n, 7)``
    (``NUM_CONTINUOUS`` order) over the grasps where both of a pair are present
    (``present (n, 7)``); a pair with fewer than ``MIN_PAIRS`` such grasps, or a reading in
    ``exclude`` (finger 2's joints where fingers 1 and 2 are tied), gets 0. Made positive
    definite: eigenvalues floored at ``MIN_EIGEN``, unit diagonal."""
    e = torch.where(present, z, 0.0)
    p = present.to(e.dtype)
    both = p.T @ p  # pair counts
    cross = e.T @ e
    sq = (e * e).T @ p  # sq[j, k]: sum of z_j^2 where j and k are present
    corr = cross / (sq * sq.T).sqrt().clamp_min(1e-12)
    keep = torch.ones(NUM_CONTINUOUS, dtype=torch.bool)
    keep[list(exclude)] = False
    corr = torch.where((both >= MIN_PAIRS) & keep[:, None] & keep[None, :], corr, 0.0)
    corr.fill_diagonal_(1.0)
    values, vectors = torch.linalg.eigh(corr)
    corr = vectors @ torch.diag(values.clamp_min(MIN_EIGEN)) @ vectors.T
    d = corr.diagonal().sqrt()
    return corr / (d[:, None] * d[None, :])


class GraspTypeModels:
    """The heads of one grasp type, its sensor constants, and the fused fast predictor."""

    def __init__(self, heads: dict[str, tuple[BatchSVGP, object]], constants: dict, config: TrainConfig):
        self.heads = heads
        self.constants = {k: (v.to(torch.float64) if isinstance(v, torch.Tensor) else v) for k, v in constants.items()}
        self.config = config
        self.refresh()

    @property
    def symmetry(self) -> int:
        return self.config.symmetry

    def refresh(self, dtype: torch.dtype = torch.float32) -> None:
        """Rebuild the fast predictor from the GPyTorch modules (after training or loading),
        predicting in ``dtype``."""
        self.fast = FastSVGP.concat([FastSVGP(self.heads[h][0], dtype=dtype) for h in HEADS])
        self._selected: dict[tuple[str, ...], FastSVGP] = {}
        joints, approach = self.heads["joints"][1], self.heads["approach"][1]
        self.joint_noise = joints.noise.detach().reshape(NUM_JOINTS).to(torch.float64)
        self.approach_noise = approach.noise.detach().reshape(()).to(torch.float64)
        self.epsilon_noise = self.heads["epsilon"][1].noise.detach().reshape(()).to(torch.float64)
        c = self.constants
        default_df = torch.full((NUM_JOINTS,), 5.0, dtype=torch.float64)
        self.params = SensorParams(
            joint_df=c.get("joint_df", default_df), approach_df=c.get("approach_df", torch.tensor(5.0, dtype=torch.float64)),
            closed_mean=c["closed_mean"], closed_scale=c["closed_scale"], tied=bool(c["tied"]), tie_scale=c["tie_scale"],
            free_mean=c["free_mean"], free_scale=c["free_scale"],
            reading_corr=c.get("reading_corr", torch.eye(NUM_CONTINUOUS, dtype=torch.float64)))

    @classmethod
    def fit(cls, data: GraspDataset, config: TrainConfig = TrainConfig(), seed: int = 0, progress: bool = False) -> "GraspTypeModels":
        x = features(torch.as_tensor(data.relative, dtype=torch.float64), config.symmetry)
        joints = torch.as_tensor(data.joint_angles, dtype=torch.float64)
        pads = torch.as_tensor(data.pads, dtype=torch.float64)
        closed = closed_fingers(joints)  # (n, 3)
        closed_joint = closed.repeat_interleave(2, dim=1)  # (n, 6)
        if not (~closed).any(0).all():
            raise ValueError("every finger needs grasps in which it was stopped by contact; widen or enlarge the data")
        counts = closed_joint.sum(0).clamp_min(1)
        closed_mean = torch.where(closed_joint, joints, 0.0).sum(0) / counts
        closed_var = torch.where(closed_joint, (joints - closed_mean) ** 2, 0.0).sum(0) / counts
        defaults = torch.tensor([PROXIMAL_LIMIT, DISTAL_LIMIT] * NUM_FINGERS, dtype=torch.float64)
        closed_mean = torch.where(closed_joint.any(0), closed_mean, defaults)
        shortfall = torch.as_tensor(data.approach_shortfall, dtype=torch.float64)
        free_mean, free_scale, by_object = approach_regime(shortfall, torch.as_tensor(data.approach_stop))
        if not by_object.any():
            raise ValueError("the approach model needs grasps in which the object stopped the approach; widen or enlarge the data")
        tied, tie_scale = tie_statistics(joints, pads)
        targets = {
            "closed": (closed.T.to(torch.float64), None),
            "joints": (joints.T, ~closed_joint.T),
            "pads": (pads.T, finger_pad_mask(~closed).T),
            "stable": (torch.as_tensor(data.stable[None], dtype=torch.float64), None),
            "epsilon": (torch.as_tensor(data.epsilon[None], dtype=torch.float64), None),
            "approach_free": ((~by_object)[None].to(torch.float64), None),
            "approach": ((shortfall / APPROACH_SCALE)[None], by_object[None]),
        }
        heads = {}

        def fit_head(k: int, head: str) -> None:
            y, mask = targets[head]
            model, likelihood, _ = fit_svgp(x, y, HEAD_LIKELIHOOD[head], num_inducing=config.num_inducing, iterations=config.iterations,
                                            lr=config.lr, seed=seed + k, mask=mask, progress=progress, desc=head)
            heads[head] = (model, likelihood)

        for k, head in enumerate(HEADS):
            if head in COMPANIONS.values():
                continue
            fit_head(k, head)
        # The companions: log |standardised residual| of the (homoscedastic) fit, in sample.
        centres = {}
        for head, companion in COMPANIONS.items():
            (model, likelihood), (y, mask) = heads[head], targets[head]
            mean, var = FastSVGP(model, dtype=torch.float64).predict(x)
            residual = (y - mean) / (var + likelihood.noise.detach().reshape(-1, 1)).sqrt()
            log_abs = torch.log(residual.abs() + LOGSCALE_DELTA)
            targets[companion] = (log_abs, mask)
            centres[companion] = torch.stack([log_abs[o][mask[o]].mean() for o in range(len(log_abs))])
            fit_head(HEADS.index(companion), companion)
        constants = {"closed_mean": closed_mean, "closed_scale": closed_var.sqrt().clamp_min(MIN_CLOSED_SCALE), "tied": tied,
                     "tie_scale": tie_scale, "free_mean": free_mean, "free_scale": free_scale,
                     "joint_logscale_centre": centres["joint_logscale"], "approach_logscale_centre": centres["approach_logscale"].reshape(())}
        models = cls(heads, constants, config)
        models.fit_constants(data)
        return models

    def _residuals(self, data: GraspDataset) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised residuals ``(n, 7)`` of the continuous readings on ``data`` (``NUM_CONTINUOUS``
        order) under the current heads and scales, and where each is present ``(n, 7)``."""
        x = features(torch.as_tensor(data.relative, dtype=torch.float64), self.config.symmetry)
        joints = torch.as_tensor(data.joint_angles, dtype=torch.float64)
        shortfall = torch.as_tensor(data.approach_shortfall, dtype=torch.float64)
        pred = self.predict_flat(x, CONTINUOUS_HEADS)
        e = torch.cat([((shortfall - pred.approach_mean) / pred.approach_scale)[:, None], (joints - pred.joint_mean) / pred.joint_scale], 1)
        stopped = (~closed_fingers(joints)).repeat_interleave(2, dim=1)
        present = torch.cat([self.params.approach_stopped(shortfall)[:, None], stopped], 1)
        return e, present

    def fit_constants(self, data: GraspDataset) -> None:
        """Fit, on (training) data with the trained heads, each continuous reading's marginal
        (``fit_noise_shape``) and then their correlation within an attempt (``fit_correlations``)."""
        self.fit_noise_shape(data)
        self.fit_correlations(data)

    def fit_noise_shape(self, data: GraspDataset) -> None:
        """Refit the spread and tails of each continuous reading's marginal on its standardised
        residuals: a scale factor and the degrees of freedom of the warped Gaussian per joint and
        for the approach shortfall, by maximum likelihood on a grid (``warping.fit_shape``). The
        variational fit leaves the scales too wide once the pose-dependent noise rescales them
        (held-out residuals had an RMS of half a scale, the joints' 95% intervals held 99%)."""
        for key in ("joint_scale_factor", "joint_df", "approach_scale_factor", "approach_df"):
            self.constants.pop(key, None)
        self.refresh()
        e, present = self._residuals(data)
        shapes = [warping.fit_shape(e[present[:, c], c]) for c in range(NUM_CONTINUOUS)]
        self.constants["approach_scale_factor"] = torch.tensor(shapes[0][0], dtype=torch.float64)
        self.constants["approach_df"] = torch.tensor(shapes[0][1], dtype=torch.float64)
        self.constants["joint_scale_factor"] = torch.tensor([k for k, _ in shapes[1:]], dtype=torch.float64)
        self.constants["joint_df"] = torch.tensor([df for _, df in shapes[1:]], dtype=torch.float64)
        self.refresh()

    def fit_correlations(self, data: GraspDataset) -> None:
        """The correlation of the continuous readings' warped residuals within an attempt, on
        (training) data with the trained heads (``reading_correlation``; finger 2's joints take
        no part where fingers 1 and 2 are tied)."""
        e, present = self._residuals(data)
        z = warping.warp(e, self.params.continuous_df)
        self.constants["reading_corr"] = reading_correlation(z, present, exclude=(3, 4) if self.constants["tied"] else ())
        self.refresh()

    @staticmethod
    def _with_companions(heads: tuple[str, ...]) -> tuple[str, ...]:
        """``heads`` less the noise-scale companions, then the companions of those that have one
        (and any asked for): the companions last, whose variances ``predict_flat`` leaves out."""
        companions = set(COMPANIONS.values())
        base = tuple(h for h in heads if h not in companions)
        return base + tuple(c for c in COMPANIONS.values() if c in heads or any(COMPANIONS.get(h) == c for h in base))

    def _fast(self, heads: tuple[str, ...], skip: frozenset = frozenset()) -> tuple[FastSVGP, torch.Tensor]:
        """The fast predictor of ``heads``' outputs less ``skip`` (``(head, output)`` pairs), and
        where those outputs sit among all of ``heads``' outputs ``(O',)``."""
        key = (heads, skip)
        if key not in self._selected:
            rows, kept, start = [], [], 0
            for h in heads:
                for o in range(HEAD_OUTPUTS[h]):
                    if (h, o) not in skip:
                        rows.append(HEAD_SLICES[h].start + o)
                        kept.append(start + o)
                start += HEAD_OUTPUTS[h]
            fast = self.fast if (heads == HEADS and not skip) else self.fast.select(torch.tensor(rows))
            self._selected[key] = (fast, torch.tensor(kept))
        return self._selected[key]

    def _assemble(self, mean: torch.Tensor, var: torch.Tensor, heads: tuple[str, ...]) -> Prediction:
        """Latent ``(O, n)`` moments of the stacked outputs of ``heads`` -> a ``Prediction`` of
        batch ``(n,)``."""
        out, start = {}, 0
        for head in heads:
            width = HEAD_OUTPUTS[head]
            m, v = mean[start:start + width], var[start:start + width]
            start += width
            if head in ("closed", "pads"):
                out["closed_prob" if head == "closed" else "pad_prob"] = _probit(m, v).T
            elif head == "joints":
                out["joint_mean"], out["joint_scale"] = m.T, (v + self.joint_noise[:, None].to(v.dtype)).sqrt().T
            elif head in ("stable", "approach_free"):
                out[f"{head}_prob"] = _probit(m[0], v[0])
            elif head == "epsilon":
                out["epsilon_mean"], out["epsilon_var"] = m[0], v[0] + self.epsilon_noise.to(v.dtype)
            elif head == "approach":
                out["approach_mean"] = m[0] * APPROACH_SCALE
                out["approach_scale"] = (v[0] + self.approach_noise.to(v.dtype)).sqrt() * APPROACH_SCALE
            elif head == "joint_logscale" and "joint_scale" in out:
                out["joint_scale"] = out["joint_scale"] * torch.exp(m.T - self.constants["joint_logscale_centre"].to(m.dtype))
            elif head == "approach_logscale" and "approach_scale" in out:
                out["approach_scale"] = out["approach_scale"] * torch.exp(m[0] - self.constants["approach_logscale_centre"].to(m.dtype))
        for key, factor in (("joint_scale", "joint_scale_factor"), ("approach_scale", "approach_scale_factor")):
            if key in out and factor in self.constants:
                out[key] = out[key] * self.constants[factor].to(out[key].dtype)
        return Prediction(self.params, **out)

    def predict_flat(self, x: torch.Tensor, heads: tuple[str, ...] = HEADS, skip: frozenset = frozenset()) -> Prediction:
        """Fast path on ``(n, d)`` features for ``heads`` (computed in the fast predictor's
        dtype, returned in float64 like the model call). ``skip``: ``(head, output)`` pairs not
        computed (NaN in the prediction; a companion follows its head): the likelihood skips the
        outputs its readings cannot use, e.g. a tied finger's."""
        heads = self._with_companions(heads)
        skip = frozenset(skip) | frozenset((c, o) for h, c in COMPANIONS.items() for hh, o in skip if hh == h)
        fast, kept = self._fast(heads, skip)
        # The companions come last and only their means are used (``_assemble``).
        var_outputs = sum(1 for h in heads if h not in COMPANIONS.values() for o in range(HEAD_OUTPUTS[h]) if (h, o) not in skip)
        mean, var = fast.predict(x, var_outputs)
        if not skip:
            return self._assemble(mean.to(torch.float64), var.to(torch.float64), heads)
        total = sum(HEAD_OUTPUTS[h] for h in heads)
        full_mean = torch.full((total, x.shape[0]), float("nan"), dtype=torch.float64)
        full_var = torch.full((total, x.shape[0]), float("nan"), dtype=torch.float64)
        full_mean[kept] = mean.to(torch.float64)
        full_var[kept[:var_outputs]] = var.to(torch.float64)
        return self._assemble(full_mean, full_var, heads)

    def predict_with_model(self, x: torch.Tensor, heads: tuple[str, ...] = HEADS) -> Prediction:
        """The same through the GPyTorch model calls (slower)."""
        heads = self._with_companions(heads)
        moments = [model_predict(self.heads[h][0], x) for h in heads]
        return self._assemble(torch.cat([m for m, _ in moments]), torch.cat([v for _, v in moments]), heads)

    def state(self) -> dict:
        return {
            "config": asdict(self.config),
            "constants": self.constants,
            "heads": {h: {"model": m.state_dict(), "likelihood": l.state_dict(), "num_inducing": m.num_inducing} for h, (m, l) in self.heads.items()},
        }

    @classmethod
    def from_state(cls, state: dict) -> "GraspTypeModels":
        config = TrainConfig(**state["config"])
        heads = {}
        for head in HEADS:
            saved = state["heads"][head]
            num_outputs = HEAD_OUTPUTS[head]
            model = BatchSVGP(torch.zeros(num_outputs, saved["num_inducing"], feature_dim(config.symmetry), dtype=torch.float64)).to(torch.float64)
            likelihood = make_likelihood(HEAD_LIKELIHOOD[head], num_outputs).to(torch.float64)
            model.load_state_dict(saved["model"])
            likelihood.load_state_dict(saved["likelihood"])
            model.eval()
            likelihood.eval()
            heads[head] = (model, likelihood)
        return cls(heads, state["constants"], config)


def learned_world(sidecar: dict) -> str:
    """The world a checkpoint's models were learned in, from its sidecar (``LearnedGraspModels.world``)."""
    return sidecar.get("world") or (sidecar.get("recipe") or {}).get("world") or "pybullet"


class LearnedGraspModels:
    """All grasp types of one object; implements ``probgrasp.model.GraspModels``.

    Checkpoints are written and read by ``probgrasp.gp.checkpoint`` (``save_models``, ``load_models``).

    >>> models = probgrasp.load_models("box")                 # doctest: +SKIP
    >>> pred = models.predict(torch.zeros(200, 1000, 3), "side")  # doctest: +SKIP
    >>> pred.joint_mean.shape                                 # doctest: +SKIP
    torch.Size([200, 1000, 6])
    """

    # Relative poses per fast-path call (a target: calls take between about 0.5 and 1.5 times it),
    # for all 25 sensor outputs: the (outputs, chunk, inducing) kernel matrix then stays in cache
    # (faster than 16384: benchmark_planning's prediction_by_chunk_size_s); a call for fewer
    # outputs takes proportionally more poses (per-call overhead would dominate).
    chunk_size = 1024
    CHUNK_OUTPUTS = 25

    def __init__(self, object_name: str, types: dict[str, GraspTypeModels], metadata: dict | None = None, directory=None):
        self.object_name = object_name
        self.types = types
        self.metadata = metadata or {}
        self.directory = directory  # where the checkpoint was loaded from (its likelihood calibration lies beside it)

    @property
    def grasp_types(self) -> tuple[str, ...]:
        return tuple(self.types)

    @property
    def world(self) -> str:
        """The world these models were learned in (``probgrasp.sim.worlds``: ``"pybullet"``,
        ``"mujoco"``): the sidecar's ``world``, else its recipe's; ``"pybullet"`` for a sidecar that
        names neither (every model made before there was another world)."""
        return learned_world(self.metadata)

    @property
    def symmetry(self) -> int:
        """The object's rotational symmetry order the models were trained with (``features``)."""
        return next(iter(self.types.values())).symmetry

    def _type(self, grasp_type: str) -> GraspTypeModels:
        try:
            return self.types[grasp_type]
        except KeyError:
            raise ValueError(f"no model for grasp type {grasp_type!r} of the {self.object_name}; known: {', '.join(self.types)}") from None

    def predict(self, r: torch.Tensor, grasp_type: str, heads: tuple[str, ...] = HEADS, skip: frozenset = frozenset()) -> Prediction:
        """Predictions of ``heads`` (all by default; ``SENSOR_HEADS`` or ``STABILITY_HEADS`` for
        a decision that needs only those) at relative poses ``r (*B, 3)``; batch shape ``B``.
        ``skip``: ``(head, output)`` pairs left out (NaN; ``GraspTypeModels.predict_flat``)."""
        models = self._type(grasp_type)
        unknown = [h for h in heads if h not in HEADS]
        if unknown:
            raise ValueError(f"unknown model head(s) {unknown}; known: {', '.join(HEADS)}")
        batch = r.shape[:-1]
        x = features(r.reshape(-1, 3).to(torch.float64), models.symmetry)
        outputs = sum(HEAD_OUTPUTS[h] for h in models._with_companions(heads))
        chunk = max(1, self.chunk_size * self.CHUNK_OUTPUTS // outputs)
        # The number of calls nearest to n / chunk, of equal size: a batch a little above the
        # chunk (an MH move's 1000 particles) is one call, not a full one and a sliver.
        calls = max(1, round(len(x) / chunk))
        parts = [models.predict_flat(part, heads, skip) for part in torch.split(x, -(-len(x) // calls))]
        pred = parts[0] if len(parts) == 1 else Prediction.cat(parts)
        return pred.map(lambda t: t.reshape(batch + t.shape[1:]))

    def predict_with_model(self, r: torch.Tensor, grasp_type: str, heads: tuple[str, ...] = HEADS) -> Prediction:
        """``predict`` through the GPyTorch model calls (for checks and baselines)."""
        models = self._type(grasp_type)
        batch = r.shape[:-1]
        pred = models.predict_with_model(features(r.reshape(-1, 3).to(torch.float64), models.symmetry), heads)
        return pred.map(lambda t: t.reshape(batch + t.shape[1:]))
