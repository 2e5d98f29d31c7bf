"""The learned models of one object: stability, sensor readings and displacement per grasp type.

For each grasp type (``"side"``, ``"top"``) five batched SVGPs share the input encoding
``features(r)``:

* ``closed``: 3 outputs, Bernoulli-probit: did finger ``f`` close to its limit (touching
  nothing)? A finger's readings are bimodal, either near the limit or wherever contact stopped
  it, and a single smooth GP through both regimes would be wrong in both (see the README);
* ``joints``: 6 outputs, Student-t likelihood (learned scale and degrees of freedom per joint),
  each joint trained only on the grasps where its finger was stopped;
* ``pads``: 7 outputs, Bernoulli-probit (GP classification of each pad's contact);
* ``stable``: 1 output, Bernoulli-probit on the shake-test outcome;
* ``epsilon``: 1 output, Gaussian (the Ferrari-Canny epsilon regression).

``LearnedGraspModels.predict(r, grasp_type)`` is the ``GraspModels`` protocol of
``probgrasp.model``: it runs the fused fast path (``FastSVGP``) over any batch shape, in
chunks so that memory stays bounded. ``predict_with_model`` gives the same numbers through the
GPyTorch model calls (used to check the fast path and as the unbatched baseline).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from probgrasp.gp.dataset import GraspDataset
from probgrasp.gp.prediction import NUM_FINGERS, NUM_JOINTS, NUM_PADS, Prediction
from probgrasp.sim.hand import DISTAL_LIMIT, PROXIMAL_LIMIT
from probgrasp.gp.svgp import BatchSVGP, FastSVGP, fit_svgp, make_likelihood, model_predict

POSITION_SCALE = 0.04  # m; positions enter the GPs as x / POSITION_SCALE
HEADS = ("closed", "joints", "pads", "stable", "epsilon")
HEAD_OUTPUTS = {"closed": NUM_FINGERS, "joints": NUM_JOINTS, "pads": NUM_PADS, "stable": 1, "epsilon": 1}
HEAD_LIKELIHOOD = {"closed": "bernoulli", "joints": "studentt", "pads": "bernoulli", "stable": "bernoulli", "epsilon": "gaussian"}
# A finger whose proximal joint ends within this of its limit closed touching nothing.
CLOSED_MARGIN = 0.3  # rad; observed readings are either below 1.0 or above 2.3
MIN_CLOSED_SCALE = 0.005  # rad, floor on the spread of readings at the limit


def features(r: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` relative poses -> ``(..., 4)`` GP inputs ``(x/s, y/s, cos theta, sin theta)``.

    The angle enters through its cosine and sine, so the models are periodic in theta.
    """
    if r.shape[-1] != 3:
        raise ValueError(f"relative poses must have shape (..., 3), got {tuple(r.shape)}")
    return torch.stack([r[..., 0] / POSITION_SCALE, r[..., 1] / POSITION_SCALE, torch.cos(r[..., 2]), torch.sin(r[..., 2])], dim=-1)


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of one grasp type's models (stored in the checkpoint and sidecar)."""

    num_inducing: int = 32
    iterations: int = 400
    lr: float = 0.03


