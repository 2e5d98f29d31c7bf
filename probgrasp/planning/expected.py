"""Expected stability and expected posterior entropy of candidate grasps, batched over grasps,
particles and simulated readings.

Shapes: ``G`` grasps, ``N`` particles, ``K`` simulated readings per grasp.
"""

from __future__ import annotations

import torch

from probgrasp.belief import discrete_entropy
from probgrasp.gp.prediction import NUM_FINGERS, NUM_JOINTS, NUM_PADS, Prediction, Readings
from probgrasp.model import log_likelihood_matrix
from probgrasp.planning.candidates import GraspSet


def predict_grasps(models, grasps: GraspSet, poses: torch.Tensor) -> Prediction:
    """Predictions for every (grasp, particle) pair, batch ``(G, N)``: one batched call per grasp
    type, scattered back into candidate order."""
    r = grasps.relative(poses)  # (G, N, 3)
    parts = {a: (index, models.predict(r[index], a)) for a, index in grasps.types().items()}
    first = next(iter(parts.values()))[1]
    out = {}
    for name in Prediction.__dataclass_fields__:
        template = getattr(first, name)
        full = torch.empty((len(grasps),) + template.shape[1:], dtype=template.dtype)
        for index, pred in parts.values():
            full[index] = getattr(pred, name)
        out[name] = full
    return Prediction(**out)


def expected_stability(belief, grasps: GraspSet, models=None, measure: str = "shake", pred: Prediction | None = None) -> torch.Tensor:
    """``(G,)``: ``sum_i w_i P(stable | r_i(G))`` (``measure="shake"``), or the expected epsilon
    ``sum_i w_i E[epsilon | r_i(G)]`` (``measure="epsilon"``)."""
    pred = pred if pred is not None else predict_grasps(models or belief.models, grasps, belief.poses)
    if measure == "shake":
        return pred.stable_prob @ belief.weights
    if measure == "epsilon":
        return pred.epsilon_mean @ belief.weights
    raise ValueError(f"unknown stability measure {measure!r}; known: shake, epsilon")


def sample_readings(pred: Prediction, particle_index: torch.Tensor, uniforms: dict[str, torch.Tensor]) -> Readings:
    """Readings ``(G, K)`` drawn from the sensor model at the particles ``particle_index (K,)``
    of every grasp, from shared random numbers (the same for every grasp: common random numbers
    make grasps' expected entropies comparable with little noise).

    ``uniforms``: ``closed (K, 3)``, ``pads (K, 7)``, ``stable (K,)`` in [0, 1);
    ``normal (K, 6)`` standard normals; ``student (G, K, 6)`` standard Student-t draws with each
    grasp's degrees of freedom.
    """
    at = pred.map(lambda t: t[:, particle_index])  # (G, K, ...)
    closed = (uniforms["closed"] < at.closed_prob).repeat_interleave(2, dim=-1)
    joints = torch.where(closed, at.closed_mean + at.closed_scale * uniforms["normal"], at.joint_mean + at.joint_scale * uniforms["student"])
    pads = (uniforms["pads"] < at.pad_prob).to(joints.dtype)
    stable = (uniforms["stable"] < at.stable_prob).to(joints.dtype)
    return Readings(joints, pads, stable)


def draw_random_numbers(belief, joint_df: torch.Tensor, num_samples: int, generator: torch.Generator) -> tuple[torch.Tensor, dict]:
    """Particle indices ``(K,)`` drawn by weight, and the shared random numbers of
    ``sample_readings``; ``joint_df (G, 6)`` are the grasps' Student-t degrees of freedom."""
    K, dtype = num_samples, joint_df.dtype
    index = torch.multinomial(belief.weights, K, replacement=True, generator=generator)
    u = lambda *shape: torch.rand(shape, generator=generator, dtype=dtype)  # noqa: E731
    normal = torch.randn((K, NUM_JOINTS), generator=generator, dtype=dtype)
    # Student-t = normal / sqrt(chi2_df / df): the normals are shared by every grasp; the
    # chi-square depends on df, so it is drawn once per distinct df (one per grasp type).
    student = torch.empty((len(joint_df), K, NUM_JOINTS), dtype=dtype)
    t_normal = torch.randn((K, NUM_JOINTS), generator=generator, dtype=dtype)
    for value in torch.unique(joint_df, dim=0):
        rows = (joint_df == value).all(-1)
        chi2 = torch._standard_gamma((value / 2).expand(K, NUM_JOINTS).contiguous(), generator=generator) * 2
        student[rows] = t_normal / torch.sqrt(chi2 / value)
    return index, {"closed": u(K, NUM_FINGERS), "pads": u(K, NUM_PADS), "stable": u(K), "normal": normal, "student": student}


def expected_entropy(belief, grasps: GraspSet, models=None, num_samples: int = 16, seed: int = 0, pred: Prediction | None = None,
                     max_elements: int = 400_000, include_stable: bool = False, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(G,)``: ``E_Z[H(w'(Z, G))]``, the mean over ``K = num_samples`` simulated readings of the
    discrete entropy of the weights after updating on them.

    A reading is drawn from the predictive mixture (a particle by its weight, then a reading
    from the sensor model at that particle); every particle is reweighted by its likelihood,
    ``(G, K, N)``, processed in chunks of grasps of at most ``max_elements`` likelihoods, in
    ``dtype`` (float32 by default: entropies to about 1e-5, twice as fast).
    As in the paper, only the readings Z are simulated; ``include_stable=True`` also simulates
    and conditions on the shake-test outcome (which the belief update does use).
    """
    pred = pred if pred is not None else predict_grasps(models or belief.models, grasps, belief.poses)
    generator = torch.Generator().manual_seed(seed)
    index, uniforms = draw_random_numbers(belief, pred.joint_df[:, 0, :], num_samples, generator)
    readings = sample_readings(pred, index, uniforms)  # (G, K)
    pred, readings = pred.map(lambda t: t.to(dtype)), Readings(*(t.to(dtype) for t in (readings.joint_angles, readings.pads, readings.stable)))
    log_w = (belief.log_weights - torch.logsumexp(belief.log_weights, 0)).to(dtype)
    N = belief.num_particles
    chunk = max(1, max_elements // (num_samples * N))
    out = torch.empty(len(grasps), dtype=torch.float64)
    for start in range(0, len(grasps), chunk):
        sl = slice(start, start + chunk)
        z = Readings(readings.joint_angles[sl], readings.pads[sl], readings.stable[sl])  # (g, K, ...)
        ll = log_likelihood_matrix(pred.map(lambda t: t[sl]), z, include_stable=include_stable)  # (g, K, N)
        out[sl] = discrete_entropy(log_w + ll).mean(-1)
    return out
