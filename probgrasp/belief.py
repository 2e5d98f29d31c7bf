"""The particle belief over the object pose: its state, its summaries, and the update that
orchestrates the SMC steps of ``probgrasp.inference``.

``N`` particles hold every latent site of the prior (``x``, ``y``, ``theta`` and any extras,
``(N, ...)``) with log-weights ``(N,)``. After an attempt:

1. reweight: ``log w_i += log p(readings_t | readings_1..t-1, O_i)``, the attempt's likelihood
   given the earlier ones (its errors are shared with theirs: ``probgrasp.likelihood``);
2. if the effective sample size falls below ``ess_threshold * N``: systematic resampling (within
   each object with an ``object`` site, so that every plausible object keeps particles near its
   own pose posterior), then rejuvenation under the full posterior (``inference.Target``): an
   exact Gibbs sweep over the prior's discrete sites (a mixture's ``component``, the
   ``object``), ``mcmc_steps`` adaptive random-walk MH moves on ``(x, y, theta)`` of all
   particles at once, and a second Gibbs sweep (``inference.kernels``); other extra sites are
   held fixed. In physical mode the target after a move is the transition from each particle's
   pre-move pose times the likelihoods since (``inference.Transition``);
3. if every particle has zero likelihood (all log-likelihoods ``-inf``, or all below
   ``min_log_likelihood``), it warns and draws fresh particles from a broadened proposal,
   importance-weighted (``inference.recovery``). Everything stays in log space.

With ``BeliefConfig(bridging=True)``, steps 1-2 are taken in likelihood powers instead, each
followed by resampling and rejuvenation under the tempered target (``ParticleBelief._bridged``).
Updates are transactional: the new state is computed aside and committed at the end.

With an ``object`` site (``probgrasp.priors.unknown_object``, models a
``probgrasp.identity.ObjectModels``), each particle is scored by its own object's models,
``object_probs`` reports each object's weight, and mean, covariance and symmetry are those given
the most probable object (a box's theta is modulo a half turn, a cylinder has none):
``given_object(name)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import torch

from probgrasp import checks
from probgrasp import model as gm
from probgrasp.gp.prediction import Readings
from probgrasp.identity import OBJECT_SITE, ObjectLikelihood, ObjectModels
from probgrasp.inference import saved
from probgrasp.inference.config import BeliefConfig, UpdateInfo
from probgrasp.inference.kernels import RandomWalk, rejuvenate, rejuvenation_kernels
from probgrasp.inference.recovery import recover
from probgrasp.inference.smc import MIN_OBJECT_PROB, bridge_increment, effective_sample_size, resample_particles
from probgrasp.inference.summaries import discrete_entropy, find_modes, knn_entropy, weighted_moments
from probgrasp.inference.target import Target, Transition, moved_particles, poses_of
from probgrasp.likelihood import GraspLikelihood, likelihood_for
from probgrasp.pose import Grasp

__all__ = ["BeliefConfig", "ParticleBelief", "UpdateInfo", "as_likelihood"]


def as_likelihood(models):
    """The likelihood object of ``models``: a ``GraspLikelihood`` or ``ObjectLikelihood`` as it is,
    ``ObjectModels`` as their ``ObjectLikelihood``, one object's learned models with the
    calibration record beside their checkpoint (``likelihood_for``); ``None`` for ``None``."""
    if models is None or isinstance(models, (GraspLikelihood, ObjectLikelihood)):
        return models
    if isinstance(models, ObjectModels):
        return ObjectLikelihood.for_models(models)
    return likelihood_for(models)


@dataclass
class ParticleBelief:
    """A weighted particle belief over the object pose (and any extra prior sites).

    >>> from probgrasp.priors import large_uncertainty
    >>> belief = ParticleBelief.from_prior(large_uncertainty(), 1000, seed=0, models=None)
    >>> belief.poses.shape, round(belief.ess)
    (torch.Size([1000, 3]), 1000)
    """

    prior: Callable
    models: object  # learned models, ObjectModels or a likelihood object; None until the first update
    values: dict[str, torch.Tensor]
    log_weights: torch.Tensor
    config: BeliefConfig = field(default_factory=BeliefConfig)
    attempts: list = field(default_factory=list)  # (Grasp, Readings) pairs so far
    seed: int = 0
    scale: torch.Tensor | None = None  # the random walk's proposal std (3,), adapted
    transition: Transition | None = None  # physical mode, after the first move

    def __setattr__(self, name, value):
        if name == "models":  # the likelihood follows the models, however they are given
            object.__setattr__(self, "likelihood", as_likelihood(value))
            value = value.models if isinstance(value, (GraspLikelihood, ObjectLikelihood)) else value
        object.__setattr__(self, name, value)

    def __post_init__(self):
        self.generator = torch.Generator().manual_seed(self.seed)
        if self.scale is None:
            self.scale = torch.tensor(self.config.initial_scale, dtype=torch.float64)
        self._discrete = None

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_prior(cls, prior: Callable, num_particles: int, seed: int = 0, models=None, config: BeliefConfig | None = None) -> "ParticleBelief":
        """``num_particles`` equally weighted draws from ``prior`` (one vectorised trace).

        Refuses a non-int or non-positive ``num_particles``, a ``seed`` outside
        ``[0, 2**32 - 1]``, a ``config`` that is not a ``BeliefConfig``, ``models`` without
        ``predict``, and a prior whose draws of any site are not finite (an infinite scale, say)."""
        checks.integer(num_particles, "num_particles", 1)
        checks.seed(seed)
        if config is not None and not isinstance(config, BeliefConfig):
            raise TypeError(f"config must be a BeliefConfig or None, got {type(config).__name__}: {config!r}")
        _check_models(models)
        gm.check_prior(prior)
        values = gm.sample_prior(prior, num_particles, seed=seed)
        bad = [name for name, value in values.items() if not torch.isfinite(torch.as_tensor(value)).all()]
        if bad:
            raise ValueError(f"prior {prior!r} drew non-finite values for {', '.join(bad)} (an infinite or NaN parameter?)")
        n = values["x"].shape[0]
        return cls(prior, models, values, torch.full((n,), -math.log(n), dtype=torch.float64), config or BeliefConfig(), seed=seed)

    # -- views -------------------------------------------------------------------------------
    @property
    def num_particles(self) -> int:
        return self.log_weights.shape[0]

    @property
    def symmetry(self) -> int:
        """The object's rotational symmetry order (from the models; 1 without models). With an
        ``object`` site: the most probable object's."""
        if self.object_labels is not None:
            return self.given_object(self.most_probable_object()).symmetry
        return int(getattr(self.models, "symmetry", 1))

    # -- the object's identity (a prior with an ``object`` site, models an ``ObjectModels``) --
    @property
    def object_labels(self) -> torch.Tensor | None:
        """``(N,)`` each particle's object label (an index into ``object_names``), or ``None``
        for a belief over one known object."""
        labels = self.values.get(OBJECT_SITE)
        return None if labels is None else labels.long()

    @property
    def object_names(self) -> tuple[str, ...]:
        """The objects the labels index (the prior's ``objects``, else the models' names); one
        known object: its name (``()`` without models)."""
        names = getattr(self.prior, "objects", None) or getattr(self.models, "names", None)
        if names is not None:
            return tuple(names)
        name = getattr(self.models, "object_name", None)
        return () if name is None else (name,)

    def object_probs(self) -> dict[str, float]:
        """``{object name: posterior probability}``: the weight of each object's particles
        (``{name: 1.0}`` for a belief over one known object)."""
        names = self.object_names
        if self.object_labels is None:
            return {name: 1.0 for name in names}
        mass = torch.zeros(len(names), dtype=torch.float64).index_add_(0, self.object_labels, self.weights)
        return dict(zip(names, mass.tolist()))

    def most_probable_object(self) -> str:
        probs = self.object_probs()
        return max(probs, key=probs.get)

    def given_object(self, name: str) -> "ParticleBelief":
        """The belief conditioned on the object being ``name``: its particles, weights
        renormalised, that object's models (a view for summaries and candidates; it shares the
        tensors and is not updated). Raises ``ValueError`` for an object without particles."""
        if self.object_labels is None:
            return self
        if name not in self.object_names:
            raise ValueError(f"unknown object {name!r}; this belief's objects are {list(self.object_names)}")
        keep = (self.object_labels == self.object_names.index(name)).nonzero().reshape(-1)
        if len(keep) == 0:
            raise ValueError(f"no particle of this belief is a {name}")
        likelihood = self.likelihood.of(name) if isinstance(self.likelihood, ObjectLikelihood) else None
        view = ParticleBelief(self.prior, likelihood, {k: v[keep] for k, v in self.values.items()}, self.log_weights[keep], self.config,
                              seed=self.seed)
        view.values.pop(OBJECT_SITE)
        return view

    @property
    def conditioning_attempts(self) -> list:
        """The attempts the next attempt's likelihood is conditioned on: every one so far, or in
        physical mode those since the last move (earlier ones saw the object elsewhere)."""
        return self.target().scored_attempts

    @property
    def poses(self) -> torch.Tensor:
        """``(N, 3)`` particle poses ``(x, y, theta)``, theta wrapped."""
        return poses_of(self.values)

    @property
    def weights(self) -> torch.Tensor:
        """Normalised weights ``(N,)``."""
        return torch.exp(self.log_weights - torch.logsumexp(self.log_weights, 0))

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2``."""
        return float(1.0 / (self.weights**2).sum())

    def mean(self) -> torch.Tensor:
        """Weighted mean ``(3,)``; theta is the circular mean modulo the object's symmetry.
        With an ``object`` site: the mean given the most probable object (a box's and a mug's
        headings cannot be averaged, and a cylinder has none), ``given_object(...).mean()``."""
        return self._moments()[0]

    def covariance(self) -> torch.Tensor:
        """Weighted covariance ``(3, 3)`` about ``mean()``, theta residuals wrapped modulo the
        object's symmetry; with an ``object`` site, given the most probable object, as ``mean``."""
        return self._moments()[1]

    def _moments(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.object_labels is not None:
            return self.given_object(self.most_probable_object())._moments()
        return weighted_moments(self.poses, self.weights, self.symmetry)

    def entropy(self) -> float:
        """The paper's discrete entropy of the normalised weights."""
        return float(discrete_entropy(self.log_weights))

    def differential_entropy(self, k: int = 5) -> float:
        return knn_entropy(self.poses, self.weights, k=k)

    def modes(self, **kwargs) -> list[dict]:
        return find_modes(self.poses, self.weights, **kwargs)

    def summary(self) -> dict:
        """JSON-friendly summary: mean, covariance, ESS, entropies, modes, ``object_probs``
        (with an ``object`` site, mean and covariance are given the most probable object)."""
        return {"mean": self.mean().tolist(), "covariance": self.covariance().tolist(), "ess": self.ess,
                "entropy": self.entropy(), "differential_entropy": self.differential_entropy(), "modes": self.modes(),
                "num_particles": self.num_particles, "object_probs": self.object_probs()}

    # -- inference ---------------------------------------------------------------------------
    def target(self) -> Target:
        """The posterior given the attempts so far (physical mode: since the last move); its call
        on particle values ``{site: (N, ...)}`` is the unnormalised log posterior ``(N,)``."""
        return Target(self.prior, self.likelihood, self.attempts, self.transition)

    def update(self, grasp: Grasp, result) -> UpdateInfo:
        """Reweight by one attempt's readings (a ``GraspResult`` or ``Readings``), then resample
        and rejuvenate if the ESS fell below the threshold.

        Transactional: everything is checked first and the new state is computed aside, then
        committed in one step; an exception (or ``KeyboardInterrupt``) anywhere leaves the belief
        as it was, random generator included."""
        if self.likelihood is None:
            raise ValueError("the belief has no learned models: pass models= to from_prior (e.g. load_models('box'))")
        if not isinstance(grasp, Grasp):
            raise TypeError(f"grasp must be a probgrasp.Grasp, got {type(grasp).__name__}")
        readings = gm.check_readings(result if isinstance(result, Readings) else Readings.from_result(result))
        rng_state = self.generator.get_state()
        try:
            state, info = self._updated(grasp, readings)
        except BaseException:
            self.generator.set_state(rng_state)
            raise
        self.values, self.log_weights, self.attempts, self.scale, self.transition = state
        return info

    def _updated(self, grasp: Grasp, readings: Readings):
        """The state after an update, computed without touching ``self`` (but its generator)."""
        target = Target(self.prior, self.likelihood, self.attempts + [(grasp, readings)], self.transition)
        rows = target.rows(self.values)  # (T since the last move, N); the last row is this attempt's
        if torch.isnan(rows[-1]).any():
            raise ValueError("the model gave NaN log-likelihoods for these readings; check the models and readings")
        values, log_weights = self.values, self.log_weights + rows[-1]
        recovered = bool(not torch.isfinite(torch.logsumexp(log_weights, 0)) or rows[-1].max() < self.config.min_log_likelihood)
        if recovered:
            values, log_weights, transition = recover(target, values, self.config.recovery_broadening, self.generator)
            target = target.moved(transition)
        log_weights = log_weights - torch.logsumexp(log_weights, 0)
        ess = float(1.0 / torch.exp(2 * log_weights).sum())  # the weights are normalised
        info = UpdateInfo(ess, False, None, self.scale.tolist(), recovered)
        walk = RandomWalk.from_config(self.config, self.scale)
        if ess < self.config.ess_threshold * self.num_particles:
            if self.config.bridging and not recovered:
                values, log_weights, target = self._bridged(values, self.log_weights, rows, target, walk, info)
            else:
                values, log_weights, target, index = self._resampled(values, log_weights, target)
                # The moves start from the target already known at the resampled particles (not after a recovery).
                current = None if recovered else target.from_rows(values, rows[:, index])
                values, info.acceptance = rejuvenate(self._kernels(walk, target), values, target, self.generator, current)
                info.resampled, info.proposal_scale = True, walk.scale.tolist()
        return (values, log_weights, target.attempts, walk.scale, target.transition), info

    def _bridged(self, values: dict, log_weights: torch.Tensor, rows: torch.Tensor, target: Target, walk: RandomWalk,
                 info: UpdateInfo):
        """The last attempt added in likelihood powers (``BeliefConfig.bridging``), from the
        weights before it ``log_weights (N,)`` and the attempts' rows ``(T, N)`` at the particles.
        Each step multiplies the weights by the likelihood to the power whose conditional ESS is
        the threshold (``inference.smc.bridge_increment``), then resamples and moves the
        particles under the tempered target; the last step (power 1) resamples only if its ESS
        is below the threshold, as an update without bridging does. Fills ``info`` in; returns
        ``(values, log_weights, target)``."""
        threshold = self.config.ess_threshold * self.num_particles
        phi, acceptances = 0.0, []
        for step in range(self.config.max_bridges):
            remaining = 1.0 - phi
            last = step == self.config.max_bridges - 1
            delta = remaining if last else bridge_increment(log_weights, rows[-1], remaining, threshold)
            log_weights = log_weights + delta * rows[-1]
            log_weights = log_weights - torch.logsumexp(log_weights, 0)
            phi = 1.0 if delta >= remaining else phi + delta
            if phi == 1.0 and effective_sample_size(log_weights) >= threshold:
                break
            # An object improbable half way may come back at phi = 1: only the last step drops objects.
            values, log_weights, target, index = self._resampled(values, log_weights, target, None if phi == 1.0 else 0.0)
            tempered = target.tempered(phi)
            current = tempered.from_rows(values, rows[:, index])
            values, acceptance = rejuvenate(self._kernels(walk, tempered), values, tempered, self.generator, current)
            acceptances.append(acceptance)
            if phi == 1.0:
                break
            rows = target.rows(values)
        info.bridges = step + 1
        if acceptances:
            info.resampled, info.acceptance, info.proposal_scale = True, sum(acceptances) / len(acceptances), walk.scale.tolist()
        return values, log_weights, target

    def _resampled(self, values: dict, log_weights: torch.Tensor, target: Target, min_object_prob: float | None = None):
        """``resample_particles`` of a state, physical mode's ancestors travelling with their
        particles; returns ``(values, log_weights, target, index)``."""
        values, log_weights, index = resample_particles(values, log_weights, self.generator, len(self.object_names),
                                                        MIN_OBJECT_PROB if min_object_prob is None else min_object_prob)
        if target.transition is not None:
            target = target.moved(target.transition.resampled(index))
        return values, log_weights, target, index

    def _kernels(self, walk: RandomWalk, target: Target) -> list:
        if self._discrete is None:
            self._discrete = gm.discrete_sites(self.prior)
        return rejuvenation_kernels(walk, self._discrete, physical=target.transition is not None)

    def resample(self) -> None:
        """Systematic resampling to equal weights; over the object's identity, within each
        object (``inference.smc.resample_by_object``)."""
        self.values, self.log_weights, target, _ = self._resampled(self.values, self.log_weights, self.target())
        self.transition = target.transition

    def rejuvenate(self) -> float:
        """MCMC moves on the current (equally weighted) particles; returns the mean acceptance."""
        target, walk = self.target(), RandomWalk.from_config(self.config, self.scale)
        self.values, acceptance = rejuvenate(self._kernels(walk, target), self.values, target, self.generator)
        self.scale = walk.scale
        return acceptance

    def propagate(self, displacement_mean: torch.Tensor, displacement_std: torch.Tensor) -> None:
        """Physical mode: move the particles through the transition model, ``O' = O + d`` with
        ``d ~ N(displacement_mean, displacement_std)`` (world frame, ``(3,)`` each); weights are
        unchanged (``inference.target.moved_particles``)."""
        self.values, self.transition = moved_particles(self.values, displacement_mean, displacement_std, self.generator,
                                                       since=len(self.attempts))

    # -- files -------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Particles, weights, attempts and settings (the prior and models are code: not saved)."""
        return saved.belief_dict(self)

    @classmethod
    def from_dict(cls, data: dict, prior: Callable, models=None) -> "ParticleBelief":
        """The belief ``to_dict`` saved, with ``prior`` and ``models`` given again; every field is
        checked before anything is built (``inference.saved``)."""
        _check_models(models)
        return cls(prior, models, **saved.belief_state(data, prior))


def _check_models(models) -> None:
    if models is not None and not isinstance(models, (GraspLikelihood, ObjectLikelihood, ObjectModels)) and not callable(getattr(models, "predict", None)):
        raise TypeError(f"models must be learned models (load_models('box')), ObjectModels, a likelihood, or None; got {type(models).__name__}")