def _probit(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """``P(y = 1) = Phi(mean / sqrt(1 + var))``: the Bernoulli-probit marginal."""
    return 0.5 * (1.0 + torch.erf(mean / torch.sqrt(2.0 * (1.0 + var))))


def closed_fingers(joint_angles: torch.Tensor) -> torch.Tensor:
    """``(n, 6)`` readings -> ``(n, 3)`` booleans: finger closed to its limit."""
    return joint_angles[:, 0::2] > PROXIMAL_LIMIT - CLOSED_MARGIN


class GraspTypeModels:
    """The five heads of one grasp type, the closed-finger reading statistics, and the fused
    fast predictor."""

    def __init__(self, heads: dict[str, tuple[BatchSVGP, object]], closed_mean: torch.Tensor, closed_scale: torch.Tensor,
                 config: TrainConfig):
        self.heads = heads
        self.closed_mean = closed_mean.to(torch.float64)  # (6,)
        self.closed_scale = closed_scale.to(torch.float64)  # (6,)
        self.config = config
        self.refresh()

    def refresh(self, dtype: torch.dtype = torch.float32) -> None:
        """Rebuild the fast predictor from the GPyTorch modules (after training or loading),
        predicting in ``dtype``."""
        self.fast = FastSVGP.concat([FastSVGP(self.heads[h][0], dtype=dtype) for h in HEADS])
        joints = self.heads["joints"][1]
        self.joint_noise = joints.noise.detach().reshape(NUM_JOINTS).to(torch.float64)
        self.joint_df = joints.deg_free.detach().reshape(NUM_JOINTS).to(torch.float64)
        self.epsilon_noise = self.heads["epsilon"][1].noise.detach().reshape(()).to(torch.float64)

    @classmethod
    def fit(cls, data: GraspDataset, config: TrainConfig = TrainConfig(), seed: int = 0, progress: bool = False) -> "GraspTypeModels":
        x = features(torch.as_tensor(data.relative, dtype=torch.float64))
        joints = torch.as_tensor(data.joint_angles, dtype=torch.float64)
        closed = closed_fingers(joints)  # (n, 3)
        closed_joint = closed.repeat_interleave(2, dim=1)  # (n, 6)
        if not (~closed).any(0).all():
            raise ValueError("every finger needs grasps in which it was stopped by contact; widen or enlarge the data")
        counts = closed_joint.sum(0).clamp_min(1)
        closed_mean = torch.where(closed_joint, joints, 0.0).sum(0) / counts
        closed_var = torch.where(closed_joint, (joints - closed_mean) ** 2, 0.0).sum(0) / counts
        defaults = torch.tensor([PROXIMAL_LIMIT, DISTAL_LIMIT] * NUM_FINGERS, dtype=torch.float64)
        closed_mean = torch.where(closed_joint.any(0), closed_mean, defaults)
        closed_scale = closed_var.sqrt().clamp_min(MIN_CLOSED_SCALE)
        targets = {
            "closed": (closed.T.to(torch.float64), None),
            "joints": (joints.T, ~closed_joint.T),
            "pads": (torch.as_tensor(data.pads.T, dtype=torch.float64), None),
            "stable": (torch.as_tensor(data.stable[None], dtype=torch.float64), None),
            "epsilon": (torch.as_tensor(data.epsilon[None], dtype=torch.float64), None),
        }
        heads = {}
        for k, head in enumerate(HEADS):
            y, mask = targets[head]
            model, likelihood, _ = fit_svgp(x, y, HEAD_LIKELIHOOD[head], num_inducing=config.num_inducing, iterations=config.iterations,
                                            lr=config.lr, seed=seed + k, mask=mask, progress=progress, desc=head)
            heads[head] = (model, likelihood)
        return cls(heads, closed_mean, closed_scale, config)

    def _assemble(self, mean: torch.Tensor, var: torch.Tensor) -> Prediction:
        """Latent ``(O, n)`` moments of the 18 stacked outputs -> a ``Prediction`` of batch ``(n,)``."""
        c, j, p = NUM_FINGERS, NUM_FINGERS + NUM_JOINTS, NUM_FINGERS + NUM_JOINTS + NUM_PADS
        n = mean.shape[-1]
        dtype = mean.dtype
        return Prediction(
            joint_mean=mean[c:j].T,
            joint_scale=(var[c:j] + self.joint_noise[:, None].to(dtype)).sqrt().T,
            joint_df=self.joint_df.to(dtype).expand(n, NUM_JOINTS),
            closed_prob=_probit(mean[:c], var[:c]).T,
            closed_mean=self.closed_mean.to(dtype).expand(n, NUM_JOINTS),
            closed_scale=self.closed_scale.to(dtype).expand(n, NUM_JOINTS),
            pad_prob=_probit(mean[j:p], var[j:p]).T,
            stable_prob=_probit(mean[p], var[p]),
            epsilon_mean=mean[p + 1],
            epsilon_var=var[p + 1] + self.epsilon_noise.to(dtype),
        )

    def predict_flat(self, x: torch.Tensor) -> Prediction:
        """Fast path on ``(n, 4)`` features (computed in the fast predictor's dtype, returned in
        float64 like the model call)."""
        mean, var = self.fast.predict(x)
        return self._assemble(mean.to(torch.float64), var.to(torch.float64))

    def predict_with_model(self, x: torch.Tensor) -> Prediction:
        """The same through the GPyTorch model calls (slower)."""
        moments = [model_predict(self.heads[h][0], x) for h in HEADS]
        return self._assemble(torch.cat([m for m, _ in moments]), torch.cat([v for _, v in moments]))

    def state(self) -> dict:
        return {
            "config": asdict(self.config),
            "closed_mean": self.closed_mean, "closed_scale": self.closed_scale,
            "heads": {h: {"model": m.state_dict(), "likelihood": l.state_dict(), "num_inducing": m.num_inducing} for h, (m, l) in self.heads.items()},
        }

    @classmethod
    def from_state(cls, state: dict) -> "GraspTypeModels":
        heads = {}
        for head in HEADS:
            saved = state["heads"][head]
            num_outputs = HEAD_OUTPUTS[head]
            model = BatchSVGP(torch.zeros(num_outputs, saved["num_inducing"], 4, dtype=torch.float64)).to(torch.float64)
            likelihood = make_likelihood(HEAD_LIKELIHOOD[head], num_outputs).to(torch.float64)
            model.load_state_dict(saved["model"])
            likelihood.load_state_dict(saved["likelihood"])
            model.eval()
            likelihood.eval()
            heads[head] = (model, likelihood)
        return cls(heads, state["closed_mean"], state["closed_scale"], TrainConfig(**state["config"]))


class LearnedGraspModels:
    """All grasp types of one object; implements ``probgrasp.model.GraspModels``.

    >>> models = LearnedGraspModels.load("box")              # doctest: +SKIP
    >>> pred = models.predict(torch.zeros(200, 1000, 3), "side")  # doctest: +SKIP
    >>> pred.joint_mean.shape                                 # doctest: +SKIP
    torch.Size([200, 1000, 6])
    """

    chunk_size = 16384  # relative poses per fast-path call: bounds memory at O * chunk * m floats

    def __init__(self, object_name: str, types: dict[str, GraspTypeModels], metadata: dict | None = None):
        self.object_name = object_name
        self.types = types
        self.metadata = metadata or {}

    @property
    def grasp_types(self) -> tuple[str, ...]:
        return tuple(self.types)

    def _type(self, grasp_type: str) -> GraspTypeModels:
        try:
            return self.types[grasp_type]
        except KeyError:
            raise ValueError(f"no model for grasp type {grasp_type!r} of the {self.object_name}; known: {', '.join(self.types)}") from None

    def predict(self, r: torch.Tensor, grasp_type: str) -> Prediction:
        """Predictions at relative poses ``r (*B, 3)``; the result has batch shape ``B``."""
        models = self._type(grasp_type)
        batch = r.shape[:-1]
        x = features(r.reshape(-1, 3).to(torch.float64))
        parts = [models.predict_flat(chunk) for chunk in torch.split(x, self.chunk_size)]
        return Prediction(**{name: torch.cat([getattr(p, name) for p in parts]) for name in Prediction.__dataclass_fields__}).map(
            lambda t: t.reshape(batch + t.shape[1:]))

    def predict_with_model(self, r: torch.Tensor, grasp_type: str) -> Prediction:
        """``predict`` through the GPyTorch model calls (for checks and baselines)."""
        batch = r.shape[:-1]
        pred = self._type(grasp_type).predict_with_model(features(r.reshape(-1, 3).to(torch.float64)))
        return pred.map(lambda t: t.reshape(batch + t.shape[1:]))

    # Checkpoints live in probgrasp.gp.checkpoint; these are conveniences.
    def save(self, path) -> None:
        from probgrasp.gp.checkpoint import save_models

        save_models(self, path)

    @classmethod
    def load(cls, object_name_or_path, expected_object: str | None = None) -> "LearnedGraspModels":
        from probgrasp.gp.checkpoint import load_models

        return load_models(object_name_or_path, expected_object)

