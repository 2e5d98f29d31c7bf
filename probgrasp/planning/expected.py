"""Expected stability and expected posterior entropy of candidate grasps, batched over grasps,
particles and simulated readings.

Shapes: ``G`` grasps, ``N`` particles, ``K`` simulated readings per grasp. Every simulated update
is the belief's own: readings are drawn from, and scored by, the likelihood object's predictive
of one more attempt given the attempts so far (``GraspLikelihood.next_attempt``: an attempt near
an earlier one repeats its errors, so it is worth less), tempered as the belief's update is.

A belief over the object's identity (an ``object`` site, an ``ObjectLikelihood``) scores every
candidate against each particle's own object, so expected stability and entropy mix the
objects by their particles' weights.
"""

from __future__ import annotations

import math

import torch

from probgrasp.inference.smc import systematic_resample
from probgrasp.inference.summaries import discrete_entropy
from probgrasp.identity import ObjectLikelihood
from probgrasp.likelihood import SENSOR_HEADS
from probgrasp.pose import Grasp, GraspSet

STABILITY_HEADS = ("stable",)


def _labels(belief, index: torch.Tensor | None = None) -> torch.Tensor | None:
    """The belief's particles' object labels ``(N,)`` (at ``index``), or ``None`` for one object."""
    labels = getattr(belief, "object_labels", None)
    return labels if labels is None or index is None else labels[index]


def _likelihood(belief, likelihood, grasps: GraspSet | None = None):
    """The likelihood to plan with, after checking the public functions' inputs: ``belief`` a
    ``ParticleBelief``, ``grasps`` (if given) a non-empty ``GraspSet`` of finite poses."""
    from probgrasp.belief import ParticleBelief, as_likelihood

    if not isinstance(belief, ParticleBelief):
        raise TypeError(f"belief must be a probgrasp.ParticleBelief, got {type(belief).__name__}")
    if grasps is not None:
        if not isinstance(grasps, GraspSet):
            raise TypeError(f"grasps must be a probgrasp.pose.GraspSet (GraspSet.from_grasps([...])), got {type(grasps).__name__}")
        grasps.check()
    out = as_likelihood(likelihood) if likelihood is not None else belief.likelihood
    if out is None:
        raise ValueError("the belief has no learned models: pass models= to ParticleBelief.from_prior (e.g. load_models('box'))")
    return out


def stable_prob(likelihood, grasps: GraspSet, poses: torch.Tensor, labels: torch.Tensor | None) -> torch.Tensor:
    """``(G, N)``: P(the shake test holds) at every candidate and particle (each particle's own object)."""
    if labels is None:
        return likelihood.stable_prob(grasps, poses)
    return likelihood.stable_prob(grasps, poses, labels)


def next_attempt(likelihood, belief, grasps: GraspSet, poses: torch.Tensor, labels: torch.Tensor | None, heads=None):
    """The likelihood's predictive of one more attempt at ``grasps`` for the particles ``poses``
    (a subset of the belief's, with their ``labels``), given the belief's attempts (those since
    the last move, in physical mode)."""
    attempts = belief.conditioning_attempts
    kwargs = {} if heads is None else {"heads": heads}
    if labels is None:
        return likelihood.next_attempt(attempts, grasps, poses, **kwargs)
    return likelihood.next_attempt(attempts, grasps, poses, labels, **kwargs)


def expected_stability(belief, grasps: GraspSet, likelihood=None, measure: str = "shake") -> torch.Tensor:
    """``(G,)``: ``sum_i w_i P(stable | r_i(G))`` (``measure="shake"``), or the expected epsilon
    ``sum_i w_i E[epsilon | r_i(G)]`` (``measure="epsilon"``). Predicts only that head."""
    if measure not in ("shake", "epsilon"):
        raise ValueError(f"unknown stability measure {measure!r}; known: shake, epsilon")
    likelihood = _likelihood(belief, likelihood, grasps)
    labels, weights = _labels(belief), belief.weights
    if measure == "shake":
        return stable_prob(likelihood, grasps, belief.poses, labels) @ weights
    return _epsilon(likelihood, grasps, belief.poses, labels) @ weights


def _epsilon(likelihood, grasps: GraspSet, poses: torch.Tensor, labels: torch.Tensor | None) -> torch.Tensor:
    """``(G, N)``: the expected epsilon at every candidate and particle."""
    if isinstance(likelihood, ObjectLikelihood):
        out = torch.empty(len(grasps), len(poses), dtype=torch.float64)
        for k in labels.unique().tolist():
            index = (labels == k).nonzero().reshape(-1)
            out[:, index] = _epsilon(likelihood.of(k), grasps, poses[index], None)
        return out
    r = grasps.relative(poses)
    out = torch.empty(r.shape[:2], dtype=torch.float64)
    for kind, index in grasps.types().items():
        out[index] = likelihood.models.predict(r[index], kind, heads=("epsilon",)).epsilon_mean.to(torch.float64)
    return out


