"""The object's identity as a latent site: the prior, the model's per-particle objects, the Gibbs
move over the object, the planners' mixing and an episode with ``object=``, on the shipped models
read with calibrations whose rates differ by object (so that the common rate is seen), compared
with single-object computations, never with numbers from the checkpoints."""

import math

import pytest
import torch

from probgrasp import load_models
from probgrasp import model as gm
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.inference.kernels import GibbsSweep
from probgrasp.inference.smc import object_counts
from probgrasp.inference.summaries import discrete_entropy
from probgrasp.inference.target import Target
from probgrasp.gp.prediction import Readings
from probgrasp.identity import ObjectLikelihood, ObjectModels
from probgrasp.likelihood import SENSOR_HEADS, Calibration, GraspLikelihood, TypeCalibration
from probgrasp.likelihood.joint import likelihood_for
from probgrasp.planning import candidate_grasps, expected_entropy, expected_stability, make_planner
from probgrasp.planning.candidates import canonical_grasps
from probgrasp.planning.expected import expected_object_entropy, reading_draws
from probgrasp.pose import Grasp, GraspSet
from probgrasp.priors import large_uncertainty, small_uncertainty, unknown_object

OBJECTS = ["box", "cylinder", "mug"]
RATES = {"box": (0.7, 0.9), "cylinder": (1.0, 1.0), "mug": (0.5, 0.8)}  # (side, top): the common rates are 0.5 and 0.8


@pytest.fixture(scope="module")
def models():
    loaded = ObjectModels.load(OBJECTS)
    return ObjectLikelihood([GraspLikelihood(m, Calibration({"side": TypeCalibration(share=0.5, rate=RATES[m.object_name][0]),
                                                              "top": TypeCalibration(rate=RATES[m.object_name][1])}))
                             for m in loaded.models])


def readings(seed: int = 0) -> Readings:
    g = torch.Generator().manual_seed(seed)
    joints = 0.6 + 0.3 * torch.rand(6, generator=g, dtype=torch.float64)
    return Readings(joints, torch.tensor([1.0, 1, 0, 1, 0, 0, 0], dtype=torch.float64), torch.tensor(0.004, dtype=torch.float64),
                    torch.tensor(0.0, dtype=torch.float64))


ATTEMPTS = [(Grasp(0.01, 0.0, 0.3), readings(0)), (Grasp(0.0, -0.01, 1.9, approach="top"), readings(1)), (Grasp(0.012, 0.002, 0.35), readings(2))]
COMMON = torch.tensor([0.5, 0.8, 0.5], dtype=torch.float64)  # each attempt's common rate (side, top, side)


# -- the prior ---------------------------------------------------------------------------------
def test_unknown_object_prior_sites_and_probabilities():
    prior = unknown_object(OBJECTS, pose=small_uncertainty(), probs=[2, 1, 1])
    assert gm.check_prior(prior) == ("object", "x", "y", "theta")
    assert prior.objects == tuple(OBJECTS)
    torch.testing.assert_close(prior.probs, torch.tensor([0.5, 0.25, 0.25], dtype=torch.float64))
    values = gm.sample_prior(prior, 20000, seed=0)
    freq = torch.bincount(values["object"], minlength=3).double() / 20000
    torch.testing.assert_close(freq, prior.probs, atol=0.015, rtol=0)
    assert float(values["x"].std()) == pytest.approx(0.01, rel=0.05)  # the pose prior's
    uniform = unknown_object(OBJECTS)  # default: uniform, large pose uncertainty
    torch.testing.assert_close(uniform.probs, torch.full((3,), 1 / 3, dtype=torch.float64))
    assert "large_uncertainty" in repr(uniform) and "cylinder" in repr(uniform)


