"""The pose offset shared by an attempt's readings: one mixture density over the shifts, the
same in the Pyro model, the planners' batched path and the sampler; its scale chosen by
held-out NLPD."""

import dataclasses

import pytest
import torch

from probgrasp import model as gm
from probgrasp import sensing
from probgrasp.gp import pose_offset
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.prediction import OFFSET_WEIGHTS, OffsetPrediction, offset_rule
from probgrasp.planning import GraspSet, expected_entropy, predict_grasps
from probgrasp.pose import Grasp, Pose2D

SCALE = (0.0, 0.004)


@pytest.fixture(scope="module")
def box_with_offset():
    """The box's models with a pose offset and without their stretch (``test_stretch`` covers
    it), so that the belief's likelihood is the mixture density itself."""
    models = load_models("box")
    for type_models in models.types.values():
        type_models.constants["offset_scale"] = torch.tensor(SCALE, dtype=torch.float64)
        type_models.constants.pop("stretch", None)
        type_models.refresh()
    return models


def poses(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=g, dtype=torch.float64) * torch.tensor([0.01, 0.01, 0.3], dtype=torch.float64)


def test_offset_rule_weights_and_axes():
    params = load_models("cylinder").types["side"].params
    assert offset_rule(dataclasses.replace(params, offset_scale=None)) is None
    assert offset_rule(dataclasses.replace(params, offset_scale=torch.zeros(2, dtype=torch.float64))) is None
    shifts, log_w = offset_rule(dataclasses.replace(params, offset_scale=torch.tensor([0.0, 0.004], dtype=torch.float64)))
    assert shifts.shape == (3, 3) and torch.allclose(log_w.exp(), torch.tensor(OFFSET_WEIGHTS, dtype=torch.float64))
    assert (shifts[:, [0, 2]] == 0).all() and torch.allclose(shifts[:, 1], torch.tensor([-1, 0, 1], dtype=torch.float64) * 0.004 * 3 ** 0.5)
    shifts, log_w = offset_rule(dataclasses.replace(params, offset_scale=torch.tensor([0.002, 0.004], dtype=torch.float64)))
    assert shifts.shape == (9, 3) and abs(float(log_w.exp().sum()) - 1) < 1e-12
    # the rule's second moment is the scale's: exact for a Gaussian
    assert torch.allclose((log_w.exp()[:, None] * shifts[:, :2] ** 2).sum(0), torch.tensor([0.002, 0.004], dtype=torch.float64) ** 2)


def test_mixture_density_is_the_weighted_sum_over_shifts(box_with_offset):
    r = poses(30)
    pred = box_with_offset.predict_shifted(r, "side")
    assert isinstance(pred, OffsetPrediction) and pred.batch_shape == (30,)
    readings = sensing.sample(pred, sensing.standard_noise((30,), pred.params, torch.Generator().manual_seed(1)))
    shifts, log_w = offset_rule(pred.params)
    by_hand = torch.logsumexp(torch.stack([sensing.log_prob(box_with_offset.predict(r + s, "side"), readings) for s in shifts]) + log_w[:, None], 0)
    torch.testing.assert_close(sensing.log_prob(pred, readings), by_hand, rtol=1e-10, atol=1e-10)
    sites = sensing.site_log_probs(pred, readings)
    torch.testing.assert_close(sum(sites.values()), by_hand, rtol=1e-10, atol=1e-10)
    # each site is the conditional given the ones before it: the approach's is its own mixture
    by_hand_d = torch.logsumexp(torch.stack([sensing.approach_log_prob(box_with_offset.predict(r + s, "side"), readings.approach) for s in shifts])
                                + log_w[:, None], 0)
    torch.testing.assert_close(sites["approach"], by_hand_d, rtol=1e-10, atol=1e-10)


def test_pyro_model_scores_the_mixture(box_with_offset):
    grasp = Grasp(0.01, -0.005, 0.4)
    particles = poses(40, seed=2)
    pred = box_with_offset.predict_shifted(grasp.relative(Pose2D.from_tensor(particles)).as_tensor(), "side", gm.LIKELIHOOD_HEADS)
    z = sensing.sample(pred, sensing.standard_noise((), pred.params, torch.Generator().manual_seed(3))).map(lambda t: t[0])
    expected = sensing.log_prob(pred, z) * sensing.learning_rate(pred.params)
    torch.testing.assert_close(gm.log_likelihood(box_with_offset, grasp, z, particles), expected, rtol=1e-9, atol=1e-9)