def reading_draws(weights: torch.Tensor, num_samples: int, seed: int) -> torch.Tensor:
    """Particle indices ``(K,)`` drawn by ``weights (N,)``: where the simulated readings come from."""
    generator = torch.Generator().manual_seed(seed)
    return torch.multinomial(weights, num_samples, replacement=True, generator=generator)


def realised_entropy(likelihood, belief, grasp: Grasp, readings, poses: torch.Tensor, log_weights: torch.Tensor,
                     labels: torch.Tensor | None = None, include_stable: bool = False) -> float:
    """The discrete entropy of the weights ``log_weights (N,)`` of ``poses (N, 3)`` after
    reweighting by one attempt's ``readings`` at ``grasp`` given the belief's attempts (joints,
    pads and where the approach stopped; the shake outcome too with ``include_stable``): what
    ``expected_entropy`` predicts, realised."""
    heads = SENSOR_HEADS + (STABILITY_HEADS if include_stable else ())
    (_, part), = next_attempt(likelihood, belief, GraspSet.from_grasps([grasp]), poses, labels, heads).parts
    ll = part.log_prob(readings.map(lambda t: t[None, None]), include_stable=include_stable)[0, 0]  # tempered as updates are
    return float(discrete_entropy(log_weights + ll))


def likelihood_chunk(max_elements: int, per_grasp: int) -> int:
    """Grasps per chunk of a batched likelihood with ``per_grasp`` entries per grasp (``K * N``),
    so that a chunk holds at most ``max_elements``."""
    return max(1, max_elements // per_grasp)


def entropy_particles(belief, max_particles: int | None, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The particles the expected entropy is computed on: all of them (poses ``(N, 3)``,
    normalised log-weights ``(N,)`` and their object labels or ``None``), or above
    ``max_particles`` a systematic resample of that many, equally weighted (an unbiased thinning
    of the belief: the cost of the ``(G, K, N)`` likelihoods and of the predictions falls with it)."""
    log_w = belief.log_weights - torch.logsumexp(belief.log_weights, 0)
    if max_particles is None or belief.num_particles <= max_particles:
        return belief.poses, log_w, _labels(belief)
    index = systematic_resample(log_w, torch.Generator().manual_seed(seed + 2), max_particles)
    return belief.poses[index], torch.full((max_particles,), -math.log(max_particles), dtype=log_w.dtype), _labels(belief, index)


def expected_entropy(belief, grasps: GraspSet, likelihood=None, num_samples: int = 16, seed: int = 0, max_elements: int = 100_000,
                     include_stable: bool = False, dtype: torch.dtype = torch.float32, max_particles: int | None = None) -> torch.Tensor:
    """``(G,)``: ``E_Z[H(w'(Z, G))]``, the mean over ``K = num_samples`` simulated readings of the
    discrete entropy of the weights after updating on them.

    A reading is drawn from the predictive mixture (a particle by its weight, then a reading
    from the likelihood's predictive there given the attempts so far: joints, pads and where the
    approach stopped); every particle is reweighted by its likelihood, ``(G, K, N)``, processed
    in chunks of grasps of at most ``max_elements`` likelihoods, in ``dtype`` (float32 by
    default). As in the paper, the shake outcome is not simulated unless ``include_stable=True``
    (the belief update does use it). ``max_particles``: compute it on a systematic subsample of
    that many particles (``entropy_particles``).
    """
    return _expected_after_update(belief, grasps, likelihood, num_samples, seed, max_elements, include_stable, dtype, max_particles,
                                  lambda log_w, labels, poses: discrete_entropy(log_w))


def expected_object_entropy(belief, grasps: GraspSet, likelihood=None, num_samples: int = 16, seed: int = 0,
                            max_elements: int = 100_000, dtype: torch.dtype = torch.float32, max_particles: int | None = None) -> torch.Tensor:
    """``(G,)``: the expected entropy (nats) of the object's identity after an attempt at each
    grasp, ``E_Z[-sum_k P(k | Z) log P(k | Z)]``, for a belief with an ``object`` site: the same
    simulated readings and updates as ``expected_entropy``, the shake outcome included (the
    update uses it, and whether the grasp held tells the objects apart too), the updated weights
    summed per object. For a belief over one object every value is 0."""
    if _labels(belief) is None:
        return torch.zeros(len(grasps), dtype=torch.float64)
    num_objects = len(belief.object_names)

    def object_entropy(log_w: torch.Tensor, labels: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        members = torch.nn.functional.one_hot(labels, num_objects).to(log_w.dtype)  # (N, O)
        p = torch.softmax(log_w, -1) @ members  # (..., O)
        return -(p * torch.log(p.clamp_min(1e-30))).sum(-1)

    return _expected_after_update(belief, grasps, likelihood, num_samples, seed, max_elements, True, dtype, max_particles, object_entropy)


# The pose features whose weighted covariance ``expected_logdet`` measures: a heading error of
# one radian counts as this many metres, so that position and heading share one unit.
HEADING_SCALE = 0.05  # m per rad
COVARIANCE_JITTER = 1e-3**2  # m^2 added to every variance: a belief collapsed to one particle is finite


def pose_features(poses: torch.Tensor, symmetry: int) -> torch.Tensor:
    """``(N, D)`` features of ``poses (N, 3)``: ``x, y`` and, unless the object is a body of
    revolution (``symmetry`` 0), the heading on the circle of its symmetry, ``HEADING_SCALE / s
    * (cos s theta, sin s theta)`` (a box's ``theta`` and ``theta + pi`` are one feature)."""
    if symmetry == 0:
        return poses[:, :2]
    s = max(1, int(symmetry))
    heading = HEADING_SCALE / s * torch.stack([torch.cos(s * poses[:, 2]), torch.sin(s * poses[:, 2])], -1)
    return torch.cat([poses[:, :2], heading], -1)


def expected_logdet(belief, grasps: GraspSet, likelihood=None, num_samples: int = 16, seed: int = 0, max_elements: int = 100_000,
                    include_stable: bool = False, dtype: torch.dtype = torch.float32, max_particles: int | None = None) -> torch.Tensor:
    """``(G,)``: ``E_Z[log det Cov_{w'(Z, G)}(phi)]``, the expected log-determinant of the
    posterior covariance of the pose features ``phi`` (``pose_features``) after an attempt: an
    information measure that sees where the particles are (the weight entropy does not: two
    particles far apart and two side by side count the same). The same simulated readings and
    updates as ``expected_entropy`` (its docstring), in ``dtype``."""
    symmetry = int(getattr(belief, "symmetry", 1))

    def logdet(log_w: torch.Tensor, labels, poses: torch.Tensor) -> torch.Tensor:
        phi = pose_features(poses, symmetry).to(log_w.dtype)  # (N, D)
        p = torch.softmax(log_w, -1)  # (g, K, N)
        mean = p @ phi  # (g, K, D)
        second = (p @ (phi[:, :, None] * phi[:, None, :]).reshape(len(phi), -1)).reshape(*mean.shape, phi.shape[1])
        cov = second - mean[..., :, None] * mean[..., None, :]
        return torch.logdet(cov + COVARIANCE_JITTER * torch.eye(phi.shape[1], dtype=log_w.dtype))

    return _expected_after_update(belief, grasps, likelihood, num_samples, seed, max_elements, include_stable, dtype, max_particles, logdet)


def _expected_after_update(belief, grasps, likelihood, num_samples, seed, max_elements, include_stable, dtype, max_particles,
                           measure) -> torch.Tensor:
    """``(G,)``: the mean over simulated readings of ``measure(log_w' (g, K, N), labels (N,) or
    None, poses (N, 3))`` of the weights after the update on the particles at ``poses``
    (``expected_entropy`` for the details)."""
    likelihood = _likelihood(belief, likelihood, grasps)
    heads = SENSOR_HEADS + (STABILITY_HEADS if include_stable else ())
    poses, log_w, labels = entropy_particles(belief, max_particles, seed)
    predictive = next_attempt(likelihood, belief, grasps, poses, labels, heads)
    draws = reading_draws(torch.exp(log_w), num_samples, seed)
    log_w = log_w.to(dtype)
    chunk = likelihood_chunk(max_elements, num_samples * len(log_w))

    def mean_measure(part) -> torch.Tensor:
        part = part.to(dtype)
        readings = part.sample(draws, seed, dtype)  # (G_t, K)
        out = torch.empty(part.num_grasps, dtype=dtype)
        for start in range(0, len(out), chunk):
            sl = slice(start, start + chunk)
            ll = part.rows(sl).log_prob(readings.map(lambda t: t[sl]), include_stable)  # (g, K, N), tempered
            out[sl] = measure(log_w + ll, labels, poses).mean(-1)
        return out

    return predictive.scatter(mean_measure)