@pytest.mark.parametrize("objects, kwargs, error, match", [
    (["box", "sphere"], {}, ValueError, "sphere"),
    ("box", {}, TypeError, "list of object names"),
    ([], {}, TypeError, "non-empty"),
    (["box", "box"], {}, ValueError, "distinct"),
    (["box", "mug"], {"probs": [1.0]}, ValueError, "probs"),
    (["box", "mug"], {"probs": [1.0, -1.0]}, ValueError, "probs"),
    (["box", "mug"], {"pose": 3}, TypeError, "pose"),
])
def test_unknown_object_prior_refuses_bad_input(objects, kwargs, error, match):
    with pytest.raises(error, match=match):
        unknown_object(objects, **kwargs)


def test_object_likelihoods_refuse_wrong_use(models):
    prior = unknown_object(OBJECTS)
    values = gm.sample_prior(prior, 5, seed=0)
    with pytest.raises(TypeError, match="ObjectModels"):
        gm.log_joint(prior, models.of("box"), ATTEMPTS, values)
    with pytest.raises(ValueError, match="objects"):
        gm.log_joint(unknown_object(["box", "cylinder"]), models, ATTEMPTS, values)
    pose_only = {k: v for k, v in values.items() if k != "object"}
    with pytest.raises(ValueError, match="object' site"):
        gm.log_joint(large_uncertainty(), models, ATTEMPTS, pose_only)
    with pytest.raises(ValueError, match="labels"):
        models.log_likelihood(ATTEMPTS, torch.zeros(4, 3, dtype=torch.float64), torch.tensor([0, 1, 5, 0]))


# -- the model ---------------------------------------------------------------------------------
def test_per_particle_objects_match_single_object_likelihoods(models):
    """Every particle's log joint is its own object's untempered likelihood at the objects' common
    rates, plus its pose prior and log P(object)."""
    prior = unknown_object(OBJECTS, probs=[0.5, 0.3, 0.2])
    values = gm.sample_prior(prior, 60, seed=4)
    assert set(values["object"].tolist()) == {0, 1, 2}
    mixed = gm.log_joint(prior, models, ATTEMPTS, values)
    pose = {k: v for k, v in values.items() if k != "object"}
    poses = torch.stack([values[k] for k in ("x", "y", "theta")], -1)
    rows = models.attempt_log_likelihoods(ATTEMPTS, poses, values["object"])
    for k, name in enumerate(OBJECTS):
        own = models.of(name).attempt_log_likelihoods(ATTEMPTS, poses, tempered=False)  # (T, N)
        mine = values["object"] == k
        torch.testing.assert_close(rows[:, mine], (own * COMMON[:, None])[:, mine], rtol=1e-10, atol=1e-9)
        expected = gm.log_prior(prior.pose, pose) + (own * COMMON[:, None]).sum(0) + math.log(float(prior.probs[k]))
        torch.testing.assert_close(mixed[mine], expected[mine], rtol=1e-8, atol=1e-9)  # float32 predictions round by the batch they are in
    assert models.rate("side") == 0.5 and models.rate("top") == 0.8


def test_model_samples_each_particles_readings_from_its_object(models):
    """An unobserved attempt is sampled from each particle's own object: shapes and supports hold."""
    from pyro import poutine

    trace = poutine.trace(gm.grasp_model).get_trace(unknown_object(OBJECTS), models, [(Grasp(0.0, 0.0, 0.0), None)], 30)
    z = trace.nodes["z_0"]["value"]
    assert z.shape == (30, 14) and torch.isfinite(z).all() and ((z[:, 6:13] == 0) | (z[:, 6:13] == 1)).all()


# -- the belief: Gibbs over the object ---------------------------------------------------------
def model_reading(likelihood, grasp: Grasp, pose, seed: int) -> Readings:
    """One reading drawn from an object's likelihood at ``pose`` (no earlier attempt)."""
    (_, part), = likelihood.next_attempt([], GraspSet.from_grasps([grasp]), torch.tensor([pose], dtype=torch.float64)).parts
    return part.sample(torch.zeros(1, dtype=torch.long), seed).map(lambda t: t[0, 0])


