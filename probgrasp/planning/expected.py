"""Expected stability and expected posterior entropy of candidate grasps, batched over grasps,
particles and simulated readings.

Shapes: ``G`` grasps, ``N`` particles, ``K`` simulated readings per grasp. Each decision asks the
models only for the heads it needs: the stability head for expected stability, the sensor heads
for expected entropy (``probgrasp.gp.models.STABILITY_HEADS``, ``SENSOR_HEADS``).

A belief over the object's identity (an ``object`` site, ``ObjectModels``) scores every
candidate against each particle's own object: the models are bound to the particles' labels
(``particle_models``), each object's models predict on that object's particles only, and the
results are scattered back (``probgrasp.identity.ObjectPrediction``), so expected stability and
entropy mix the objects by their particles' weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from probgrasp import sensing
from probgrasp.belief import discrete_entropy, systematic_resample
from probgrasp.gp.models import SENSOR_HEADS, STABILITY_HEADS
from probgrasp.gp.prediction import OffsetPrediction, Prediction, Readings
from probgrasp.identity import ObjectModels, ObjectPrediction
from probgrasp.model import predict_for_likelihood
from probgrasp.planning.candidates import GraspSet
from probgrasp.pose import Grasp

EPSILON_HEADS = ("epsilon",)


@dataclass
class GraspPredictions:
    """Predictions for every (grasp, particle) pair, one ``Prediction`` of batch ``(G_t, N)`` per
    grasp type (types have their own sensor constants): ``parts`` is a list of
    ``(index (G_t,), prediction)``, ``index`` the candidates of that type."""

    parts: list[tuple[torch.Tensor, Prediction]]
    num_grasps: int

    def scatter(self, fn) -> torch.Tensor:
        """``(G,)`` from ``fn(prediction) -> (G_t,)`` per type, in candidate order."""
        out = torch.empty(self.num_grasps, dtype=torch.float64)
        for index, pred in self.parts:
            out[index] = fn(pred).to(torch.float64)
        return out

    def select(self, i: int) -> "GraspPredictions":
        """The predictions of candidate ``i`` alone."""
        for index, pred in self.parts:
            hit = (index == i).nonzero()
            if len(hit):
                k = int(hit[0, 0])
                return GraspPredictions([(torch.zeros(1, dtype=torch.long), pred.map(lambda t: t[k:k + 1]))], 1)
        raise IndexError(f"no candidate {i} among {self.num_grasps}")


def particle_models(models, labels: torch.Tensor | None):
    """``models`` as ``predict_grasps`` needs them for particles of the objects ``labels (N,)``:
    ``ObjectModels`` bound to the labels, anything else unchanged."""
    if isinstance(models, ObjectModels):
        if labels is None:
            raise ValueError(f"{models!r} need the particles' object labels (a belief with an 'object' site)")
        return models.for_particles(labels)
    return models


def predict_grasps(models, grasps: GraspSet, poses: torch.Tensor, heads: tuple[str, ...]) -> GraspPredictions:
    """The ``heads`` for every (grasp, particle) pair: one batched call per grasp type (per
    object too, with models bound to the particles' objects: ``particle_models``), with the
    type's pose offset where it has one (``probgrasp.model.predict_for_likelihood``)."""
    r = grasps.relative(poses)  # (G, N, 3)
    return GraspPredictions([(index, predict_for_likelihood(models, r[index], a, heads)) for a, index in grasps.types().items()], len(grasps))


def expected_stability(belief, grasps: GraspSet, models=None, measure: str = "shake", pred: GraspPredictions | None = None) -> torch.Tensor:
    """``(G,)``: ``sum_i w_i P(stable | r_i(G))`` (``measure="shake"``), or the expected epsilon
    ``sum_i w_i E[epsilon | r_i(G)]`` (``measure="epsilon"``). Predicts only that head."""
    if measure not in ("shake", "epsilon"):
        raise ValueError(f"unknown stability measure {measure!r}; known: shake, epsilon")
    heads = STABILITY_HEADS if measure == "shake" else EPSILON_HEADS
    if pred is None:
        pred = predict_grasps(particle_models(models or belief.models, _labels(belief)), grasps, belief.poses, heads)
    weights = belief.weights

    def mixed(p) -> torch.Tensor:
        values = p.stable_prob if measure == "shake" else p.epsilon_mean  # (G_t, N)
        return values @ weights.to(values.dtype)

    return pred.scatter(mixed)


def _labels(belief, index: torch.Tensor | None = None) -> torch.Tensor | None:
    """The belief's particles' object labels ``(N,)`` (at ``index``), or ``None`` for one object."""
    labels = getattr(belief, "object_labels", None)
    return labels if labels is None or index is None else labels[index]


def reading_draws(weights: torch.Tensor, num_samples: int, seed: int) -> torch.Tensor:
    """Particle indices ``(K,)`` drawn by ``weights (N,)``: where the simulated readings come from."""
    generator = torch.Generator().manual_seed(seed)
    return torch.multinomial(weights, num_samples, replacement=True, generator=generator)


def simulate_readings(pred: Prediction, particle_index: torch.Tensor, seed: int, dtype: torch.dtype = torch.float64):
    """Readings ``(G_t, K)`` from the sensor model of ``pred (G_t, N)`` at the particles
    ``particle_index``: ``(K,)`` the same for every grasp, or ``(G_t, K)`` each grasp's own. The
    random numbers are shared by every grasp (common random numbers make grasps' expected
    values comparable with little noise) and seeded by ``seed`` alone, so that a grasp's
    readings do not depend on which other grasps are scored beside it."""
    if isinstance(pred, ObjectPrediction):
        return _simulate_object_readings(pred, particle_index, seed, dtype)
    # Drawn in float64 whatever ``dtype``: the same seed gives the same readings in any precision.
    noise = sensing.standard_noise((particle_index.shape[-1],), pred.params.to(torch.float64), torch.Generator().manual_seed(seed + 1))
    if particle_index.ndim == 1:
        at = pred.map(lambda t: t[:, particle_index])
    else:
        rows = torch.arange(particle_index.shape[0])[:, None]
        at = pred.map(lambda t: t[rows, particle_index])
    return sensing.sample(at, {k: v.to(dtype) for k, v in noise.items()})


def realised_entropy(models, grasp: Grasp, readings: Readings, poses: torch.Tensor, log_weights: torch.Tensor) -> float:
    """The discrete entropy of the weights ``log_weights (N,)`` of ``poses (N, 3)`` after
    reweighting by one attempt's ``readings`` at ``grasp`` (joints, pads and where the approach
    stopped; not the shake outcome): what ``expected_entropy`` predicts, realised."""
    pred = predict_grasps(models, GraspSet.from_grasps([grasp]), poses, SENSOR_HEADS)
    (_, part), = pred.parts
    ll = tempered_log_prob(part.map(lambda t: t[0]), readings, include_stable=False)  # tempered as updates are
    return float(discrete_entropy(log_weights + ll))


def _simulate_object_readings(pred: ObjectPrediction, particle_index: torch.Tensor, seed: int, dtype: torch.dtype) -> Readings:
    """``simulate_readings`` where each drawn particle's reading comes from its own object's
    sensor model: every object's readings at the draws' positions (the same noise, seeded by
    ``seed``), each draw keeping its own object's. ``particle_index``: ``(K,)`` or ``(G_t, K)``."""
    num_grasps = pred.batch_shape[0]
    index = particle_index.expand(num_grasps, particle_index.shape[-1])  # (G_t, K)
    rows = torch.arange(num_grasps)[:, None]
    labels = pred.labels[index]
    out = None
    for k, members, p in pred.parts:
        position = torch.zeros(pred.num_particles, dtype=torch.long)
        position[members] = torch.arange(len(members))
        noise = sensing.standard_noise((index.shape[1],), p.params.to(torch.float64), torch.Generator().manual_seed(seed + 1))
        local = position[index]
        readings = sensing.sample(p.map(lambda t: t[rows, local]), {n: v.to(dtype) for n, v in noise.items()})
        if out is None:
            out = readings
            continue
        mine = labels == k
        out = Readings(*(torch.where(mine[(...,) + (None,) * (getattr(readings, n).dim() - 2)], getattr(readings, n), getattr(out, n))
                         for n in ("joint_angles", "pads", "approach", "stable")))
    return out


def likelihood_chunk(pred, max_elements: int, per_grasp: int) -> int:
    """Grasps per chunk of a batched likelihood with ``per_grasp`` entries per grasp (``K * N``),
    so that a chunk holds at most ``max_elements``: a pose offset's ``Q`` shifts count (each
    entry is ``Q`` terms before the mixture), and for several objects the largest ``Q``."""
    parts = [p for _, _, p in pred.parts] if isinstance(pred, ObjectPrediction) else [pred]
    shifts = max(p.pred.batch_shape[-1] if isinstance(p, OffsetPrediction) else 1 for p in parts)
    return max(1, max_elements // (per_grasp * shifts))


def update_rate(pred):
    """The learning rate an update with ``pred``'s readings uses: its models' own
    (``sensing.learning_rate``), or for an ``ObjectPrediction`` the objects' common one."""
    if isinstance(pred, ObjectPrediction):
        return pred.learning_rate
    return sensing.learning_rate(pred.params)


def tempered_log_prob(pred, readings: Readings, include_stable: bool) -> torch.Tensor:
    """``(..., N)``: ``sensing.log_prob`` of ``readings (..., 1)`` under ``pred (..., N)`` times the
    learning rate an update uses (``update_rate``); for an ``ObjectPrediction`` each particle
    under its own object's model."""
    if isinstance(pred, ObjectPrediction):
        density = pred.assemble(lambda p: sensing.log_prob(p, readings, include_stable))
    else:
        density = sensing.log_prob(pred, readings, include_stable)
    return density * update_rate(pred)


def entropy_particles(belief, max_particles: int | None, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The particles the expected entropy is computed on: all of them (poses ``(N, 3)`` and
    normalised log-weights ``(N,)``), or above ``max_particles`` a systematic resample of that
    many, equally weighted (an unbiased thinning of the belief: the cost of the ``(G, K, N)``
    likelihoods and of the sensor predictions falls with it)."""
    poses, log_w, _ = _entropy_subset(belief, max_particles, seed)
    return poses, log_w


def entropy_view(belief, models, max_particles: int | None, seed: int) -> tuple[torch.Tensor, torch.Tensor, object]:
    """``entropy_particles``' poses and log-weights, and ``models`` (default the belief's) bound to
    those particles (their objects, for a belief over the object's identity; ``particle_models``)."""
    poses, log_w, _, models = _bound_subset(belief, models, max_particles, seed)
    return poses, log_w, models


def _bound_subset(belief, models, max_particles: int | None, seed: int):
    """``entropy_view`` with the subsample's object labels ``(M,)`` (``None`` for one object):
    ``(poses, log_w, labels, models)``."""
    poses, log_w, index = _entropy_subset(belief, max_particles, seed)
    labels = _labels(belief, index)
    return poses, log_w, labels, particle_models(models or belief.models, labels)


def _entropy_subset(belief, max_particles: int | None, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``entropy_particles`` and the subsample's indices (``None``: every particle)."""
    log_w = belief.log_weights - torch.logsumexp(belief.log_weights, 0)
    if max_particles is None or belief.num_particles <= max_particles:
        return belief.poses, log_w, None
    index = systematic_resample(log_w, torch.Generator().manual_seed(seed + 2), max_particles)
    return belief.poses[index], torch.full((max_particles,), -math.log(max_particles), dtype=log_w.dtype), index


def expected_entropy(belief, grasps: GraspSet, models=None, num_samples: int = 16, seed: int = 0, pred: GraspPredictions | None = None,
                     max_elements: int = 100_000, include_stable: bool = False, dtype: torch.dtype = torch.float32,
                     max_particles: int | None = None) -> torch.Tensor:
    """``(G,)``: ``E_Z[H(w'(Z, G))]``, the mean over ``K = num_samples`` simulated readings of the
    discrete entropy of the weights after updating on them.

    A reading is drawn from the predictive mixture (a particle by its weight, then a reading
    from the sensor model at that particle: joints, pads and where the approach stopped); every
    particle is reweighted by its likelihood, ``(G, K, N)``, processed in chunks of grasps of at
    most ``max_elements`` likelihoods (small enough to stay in cache), in ``dtype`` (float32 by
    default: entropies to about 1e-5, twice as fast). As in the paper, the shake outcome is not
    simulated unless ``include_stable=True`` (the belief update does use it). ``max_particles``:
    compute it on a systematic subsample of that many particles (``entropy_particles``);
    ``pred``, if given, must then be for those particles.
    """
    return _expected_after_update(belief, grasps, models, num_samples, seed, pred, max_elements, include_stable, dtype, max_particles,
                                  lambda log_w, labels: discrete_entropy(log_w))


def expected_object_entropy(belief, grasps: GraspSet, models=None, num_samples: int = 16, seed: int = 0,
                            max_elements: int = 100_000, dtype: torch.dtype = torch.float32, max_particles: int | None = None) -> torch.Tensor:
    """``(G,)``: the expected entropy (nats) of the object's identity after an attempt at each
    grasp, ``E_Z[-sum_k P(k | Z) log P(k | Z)]``, for a belief with an ``object`` site: the same
    simulated readings and updates as ``expected_entropy``, the shake outcome included (the
    update uses it, and whether the grasp held tells the objects apart too), the updated weights
    summed per object. For a belief over one object every value is 0."""
    labels = _labels(belief)
    if labels is None:
        return torch.zeros(len(grasps), dtype=torch.float64)
    num_objects = len(belief.object_names)

    def object_entropy(log_w: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        members = torch.nn.functional.one_hot(labels, num_objects).to(log_w.dtype)  # (N, O)
        p = torch.softmax(log_w, -1) @ members  # (..., O)
        return -(p * torch.log(p.clamp_min(1e-30))).sum(-1)

    return _expected_after_update(belief, grasps, models, num_samples, seed, None, max_elements, True, dtype, max_particles, object_entropy)


def _expected_after_update(belief, grasps, models, num_samples, seed, pred, max_elements, include_stable, dtype, max_particles, measure) -> torch.Tensor:
    """``(G,)``: the mean over simulated readings of ``measure(log_w' (g, K, N), labels (N,) or
    None)`` of the weights after the update (``expected_entropy`` for the details)."""
    heads = SENSOR_HEADS + (STABILITY_HEADS if include_stable else ())
    poses, log_w, labels, models = _bound_subset(belief, models, max_particles, seed)
    if pred is None:
        pred = predict_grasps(models, grasps, poses, heads)
    draws = reading_draws(torch.exp(log_w), num_samples, seed)
    log_w = log_w.to(dtype)
    N = len(log_w)

    def mean_measure(p: Prediction) -> torch.Tensor:
        p = p.to(dtype)
        chunk = likelihood_chunk(p, max_elements, num_samples * N)
        readings = simulate_readings(p, draws, seed, dtype)  # (G_t, K)
        out = torch.empty(p.batch_shape[0], dtype=dtype)
        for start in range(0, len(out), chunk):
            sl = slice(start, start + chunk)
            ll = tempered_log_prob(p.map(lambda t: t[sl, None]), readings.map(lambda t: t[sl, :, None]), include_stable)  # (g, K, N)
            out[sl] = measure(log_w + ll, labels).mean(-1)
        return out

    return pred.scatter(mean_measure)