def test_sampler_draws_the_shifts_by_their_weights(box_with_offset):
    """Readings drawn with the shift's uniform in each third of (0, 1) are the readings of the
    prediction at that shift (the same other random numbers)."""
    r = poses(5, seed=4)
    pred = box_with_offset.predict_shifted(r, "side")
    shifts, _ = offset_rule(pred.params)
    noise = sensing.standard_noise((5,), pred.params, torch.Generator().manual_seed(5))
    for u, q in ((0.1, 0), (0.5, 1), (0.9, 2)):
        noise["offset"] = torch.full((5,), u, dtype=torch.float64)
        drawn = sensing.sample(pred, noise)
        at = sensing.sample(box_with_offset.predict(r + shifts[q], "side"), noise)
        # (the fast path predicts in float32: one batch against another agree to about 1e-5)
        torch.testing.assert_close(drawn.joint_angles, at.joint_angles, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(drawn.approach, at.approach, rtol=1e-4, atol=1e-6)
        assert torch.equal(drawn.pads, at.pads)


def test_planners_batched_path_uses_the_mixture(box_with_offset):
    """The (G, K, N) likelihoods behind expected entropy are the mixture's, and a belief over
    a type with an offset plans without error at the shapes of the batched path."""
    from probgrasp.belief import ParticleBelief
    from probgrasp.priors import large_uncertainty

    particles = poses(20, seed=6)
    chosen = [Grasp(0.0, 0.0, 0.0), Grasp(0.005, 0.0, 1.0)]
    grasps = GraspSet.from_grasps(chosen)
    pred = predict_grasps(box_with_offset, grasps, particles, ("closed", "joints", "pads", "approach_free", "approach", "stable"))
    (_, part), = pred.parts
    assert isinstance(part, OffsetPrediction) and part.batch_shape == (2, 20)
    readings = sensing.sample(part, sensing.standard_noise((2, 20), part.params, torch.Generator().manual_seed(7)))
    batched = sensing.log_prob(part.map(lambda t: t[:, None]), readings.map(lambda t: t[:, :, None]))  # (G, K, N)
    for g in range(2):
        one = readings.map(lambda t: t[g, 3])
        torch.testing.assert_close(batched[g, 3], gm.log_likelihood(box_with_offset, chosen[g], one, particles)
                                   / sensing.learning_rate(part.params), rtol=1e-6, atol=1e-6)
    prior = large_uncertainty()
    belief = ParticleBelief(prior, box_with_offset, {"x": particles[:, 0], "y": particles[:, 1], "theta": particles[:, 2]},
                            torch.full((20,), -torch.log(torch.tensor(20.0, dtype=torch.float64))))
    values = expected_entropy(belief, grasps, num_samples=4)
    assert values.shape == (2,) and torch.isfinite(values).all()


def test_scale_choice_is_the_simplest_within_one_standard_error():
    """Fewest axes, then smallest scales, among grid points whose paired NLPD gap to the best
    is within one standard error."""
    g = torch.Generator().manual_seed(0)
    base = -20.0 + torch.randn(400, generator=g, dtype=torch.float64)
    e = torch.randn(400, generator=g, dtype=torch.float64)
    e = (e - e.mean()) / e.std()
    # log-densities whose paired gaps have exactly the mean m_best - m and the spread 0.1 |s_best - s|
    point = lambda m, s: base + m + 0.1 * s * e  # noqa: E731
    densities = {(0.0, 0.0): point(0, 0), (0.0, 0.004): point(0.20, 1), (0.0, 0.008): point(0.205, -1), (0.004, 0.004): point(0.30, 1)}
    assert pose_offset.choose_scale(densities) == (0.004, 0.004)  # a second axis worth 0.1 nats, several standard errors
    densities[(0.004, 0.004)] = point(0.202, 1)
    assert pose_offset.choose_scale(densities) == (0.0, 0.004)  # 8 mm and two axes within one standard error (0.01) of 4 mm
    assert pose_offset.choose_scale({(0.0, 0.0): point(0, 0), (0.0, 0.004): point(0.003, 1)}) == (0.0, 0.0)


def test_offset_nlpd_matches_the_density():
    """``offset_log_densities`` with no offset is the held-out NLPD of the point density."""
    from experiments.sandwich_sites import held_out

    models = load_models("cylinder")
    data = held_out(models, "side", 0)
    data = data.subset(list(range(40)))
    type_models = models.types["side"]
    r = torch.as_tensor(data.relative, dtype=torch.float64)
    pred = models.predict_with_model(r, "side")
    direct = -float(sensing.log_prob(pred, data.readings()).mean())
    assert abs(-float(pose_offset.offset_log_densities(type_models, data, (0.0, 0.0)).mean()) - direct) < 1e-8
    assert -float(pose_offset.offset_log_densities(type_models, data, (0.0, 0.004)).mean()) != pytest.approx(direct)


def test_readings_given_the_approach_come_from_the_shift_it_points_to(box_with_offset):
    """``ReadingDistribution.sample`` with an offset draws the shift from its posterior given
    ``d``: with the shifts' approach stops far apart, a ``d`` at the last shift's gives the
    joints of that shift, not of the others."""
    r = torch.zeros(1, 3, dtype=torch.float64)
    pred = box_with_offset.predict_shifted(r, "side")
    inner = pred.pred
    inner.approach_free_prob = torch.full_like(inner.approach_free_prob, 1e-6)
    inner.approach_mean = torch.tensor([[0.00, 0.02, 0.04]], dtype=torch.float64)
    inner.approach_scale = torch.full_like(inner.approach_scale, 1e-3)
    inner.closed_prob = torch.full_like(inner.closed_prob, 1e-6)
    inner.joint_mean = torch.tensor([0.2, 0.5, 0.8], dtype=torch.float64)[None, :, None].expand(1, 3, 6).clone()
    d = torch.tensor([0.04], dtype=torch.float64)
    torch.manual_seed(0)
    z = sensing.ReadingDistribution(pred, d).sample((400,))  # (400, 1, 13)
    joints = z[..., :6].mean((0, 1))
    assert torch.allclose(joints, torch.full((6,), 0.8, dtype=torch.float64), atol=0.05), joints
    # the density agrees: the readings are scored as coming from that shift
    posterior = sensing.ReadingDistribution(pred, d).shift_log_posterior(z[:5]).exp()
    assert (posterior[..., 2] > 0.99).all()


def test_objects_with_and_without_an_offset_in_one_belief(box_with_offset):
    """Over the object's identity, each particle is scored by its own object's likelihood: the
    box's mixture, the cylinder's point density, at the objects' common learning rate."""
    from probgrasp.identity import ObjectModels

    cylinder = load_models("cylinder")
    models = ObjectModels([box_with_offset, cylinder])
    grasp = Grasp(0.0, 0.005, 0.3)
    particles = poses(30, seed=8)
    labels = torch.tensor([0, 1] * 15)
    rel = grasp.relative(Pose2D.from_tensor(particles)).as_tensor()
    pred = box_with_offset.predict_shifted(rel, "side", gm.LIKELIHOOD_HEADS)
    z = sensing.sample(pred, sensing.standard_noise((), pred.params, torch.Generator().manual_seed(9))).map(lambda t: t[0])
    mixed = gm.log_likelihood(models, grasp, z, particles, labels)
    rates = [float(sensing.learning_rate(m.types["side"].params)) for m in (box_with_offset, cylinder)]
    for k, m in enumerate((box_with_offset, cylinder)):
        mine = labels == k
        own = gm.log_likelihood(m, grasp, z, particles[mine]) / rates[k]
        torch.testing.assert_close(mixed[mine], own * min(rates), rtol=1e-6, atol=1e-6)


def test_knee_scales_the_offset_with_the_distance_from_the_object():
    """With ``offset_knee`` the shifts at ``r`` are ``min(1, |r_xy| / knee)`` of the full ones:
    none at the centred grasp, the full offset from the knee on; the mixture density is the
    weighted sum over those shifts."""
    from probgrasp.gp.prediction import shifted_poses

    models = load_models("box")
    type_models = models.types["side"]
    type_models.constants.update(offset_scale=torch.tensor(SCALE, dtype=torch.float64), offset_knee=torch.tensor(0.02, dtype=torch.float64))
    type_models.refresh()
    r = torch.tensor([[0.0, 0.0, 0.3], [0.006, -0.008, 0.1], [0.03, 0.01, -1.0]], dtype=torch.float64)
    at, log_w = shifted_poses(r, type_models.params)
    full, _ = offset_rule(type_models.params)
    torch.testing.assert_close(at - r[:, None], torch.stack([0 * full, 0.5 * full, full]))
    stacked, _ = shifted_poses(torch.stack([r, r.flip(0)]), type_models.params)  # (S, n, 3) -> (S, n, Q, 3)
    assert stacked.shape == (2, 3, len(log_w), 3)
    torch.testing.assert_close(stacked[0], at)
    torch.testing.assert_close(stacked[1], at.flip(0))
    pred = models.predict_shifted(r, "side")
    readings = sensing.sample(pred, sensing.standard_noise((3,), pred.params, torch.Generator().manual_seed(8)))
    by_hand = torch.logsumexp(torch.stack([sensing.log_prob(models.predict(at[:, q], "side"), readings) for q in range(len(log_w))])
                              + log_w[:, None], 0)
    # (the fast path predicts in float32: one batch against another agree to about 1e-5)
    torch.testing.assert_close(sensing.log_prob(pred, readings), by_hand, rtol=1e-5, atol=1e-4)
    # at the centred grasp the mixture is the point density
    torch.testing.assert_close(by_hand[0], sensing.log_prob(models.predict(r[:1], "side"), readings.map(lambda t: t[:1]))[0], rtol=1e-5, atol=1e-4)


def test_rules_pick_the_best_or_the_simplest_close_point():
    """``best`` takes the smallest NLPD; ``1se`` prefers no knee among points within one standard error."""
    g = torch.Generator().manual_seed(1)
    base = -20.0 + torch.randn(400, generator=g, dtype=torch.float64)
    e = torch.randn(400, generator=g, dtype=torch.float64)
    e = (e - e.mean()) / e.std()
    densities = {(0.0, 0.0, 0.0): base, (0.0, 0.004, 0.0): base + 0.2 + 0.1 * e, (0.0, 0.004, 0.02): base + 0.203 + 0.2 * e}
    assert pose_offset.choose_scale(densities, "best") == (0.0, 0.004, 0.02)
    assert pose_offset.choose_scale(densities, "1se") == (0.0, 0.004, 0.0)
    # fewer axes before no knee: one axis with a knee is simpler than two without; among knees the largest
    close = {(0.0, 0.0, 0.0): base, (0.004, 0.004, 0.0): base + 0.2 + 0.1 * e, (0.0, 0.004, 0.01): base + 0.2 + 0.1 * e,
             (0.0, 0.004, 0.04): base + 0.2 + 0.1 * e}
    assert pose_offset.choose_scale(close, "1se") == (0.0, 0.004, 0.04)
    with pytest.raises(ValueError, match="unknown offset rule"):
        pose_offset.choose_scale(densities, "median")
    assert len(pose_offset.grid_points()) == 1 + (len(pose_offset.GRID_M) ** 2 - 1) * len(pose_offset.KNEES_M)


def test_offset_constants_round_trip_and_bad_ones_are_refused(tmp_path):
    """A checkpoint with a knee loads back the same; a knee that is not a non-negative scalar, or
    a scale that is not two non-negative numbers, is refused on load."""
    from probgrasp.gp.checkpoint import CheckpointError, save_models

    models = load_models("cylinder")
    side = models.types["side"]
    side.constants.update(offset_scale=torch.tensor([0.0, 0.004], dtype=torch.float64), offset_knee=torch.tensor(0.02, dtype=torch.float64))
    side.refresh()
    path = save_models(models, tmp_path / "models.pt", {})
    again = load_models(path).types["side"].params
    assert float(again.offset_knee) == 0.02 and again.offset_scale.tolist() == [0.0, 0.004]
    for key, bad in (("offset_knee", torch.tensor([0.01, 0.02], dtype=torch.float64)), ("offset_knee", torch.tensor(-0.01, dtype=torch.float64)),
                     ("offset_scale", torch.tensor([0.004], dtype=torch.float64))):
        side.constants[key] = bad
        save_models(models, tmp_path / "bad.pt", {})
        with pytest.raises(CheckpointError, match=key):
            load_models(tmp_path / "bad.pt")
        side.constants.update(offset_scale=torch.tensor([0.0, 0.004], dtype=torch.float64), offset_knee=torch.tensor(0.02, dtype=torch.float64))