def test_gibbs_move_draws_the_exact_conditional_of_the_object(models):
    """Copies of the three poses (of 400 prior draws) whose object is most uncertain after a
    reading from the cylinder's model, one sweep: each copy's object frequency matches
    ``P(k | pose, data) ∝ P(k) prod_t L_k(pose)`` computed from the single-object models, each at
    the objects' common learning rate (as the weights are: at its own, the move would carry the
    particles to the objects of the largest rates)."""
    prior = unknown_object(OBJECTS, probs=[0.2, 0.3, 0.5])
    grasp = Grasp(0.05, 0.0, 0.4)
    attempts = [(grasp, model_reading(models.of("cylinder"), grasp, (0.0, 0.0, 0.3), seed=0))]
    drawn = gm.sample_prior(large_uncertainty(), 400, seed=1)
    candidates = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
    own = torch.stack([models.of(k).log_likelihood(attempts, candidates, tempered=False) for k in range(3)], 1)  # (400, K)
    log_l = own * models.rate("side")
    exact = torch.softmax(log_l + torch.log(prior.probs), 1)
    ambiguous = torch.argsort((exact * exact).sum(1))[:3]  # least concentrated
    poses, exact = candidates[ambiguous], exact[ambiguous]
    assert float(exact.max()) < 0.9  # the test means something: no pose's object is (nearly) certain
    copies = 4000
    rep = poses.repeat_interleave(copies, 0)
    values = {"object": torch.zeros(len(rep), dtype=torch.long), "x": rep[:, 0], "y": rep[:, 1], "theta": rep[:, 2]}
    belief = ParticleBelief(prior, models, values, torch.full((len(rep),), -math.log(len(rep)), dtype=torch.float64), seed=3)
    sweep = GibbsSweep(gm.discrete_sites(prior))
    moved = sweep.move(values, None, Target(prior, belief.likelihood, attempts), belief.generator)[0]
    freq = torch.stack([torch.bincount(moved["object"][i * copies:(i + 1) * copies], minlength=3) for i in range(3)]).double() / copies
    sigma = torch.sqrt(exact * (1 - exact) / copies)
    assert (torch.abs(freq - exact) <= 4 * sigma + 1e-3).all(), (freq, exact)
    assert torch.equal(moved["x"], values["x"])  # the pose is left as it was
    prior_only = sweep.move(values, None, Target(prior, belief.likelihood, []), torch.Generator().manual_seed(4))[0]  # no data: the prior
    torch.testing.assert_close(torch.bincount(prior_only["object"], minlength=3).double() / len(rep), prior.probs, atol=0.01, rtol=0)


def test_belief_reports_object_probs_and_views_given_an_object(models):
    prior = unknown_object(OBJECTS, probs=[0.6, 0.3, 0.1])
    belief = ParticleBelief.from_prior(prior, 3000, seed=0, models=models)
    probs = belief.object_probs()
    assert list(probs) == OBJECTS and sum(probs.values()) == pytest.approx(1.0)
    assert probs["box"] == pytest.approx(0.6, abs=0.03)
    assert belief.summary()["object_probs"] == probs
    assert belief.most_probable_object() == "box"
    box = belief.given_object("box")
    assert box.likelihood is models.of("box") and box.num_particles == int((belief.object_labels == 0).sum())
    assert float(box.weights.sum()) == pytest.approx(1.0) and "object" not in box.values
    # Mean and covariance: given the most probable object, modulo its symmetry (the box's, 2).
    torch.testing.assert_close(belief.mean(), box.mean())
    torch.testing.assert_close(belief.covariance(), box.covariance())
    assert belief.symmetry == 2
    with pytest.raises(ValueError, match="sphere"):
        belief.given_object("sphere")
    known = ParticleBelief.from_prior(large_uncertainty(), 50, seed=0, models=models.of("mug"))
    assert known.object_probs() == {"mug": 1.0} and known.object_labels is None


