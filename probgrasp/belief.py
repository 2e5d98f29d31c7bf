"""The particle belief over the object pose: reweighting, SMC resampling, MCMC rejuvenation,
transition (physical mode), and summaries.

``N`` particles hold every latent site of the prior (``x``, ``y``, ``theta`` and any extras,
``(N, ...)``) with log-weights ``(N,)``. After an attempt:

1. reweight: ``log w_i += log p(z_t, s_t | O_i)`` from the Pyro model (``probgrasp.model``);
2. if the effective sample size falls below ``ess_threshold * N``: systematic resampling, then
   ``mcmc_steps`` Metropolis-Hastings moves per particle, vectorised over all particles, whose
   target is the full posterior ``log p(O) + sum_t log p(z_t, s_t | O)`` (``model.log_joint``).
   The random-walk proposal on ``(x, y, theta)`` adapts its scale towards ``target_accept``;
   extra prior sites (e.g. a mixture's component) are held fixed by the moves. ``kernel="nuts"``
   runs Pyro's NUTS instead, initialised at the particles (for comparison; much slower);
3. if every particle has zero likelihood (all log-likelihoods ``-inf``, or all below
   ``min_log_likelihood``: readings that no particle can explain), it warns and restarts from
   the prior broadened by ``recovery_broadening`` (prior draws spread about the prior mean by
   that factor), reweighted by every attempt so far. Likelihoods that merely underflow in linear
   space are no problem: everything stays in log space.

Summaries: weighted mean (circular for theta), covariance (theta residuals wrapped), modes
(mean shift), ESS, the paper's discrete entropy ``-sum w log w``, and a k-nearest-neighbour
differential entropy.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import Callable

import pyro
import torch

from probgrasp import model as gm
from probgrasp.gp.prediction import Readings
from probgrasp.pose import Grasp, wrap_angle

POSE_SITES = gm.POSE_SITES


@dataclass(frozen=True)
class BeliefConfig:
    """SMC and MCMC settings.

    ``ess_threshold``: resample when ESS < this fraction of N (0.5, the usual choice).
    ``mcmc_steps``: MH moves per rejuvenation. ``initial_scale``: proposal std of x, y (m) and
    theta (rad); it adapts by ``exp(adapt_rate * (acceptance - target_accept))`` after each move.
    """

    ess_threshold: float = 0.5
    mcmc_steps: int = 10
    kernel: str = "mh"  # or "nuts"
    initial_scale: tuple[float, float, float] = (0.004, 0.004, 0.04)
    target_accept: float = 0.3
    adapt_rate: float = 1.0
    min_scale: tuple[float, float, float] = (1e-4, 1e-4, 1e-3)
    max_scale: tuple[float, float, float] = (0.05, 0.05, 1.0)
    recovery_broadening: float = 2.0
    min_log_likelihood: float = -1e4
    nuts_warmup: int = 10
    nuts_samples: int = 1

    def __post_init__(self):
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ValueError(f"ess_threshold must be in [0, 1], got {self.ess_threshold}")
        if self.kernel not in ("mh", "nuts"):
            raise ValueError(f"unknown MCMC kernel {self.kernel!r}; known: mh, nuts")


@dataclass
class UpdateInfo:
    """What one ``update`` did."""

    ess_before_resampling: float
    resampled: bool
    acceptance: float | None  # mean MH acceptance over the moves, None when not rejuvenated
    proposal_scale: list[float]
    recovered: bool


def systematic_resample(log_weights: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Indices ``(N,)`` of a systematic resample of normalised ``log_weights (N,)``: one uniform
    offset, ``N`` evenly spaced points through the weights' cumulative sum."""
    n = log_weights.shape[0]
    weights = torch.exp(log_weights - torch.logsumexp(log_weights, 0))
    cumulative = torch.cumsum(weights, 0)
    cumulative[-1] = 1.0
    u = (torch.rand((), generator=generator, dtype=weights.dtype) + torch.arange(n, dtype=weights.dtype)) / n
    return torch.searchsorted(cumulative, u).clamp_max(n - 1)