def test_update_with_objects_reweights_each_particle_by_its_own_object(models):
    prior = unknown_object(OBJECTS)
    config = BeliefConfig(ess_threshold=0.0, min_log_likelihood=-math.inf)  # reweighting alone
    belief = ParticleBelief.from_prior(prior, 400, seed=1, models=models, config=config)
    grasp = Grasp(0.0, 0.0, 0.4)
    reading = model_reading(models.of("mug"), grasp, (0.0, 0.0, 0.3), seed=2)
    expected = torch.zeros(400, dtype=torch.float64)
    for k, name in enumerate(OBJECTS):
        mine = belief.object_labels == k
        # its own object's likelihood, at the objects' common learning rate instead of its own
        expected[mine] = models.of(name).log_likelihood([(grasp, reading)], belief.poses[mine], tempered=False) * models.rate("side")
    expected = belief.log_weights + expected
    info = belief.update(grasp, reading)
    assert not info.resampled and not info.recovered
    torch.testing.assert_close(belief.log_weights, expected - torch.logsumexp(expected, 0))
    assert sum(belief.object_probs().values()) == pytest.approx(1.0)
    assert belief.most_probable_object() == "mug"  # one centred grasp on the mug tells it apart


def test_reference_object_probs_weigh_every_object_at_the_common_rate(models):
    """experiments.identity's reference: the importance-sampled P(object | readings) of the
    belief's own model, each object's likelihood at the objects' common learning rate (the
    objects' own rates differ: at their own the reference would answer another question)."""
    from experiments.identity import reference_object_probs

    prior = unknown_object(OBJECTS)
    grasp = Grasp(0.0, 0.0, 0.4)
    attempts = [(grasp, model_reading(models.of("mug"), grasp, (0.0, 0.0, 0.3), seed=2))]
    drawn = gm.sample_prior(prior.pose, 500, seed=7 + 11)  # the reference's draws (seed + 11)
    poses = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
    log_ml = torch.stack([torch.logsumexp(models.of(name).log_likelihood(attempts, poses, tempered=False) * models.rate("side"), 0)
                          for name in OBJECTS])
    expected = torch.softmax(log_ml, 0).tolist()
    assert list(reference_object_probs(prior, models, attempts, 500, seed=7).values()) == pytest.approx(expected, rel=1e-6, abs=1e-12)


def test_resampling_within_objects_keeps_the_object_probabilities(models):
    prior = unknown_object(OBJECTS)
    belief = ParticleBelief.from_prior(prior, 300, seed=5, models=models)
    g = torch.Generator().manual_seed(1)
    belief.log_weights = torch.log_softmax(3 * torch.randn(300, generator=g, dtype=torch.float64), 0)
    probs = torch.tensor(list(belief.object_probs().values()), dtype=torch.float64)
    x_given = [float((belief.given_object(n).weights * belief.given_object(n).poses[:, 0]).sum()) for n in OBJECTS]
    belief.resample()
    torch.testing.assert_close(torch.tensor(list(belief.object_probs().values()), dtype=torch.float64), probs)
    counts = torch.bincount(belief.object_labels, minlength=3)
    assert counts.tolist() == object_counts(probs, 300).tolist() and counts.min() >= 300 // 4  # every object keeps particles
    for k, name in enumerate(OBJECTS):
        view = belief.given_object(name)
        assert torch.allclose(view.log_weights, view.log_weights[0])  # equal within an object
        assert float(view.poses[:, 0].mean()) == pytest.approx(x_given[k], abs=0.01)  # the same distribution, resampled


@pytest.mark.parametrize("probs, num, expected", [
    ([1 / 3, 1 / 3, 1 / 3], 300, [100, 100, 100]),
    ([0.999, 0.001, 0.0], 300, [225, 75, 0]),  # floor 1/K for the plausible, nothing for the impossible
    ([0.2, 0.3, 0.5], 1, [0, 0, 1]),  # fewer particles than objects: the most probable first
    ([0.5, 0.5 - 1e-5, 1e-5], 10, [5, 5, 0]),  # below MIN_OBJECT_PROB: dropped
])
def test_object_counts(probs, num, expected):
    counts = object_counts(torch.tensor(probs, dtype=torch.float64), num)
    assert counts.tolist() == expected and int(counts.sum()) == num


# -- planners: mixing over objects -------------------------------------------------------------
@pytest.fixture(scope="module")
def mixed_belief(models):
    prior = unknown_object(OBJECTS)
    belief = ParticleBelief.from_prior(prior, 240, seed=2, models=models)
    g = torch.Generator().manual_seed(0)
    belief.log_weights = torch.log_softmax(torch.randn(240, generator=g, dtype=torch.float64), 0)
    return belief


def test_expected_stability_is_the_object_weighted_combination(mixed_belief, models):
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 30, seed=0)
    mixed = expected_stability(mixed_belief, grasps, models)
    probs = mixed_belief.object_probs()
    combined = sum(probs[name] * expected_stability(mixed_belief.given_object(name), grasps, models.of(name)) for name in OBJECTS)
    torch.testing.assert_close(mixed, combined, rtol=1e-9, atol=1e-12)
    eps = expected_stability(mixed_belief, grasps, models, measure="epsilon")
    combined = sum(probs[n] * expected_stability(mixed_belief.given_object(n), grasps, models.of(n), measure="epsilon") for n in OBJECTS)
    torch.testing.assert_close(eps, combined, rtol=1e-6, atol=1e-9)


def test_mixed_readings_come_from_each_drawn_particles_object(mixed_belief, models):
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 12, seed=0)
    side = grasps.types()["side"]
    side_grasps = GraspSet(grasps.poses[side], [grasps.approach[i] for i in side])
    poses, labels = mixed_belief.poses, mixed_belief.object_labels
    (_, mixed_part), = models.next_attempt([], side_grasps, poses, labels, SENSOR_HEADS).parts
    draws = reading_draws(mixed_belief.weights, 32, seed=5)
    mixed = mixed_part.sample(draws, seed=5)
    for k, name in enumerate(OBJECTS):
        (_, single), = models.of(name).next_attempt([], side_grasps, poses, SENSOR_HEADS).parts
        readings_k = single.sample(draws, seed=5)  # every particle read as this object: the same random numbers
        mine = labels[draws] == k
        assert mine.any()
        for field in ("joint_angles", "pads", "approach"):
            torch.testing.assert_close(getattr(mixed, field)[:, mine], getattr(readings_k, field)[:, mine])


def by_hand_updates(belief, models, grasps, num_samples: int, seed: int, include_stable: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The normalised log-weights ``(N,)`` and the tempered log-likelihoods ``(G, K, N)`` of the
    planners' simulated updates, assembled from single-object likelihoods: each draw's reading
    from the drawn particle's object, each particle scored under its own object."""
    heads = SENSOR_HEADS + (("stable",) if include_stable else ())
    labels, poses = belief.object_labels, belief.poses
    log_w = belief.log_weights - torch.logsumexp(belief.log_weights, 0)
    draws = reading_draws(torch.exp(log_w), num_samples, seed)
    out = torch.empty(len(grasps), num_samples, len(poses), dtype=torch.float64)
    for kind, index in grasps.types().items():
        some = GraspSet(grasps.poses[index], [grasps.approach[i] for i in index])
        parts = [models.of(name).next_attempt([], some, poses, heads).parts[0][1] for name in OBJECTS]  # every object at every particle
        sims = [p.sample(draws, seed) for p in parts]
        pick = labels[draws]
        reading = Readings(*(torch.stack([getattr(s, f) for s in sims])[pick, :, torch.arange(num_samples)].transpose(0, 1)
                             for f in ("joint_angles", "pads", "approach", "stable")))
        ll = torch.stack([p.log_prob(reading, include_stable, tempered=False) for p in parts])  # (objects, G_t, K, N)
        ll = ll.gather(0, labels.expand(1, *ll.shape[1:]))[0]  # each particle under its own object
        out[index] = ll * models.rate(kind)  # the objects' common rate, as updates use
    return log_w, out


def test_expected_entropy_scores_each_particle_under_its_own_object(mixed_belief, models):
    """Against the expected entropy assembled by hand from single-object likelihoods."""
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 10, seed=1)
    mixed = expected_entropy(mixed_belief, grasps, models, num_samples=6, seed=4, dtype=torch.float64)
    log_w, ll = by_hand_updates(mixed_belief, models, grasps, 6, 4, include_stable=False)
    torch.testing.assert_close(mixed, discrete_entropy(log_w + ll).mean(-1), rtol=1e-9, atol=1e-9)