def circular_mean(theta: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted circular mean of angles ``(N,)``: ``atan2(sum w sin, sum w cos)``."""
    return torch.atan2((weights * torch.sin(theta)).sum(-1), (weights * torch.cos(theta)).sum(-1))


def weighted_moments(poses: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(3,)`` (circular in theta) and covariance ``(3, 3)`` (theta residuals wrapped) of
    poses ``(N, 3)`` with normalised weights ``(N,)``."""
    mean = torch.cat([weights @ poses[:, :2], circular_mean(poses[:, 2], weights)[None]])
    residual = poses - mean
    residual[:, 2] = wrap_angle(residual[:, 2])
    return mean, (weights[:, None] * residual).T @ residual


def discrete_entropy(log_weights: torch.Tensor) -> torch.Tensor:
    """``-sum w log w`` of the normalised weights (the paper's estimate); ``(..., N) -> (...)``."""
    log_w = log_weights - torch.logsumexp(log_weights, -1, keepdim=True)
    return -(torch.exp(log_w) * torch.where(torch.isfinite(log_w), log_w, 0.0)).sum(-1)


def pose_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(A, B)`` between poses ``(A, 3)`` and ``(B, 3)``, angles wrapped
    (metres and radians mixed as they are: the differential entropy's units)."""
    diff = a[:, None, :] - b[None, :, :]
    diff = torch.cat([diff[..., :2], wrap_angle(diff[..., 2:])], dim=-1)
    return diff.norm(dim=-1)


def knn_entropy(poses: torch.Tensor, weights: torch.Tensor, k: int = 5, max_points: int = 2000,
                generator: torch.Generator | None = None) -> float:
    """Weighted Kozachenko-Leonenko differential entropy (nats, units m^2 rad) of particles
    ``(N, 3)`` with weights ``(N,)``:

        H = sum_i w_i [log V_3 + 3 log eps_i - log W_i] + log k - psi(k)

    where ``eps_i`` is the distance (angle wrapped) to particle ``i``'s ``k``-th nearest
    neighbour and ``W_i`` the weight those neighbours hold; with equal weights this is the
    classic estimator. Above ``max_points`` particles a random subset is used (weights
    renormalised), which keeps the pairwise distances ``O(max_points^2)``.
    """
    n = poses.shape[0]
    if n > max_points:
        generator = generator or torch.Generator().manual_seed(0)
        subset = torch.randperm(n, generator=generator)[:max_points]
        poses, weights = poses[subset], weights[subset]
    weights = weights / weights.sum()
    distances = pose_distances(poses, poses)
    distances.fill_diagonal_(math.inf)
    eps, neighbours = distances.topk(k, dim=1, largest=False)
    held = weights[neighbours].sum(1).clamp_min(1e-300)
    log_unit_ball = 1.5 * math.log(math.pi) - math.lgamma(2.5)
    per_point = log_unit_ball + 3 * torch.log(eps[:, -1].clamp_min(1e-12)) - torch.log(held)
    return float((weights * per_point).sum() + math.log(k) - torch.special.digamma(torch.tensor(float(k))))


def find_modes(poses: torch.Tensor, weights: torch.Tensor, bandwidth: tuple[float, float, float] = (0.01, 0.01, 0.2),
               max_points: int = 500, iterations: int = 30, min_mass: float = 0.05) -> list[dict]:
    """Modes of a weighted particle set by Gaussian mean shift on up to ``max_points`` of the
    heaviest particles; each mode with its pose and the weight mass of the particles nearest to
    it. Modes holding less than ``min_mass`` are dropped. Sorted by mass."""
    order = torch.argsort(weights, descending=True)[:max_points]
    seeds, w = poses[order].clone(), weights[order]
    h = torch.tensor(bandwidth, dtype=poses.dtype)
    x = seeds.clone()
    for _ in range(iterations):
        diff = seeds[None, :, :] - x[:, None, :]
        diff[..., 2] = wrap_angle(diff[..., 2])
        kernel = torch.exp(-0.5 * ((diff / h) ** 2).sum(-1)) * w[None, :]
        shift = (kernel[..., None] * diff).sum(1) / kernel.sum(1, keepdim=True).clamp_min(1e-300)
        x = x + shift
        x[:, 2] = wrap_angle(x[:, 2])
    centres: list[torch.Tensor] = []
    for point in x:  # merge converged points closer than one bandwidth (few candidates)
        if not any(((torch.cat([(point - c)[:2], wrap_angle((point - c)[2:])]) / h) ** 2).sum() < 1.0 for c in centres):
            centres.append(point)
    modes = torch.stack(centres)
    diff = poses[:, None, :] - modes[None, :, :]
    diff[..., 2] = wrap_angle(diff[..., 2])
    nearest = ((diff / h) ** 2).sum(-1).argmin(1)
    mass = torch.zeros(len(modes), dtype=weights.dtype).index_add_(0, nearest, weights)
    result = [{"pose": modes[i].tolist(), "mass": float(mass[i])} for i in torch.argsort(mass, descending=True) if mass[i] >= min_mass]
    return result


@dataclass
class ParticleBelief:
    """A weighted particle belief over the object pose (and any extra prior sites).

    >>> from probgrasp.priors import large_uncertainty
    >>> belief = ParticleBelief.from_prior(large_uncertainty(), 1000, seed=0, models=None)
    >>> belief.poses.shape, round(belief.ess)
    (torch.Size([1000, 3]), 1000)
    """

    prior: Callable
    models: object  # probgrasp.model.GraspModels; None until the first update
    values: dict[str, torch.Tensor]
    log_weights: torch.Tensor
    config: BeliefConfig = field(default_factory=BeliefConfig)
    attempts: list = field(default_factory=list)  # (Grasp, Readings) pairs so far
    seed: int = 0
    scale: torch.Tensor | None = None

    def __post_init__(self):
        self.generator = torch.Generator().manual_seed(self.seed)
        if self.scale is None:
            self.scale = torch.tensor(self.config.initial_scale, dtype=torch.float64)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_prior(cls, prior: Callable, num_particles: int, seed: int = 0, models=None, config: BeliefConfig | None = None) -> "ParticleBelief":
        """``num_particles`` equally weighted draws from ``prior`` (one vectorised trace)."""
        gm.check_prior(prior)
        values = gm.sample_prior(prior, num_particles, seed=seed)
        n = values["x"].shape[0]
        return cls(prior, models, values, torch.full((n,), -math.log(n), dtype=torch.float64), config or BeliefConfig(), seed=seed)

    # -- views -------------------------------------------------------------------------------
    @property
    def num_particles(self) -> int:
        return self.log_weights.shape[0]

    @property
    def poses(self) -> torch.Tensor:
        """``(N, 3)`` particle poses ``(x, y, theta)``, theta wrapped."""
        return torch.stack([self.values["x"], self.values["y"], wrap_angle(self.values["theta"])], dim=-1).to(torch.float64)

    @property
    def weights(self) -> torch.Tensor:
        """Normalised weights ``(N,)``."""
        return torch.exp(self.log_weights - torch.logsumexp(self.log_weights, 0))

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2``."""
        return float(1.0 / (self.weights**2).sum())

    def mean(self) -> torch.Tensor:
        """Weighted mean ``(3,)``; theta is the circular mean."""
        return weighted_moments(self.poses, self.weights)[0]

    def covariance(self) -> torch.Tensor:
        """Weighted covariance ``(3, 3)`` about ``mean()``, theta residuals wrapped."""
        return weighted_moments(self.poses, self.weights)[1]

    def entropy(self) -> float:
        """The paper's discrete entropy of the normalised weights."""
        return float(discrete_entropy(self.log_weights))

    def differential_entropy(self, k: int = 5) -> float:
        return knn_entropy(self.poses, self.weights, k=k)

    def modes(self, **kwargs) -> list[dict]:
        return find_modes(self.poses, self.weights, **kwargs)

    def summary(self) -> dict:
        """JSON-friendly summary: mean, covariance, ESS, entropies, modes."""
        return {"mean": self.mean().tolist(), "covariance": self.covariance().tolist(), "ess": self.ess,
                "entropy": self.entropy(), "differential_entropy": self.differential_entropy(), "modes": self.modes(),
                "num_particles": self.num_particles}

    # -- inference ---------------------------------------------------------------------------
    def update(self, grasp: Grasp, result) -> UpdateInfo:
        """Reweight by one attempt's readings (a ``GraspResult`` or ``Readings``), then resample
        and rejuvenate if the ESS fell below the threshold."""
        if self.models is None:
            raise ValueError("the belief has no learned models: pass models= to from_prior (e.g. LearnedGraspModels.load('box'))")
        readings = result if isinstance(result, Readings) else Readings.from_result(result)
        self.attempts.append((grasp, readings))
        log_likelihood = gm.log_likelihood(self.models, grasp, readings, self.poses)
        if torch.isnan(log_likelihood).any():
            raise ValueError("the model gave NaN log-likelihoods for these readings; check the models and readings")
        log_weights = self.log_weights + log_likelihood
        recovered = False
        if not torch.isfinite(torch.logsumexp(log_weights, 0)) or log_likelihood.max() < self.config.min_log_likelihood:
            recovered = True
            log_weights = self._recover()
        self.log_weights = log_weights - torch.logsumexp(log_weights, 0)
        ess = self.ess
        info = UpdateInfo(ess, False, None, self.scale.tolist(), recovered)
        if ess < self.config.ess_threshold * self.num_particles:
            self.resample()
            info.acceptance = self.rejuvenate()
            info.resampled = True
            info.proposal_scale = self.scale.tolist()
        return info

    def _recover(self) -> torch.Tensor:
        """Every particle has zero likelihood: restart from the prior broadened, reweighted by
        all attempts so far. Returns the new unnormalised log-weights."""
        warnings.warn("every particle has zero likelihood for the readings; restarting from the prior broadened by "
                      f"{self.config.recovery_broadening}x", RuntimeWarning, stacklevel=3)
        fresh = gm.sample_prior(self.prior, self.num_particles, seed=int(torch.randint(2**31, (1,), generator=self.generator)))
        centre = ParticleBelief(self.prior, None, fresh, torch.zeros(self.num_particles, dtype=torch.float64)).mean()
        k = self.config.recovery_broadening
        fresh["x"] = centre[0] + k * (fresh["x"] - centre[0])
        fresh["y"] = centre[1] + k * (fresh["y"] - centre[1])
        fresh["theta"] = wrap_angle(centre[2] + k * wrap_angle(fresh["theta"] - centre[2]))
        self.values = fresh
        poses = self.poses
        log_weights = gm.attempt_log_likelihoods(self.models, self.attempts, poses).sum(0)
        if not torch.isfinite(torch.logsumexp(log_weights, 0)):
            log_weights = torch.zeros_like(log_weights)  # nothing explains the readings: keep the broadened prior
        return log_weights

    def resample(self) -> None:
        """Systematic resampling to equal weights."""
        index = systematic_resample(self.log_weights, self.generator)
        self.values = {name: v[index] for name, v in self.values.items()}
        self.log_weights = torch.full_like(self.log_weights, -math.log(self.num_particles))

    def log_target(self, values: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(N,)`` unnormalised log posterior of particle values (prior + all attempts).

        Distribution validation is off here so that a proposal outside a prior's support scores
        ``-inf`` (and is rejected) instead of raising."""
        with pyro.validation_enabled(False):
            return gm.log_joint(self.prior, self.models, self.attempts, values)

    def rejuvenate(self) -> float:
        """MCMC moves on equally weighted particles; returns the mean acceptance rate."""
        if self.config.kernel == "nuts":
            return self._rejuvenate_nuts()
        current = self.log_target(self.values)
        accepted = []
        for _ in range(self.config.mcmc_steps):
            noise = torch.randn((self.num_particles, 3), generator=self.generator, dtype=torch.float64) * self.scale
            proposal = dict(self.values)
            for k, name in enumerate(POSE_SITES):
                proposal[name] = self.values[name] + noise[:, k]
            proposal["theta"] = wrap_angle(proposal["theta"])
            candidate = self.log_target(proposal)
            log_u = torch.log(torch.rand(self.num_particles, generator=self.generator, dtype=torch.float64))
            accept = log_u < (candidate - current)  # symmetric proposal; NaN or -inf never accepted
            for name in POSE_SITES:
                self.values[name] = torch.where(accept, proposal[name], self.values[name])
            current = torch.where(accept, candidate, current)
            rate = float(accept.double().mean())
            accepted.append(rate)
            factor = math.exp(self.config.adapt_rate * (rate - self.config.target_accept))
            self.scale = torch.minimum(torch.maximum(self.scale * factor, torch.tensor(self.config.min_scale, dtype=torch.float64)),
                                       torch.tensor(self.config.max_scale, dtype=torch.float64))
        return sum(accepted) / len(accepted)

    def _rejuvenate_nuts(self) -> float:
        """Pyro NUTS on the stacked particles (the target factorises over particles, so one
        chain over the ``(N, 3)`` state moves every particle under the full posterior)."""
        from pyro.infer import MCMC, NUTS

        extras = {k: v for k, v in self.values.items() if k not in POSE_SITES}

        def potential(params):
            values = {name: params["poses"][:, k] for k, name in enumerate(POSE_SITES)} | extras
            return -self.log_target(values).sum()

        kernel = NUTS(potential_fn=potential, adapt_step_size=True, max_tree_depth=5)
        with torch.random.fork_rng():
            torch.manual_seed(int(torch.randint(2**31, (1,), generator=self.generator)))
            mcmc = MCMC(kernel, num_samples=self.config.nuts_samples, warmup_steps=self.config.nuts_warmup,
                        initial_params={"poses": self.poses.clone()}, disable_progbar=True)
            mcmc.run()
        final = mcmc.get_samples()["poses"][-1]
        moved = (final != self.poses).any(-1).double().mean()
        for k, name in enumerate(POSE_SITES):
            self.values[name] = final[:, k]
        self.values["theta"] = wrap_angle(self.values["theta"])
        return float(moved)

    def predict(self, displacement_mean: torch.Tensor, displacement_std: torch.Tensor) -> None:
        """Physical mode: propagate the particles through a transition model, ``O' = O + d``
        with ``d ~ N(displacement_mean, displacement_std)`` (world frame, ``(3,)`` or ``(N, 3)``
        each). Weights are unchanged."""
        noise = torch.randn((self.num_particles, 3), generator=self.generator, dtype=torch.float64)
        step = torch.as_tensor(displacement_mean, dtype=torch.float64) + noise * torch.as_tensor(displacement_std, dtype=torch.float64)
        for k, name in enumerate(POSE_SITES):
            self.values[name] = self.values[name] + step[:, k]
        self.values["theta"] = wrap_angle(self.values["theta"])

    # -- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Particles, weights, attempts and settings (the prior and models are code: not saved)."""
        return {
            "values": {k: v.tolist() for k, v in self.values.items()},
            "log_weights": self.log_weights.tolist(),
            "attempts": [{"grasp": g.to_dict(), "joint_angles": z.joint_angles.tolist(), "pads": z.pads.tolist(),
                          "stable": float(z.stable)} for g, z in self.attempts],
            "config": asdict(self.config),
            "seed": self.seed,
            "scale": self.scale.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict, prior: Callable, models=None) -> "ParticleBelief":
        values = {k: torch.tensor(v, dtype=torch.float64) if k in POSE_SITES else torch.tensor(v) for k, v in data["values"].items()}
        attempts = [(Grasp.from_dict(a["grasp"]), Readings(torch.tensor(a["joint_angles"], dtype=torch.float64),
                                                         torch.tensor(a["pads"], dtype=torch.float64),
                                                         torch.tensor(a["stable"], dtype=torch.float64))) for a in data["attempts"]]
        config = data["config"]
        config = BeliefConfig(**{**config, **{k: tuple(config[k]) for k in ("initial_scale", "min_scale", "max_scale")}})
        return cls(prior, models, values, torch.tensor(data["log_weights"], dtype=torch.float64), config, attempts, data["seed"],
                   torch.tensor(data["scale"], dtype=torch.float64))