def test_expected_object_entropy_sums_the_updated_weights_per_object(mixed_belief, models):
    """Against the identity's entropy after each simulated update (shake outcome included),
    assembled by hand; zero for a belief over one object."""
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 10, seed=1)
    values = expected_object_entropy(mixed_belief, grasps, models, num_samples=6, seed=4, dtype=torch.float64, max_elements=200)
    log_w, ll = by_hand_updates(mixed_belief, models, grasps, 6, 4, include_stable=True)
    w = torch.softmax(log_w + ll, -1)  # (G, K, N)
    probs = torch.stack([w[..., mixed_belief.object_labels == k].sum(-1) for k in range(len(OBJECTS))], -1)
    expected = -(probs * torch.log(probs)).sum(-1).mean(-1)
    torch.testing.assert_close(values, expected, rtol=1e-9, atol=1e-9)
    prior_entropy = float(discrete_entropy(torch.log(torch.tensor(list(mixed_belief.object_probs().values())))))
    assert values.min() < prior_entropy - 0.05  # some grasp tells the objects apart
    known = ParticleBelief.from_prior(large_uncertainty(), 50, seed=0, models=models.of("box"))
    assert torch.equal(expected_object_entropy(known, grasps), torch.zeros(len(grasps), dtype=torch.float64))


def test_identify_planner_explores_the_identity_until_confident(mixed_belief, models):
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 16, seed=3)
    planner = make_planner("identify", num_samples=4, entropy_particles=None)
    decision = planner.decide(mixed_belief, models, grasps=grasps, step=2)
    identity = expected_object_entropy(mixed_belief, grasps, models, num_samples=4, seed=2)
    assert decision.mode == "explore" and decision.index == int(torch.argmin(identity))
    assert decision.expected_entropy == pytest.approx(float(expected_entropy(mixed_belief, grasps, models, num_samples=4, seed=2)[decision.index]), abs=1e-5)
    sure = make_planner("identify", num_samples=4, entropy_particles=None, confidence=0.3)  # the belief's top object holds more
    informative = make_planner("informative", num_samples=4, entropy_particles=None)
    assert sure.decide(mixed_belief, models, grasps=grasps, step=2).index == informative.decide(mixed_belief, models, grasps=grasps, step=2).index
    with pytest.raises(ValueError, match="confidence"):
        make_planner("identify", confidence=1.5)


def test_one_object_population_plans_as_the_known_object(models):
    """An identity belief whose particles are all boxes scores side grasps as the box-only
    belief (the box's side learning rate is the objects' common one); a top grasp's update keeps
    the common rate, below the box's own, though no other object has particles left."""
    prior = unknown_object(OBJECTS)
    values = dict(ParticleBelief.from_prior(large_uncertainty(), 150, seed=3).values, object=torch.zeros(150, dtype=torch.long))
    pose_values = {k: v for k, v in values.items() if k != "object"}
    # The box at the objects' common rates: what the box-only belief must plan as.
    box = models.of("box")
    common = GraspLikelihood(box.models, Calibration({t: TypeCalibration(box.calibration.of(t).share, box.calibration.of(t).lengthscale,
                                                                         models.rate(t)) for t in ("side", "top")}))
    known = ParticleBelief(large_uncertainty(), common, pose_values, torch.full((150,), -math.log(150), dtype=torch.float64), seed=3)
    belief = ParticleBelief(prior, models, values, known.log_weights.clone(), seed=3)
    assert models.rate("top") < box.rate("top")  # a top grasp's update keeps the common rate, below the box's own
    grasps = candidate_grasps(known, ("side",), 20, seed=0)
    torch.testing.assert_close(expected_stability(belief, grasps), expected_stability(known, grasps))
    torch.testing.assert_close(expected_entropy(belief, grasps, num_samples=4, seed=1), expected_entropy(known, grasps, num_samples=4, seed=1))
    torch.testing.assert_close(expected_entropy(belief, grasps, num_samples=4, seed=1, max_particles=60),
                               expected_entropy(known, grasps, num_samples=4, seed=1, max_particles=60))
    lookahead = make_planner("lookahead", num_samples=4, next_grasps=5, entropy_particles=60)
    torch.testing.assert_close(lookahead.values(belief, None, grasps, step=1)[0], lookahead.values(known, None, grasps, step=1)[0])


def test_lookahead_and_realised_entropy_run_on_mixed_objects(mixed_belief, models):
    grasps = candidate_grasps(mixed_belief, models.grasp_types, 12, seed=2)
    planner = make_planner("lookahead", num_samples=4, next_grasps=4)
    values, _ = planner.values(mixed_belief, None, grasps)
    assert values.shape == (12,) and torch.isfinite(values).all() and ((values >= 0) & (values <= 1)).all()
    decision = planner.decide(mixed_belief, models, grasps=grasps)
    reading = model_reading(models.of("box"), decision.grasp, (0.0, 0.0, 0.0), seed=3)
    assert math.isfinite(planner.realised_entropy(mixed_belief, decision.grasp, reading))


def test_candidates_hold_every_plausible_objects_canonical_grasps(models):
    prior = unknown_object(OBJECTS, probs=[0.49, 0.49, 0.02 / 3])
    belief = ParticleBelief.from_prior(prior, 600, seed=0, models=models)
    probs = belief.object_probs()
    grasps = candidate_grasps(belief, models.grasp_types, 400, seed=0)
    assert probs["mug"] < 0.02 <= min(probs["box"], probs["cylinder"])
    for name in OBJECTS:
        anchor = belief.given_object(name).mean()  # each object's own mean is one of its anchors
        at = (torch.abs(grasps.poses.x - anchor[0]) < 1e-12) & (torch.abs(grasps.poses.y - anchor[1]) < 1e-12)
        found = {round(math.remainder(float(t), 2 * math.pi), 6) for t in grasps.poses.theta[at]}
        wanted = {round(math.remainder(float(anchor[2]) + psi, 2 * math.pi), 6) for psi, _ in canonical_grasps(models.grasp_types, name)}
        if name == "mug":  # not plausible: none of its own
            assert not at.any()
        else:
            assert wanted <= found, name


# -- an episode --------------------------------------------------------------------------------
def test_episode_with_a_true_object_reports_object_probs(tmp_path, models):
    from probgrasp.episode import run_episode
    from probgrasp.record import read_recording

    prior = unknown_object(OBJECTS)
    path = tmp_path / "identity.rrd"
    ep = run_episode(prior, object="cylinder", method="stability", true_pose=(0.01, 0.0, 0.3), attempts=2, seed=0, num_particles=120,
                     planner_options={"num_grasps": 24}, recording=path)
    assert ep.object == "cylinder"
    cylinder = likelihood_for(load_models("cylinder"))
    for a in ep.attempts:
        probs = a.belief["object_probs"]
        assert list(probs) == OBJECTS and sum(probs.values()) == pytest.approx(1.0)
        # The stability at the true pose is the true object's, not another's.
        truth = cylinder.stable_prob(GraspSet.from_grasps([Grasp.from_dict(a.grasp)]), torch.tensor([a.true_pose], dtype=torch.float64))
        assert a.true_stability == pytest.approx(float(truth[0, 0]), abs=1e-9)
    data = read_recording(path)
    for name in OBJECTS:
        assert f"plots/object_probs/{name}" in data
    particles = data["world/belief/particles"]
    objects = [o for o in particles["object"] if o is not None]
    assert objects and set(objects[0]) <= set(OBJECTS) and len(objects[0]) == 120
    with pytest.raises(ValueError, match="not among the prior's objects"):
        run_episode(unknown_object(["box", "mug"]), object="cylinder", attempts=1, num_particles=10)
    with pytest.raises(ValueError, match="objects"):
        run_episode(prior, object="box", models=ObjectLikelihood([models.of("box"), models.of("mug")]), attempts=1, num_particles=10)
