"""Planners on a small synthetic problem whose best and most informative grasps are known."""

import math

import pytest
import torch

from probgrasp.belief import ParticleBelief
from probgrasp.inference.summaries import discrete_entropy
from probgrasp.gp.prediction import Prediction, SensorParams
from probgrasp.likelihood import SENSOR_HEADS, Calibration, GraspLikelihood, TypeCalibration
from probgrasp.planning import GraspSet, candidate_grasps, expected_entropy, expected_stability, make_planner
from probgrasp.planning.expected import STABILITY_HEADS, reading_draws
from probgrasp.planning.lookahead import lookahead_values, next_grasp_set
from probgrasp.planning.planners import parse_method
from probgrasp.pose import Grasp
from probgrasp.priors import gaussian_prior, large_uncertainty

D = torch.float64
WIDTH = 0.01  # stability falls off over 1 cm of offset


class ToyModels:
    """Stable when centred (Gaussian bump of offset); joint 0 reads the lateral offset r_y
    sharply (20 rad per metre, noise 0.01): only grasps across the line between two poses tell
    them apart."""

    object_name = "toy"
    grasp_types = ("side",)

    def __init__(self):
        self.heads = []

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        self.heads.append(tuple(heads))
        b = r.shape[:-1]
        full = lambda v, w: torch.full(b + (w,), v, dtype=D)  # noqa: E731
        mean = torch.zeros(b + (6,), dtype=D)
        mean[..., 0] = 20 * r[..., 1]
        # Closed fingers never (closed_prob 0; the joints read below the closed mean); the approach
        # always reads as free (its band spans metres): the joints alone carry information.
        params = SensorParams(joint_df=torch.full((6,), 1e6, dtype=D), approach_df=torch.tensor(5.0, dtype=D), closed_mean=torch.full((6,), 2.4, dtype=D),
                              closed_scale=torch.full((6,), 0.01, dtype=D), tied=False, tie_scale=torch.full((2,), 0.01, dtype=D),
                              free_mean=torch.tensor(0.0, dtype=D), free_scale=torch.tensor(1.0, dtype=D), reading_corr=torch.eye(7, dtype=D))
        return Prediction(params, joint_mean=mean, joint_scale=full(0.01, 6), closed_prob=full(0.0, 3), pad_prob=full(0.5, 7),
                          approach_free_prob=full(0.5, 1)[..., 0], approach_mean=torch.zeros(b, dtype=D), approach_scale=torch.ones(b, dtype=D),
                          stable_prob=torch.exp(-(r[..., 0] ** 2 + r[..., 1] ** 2) / (2 * WIDTH**2)),
                          epsilon_mean=torch.exp(-(r[..., :2] ** 2).sum(-1) / WIDTH**2), epsilon_var=torch.ones(b, dtype=D))


def two_pose_belief():
    """Two equally weighted poses 4 cm apart along x."""
    values = {"x": torch.tensor([-0.02, 0.02], dtype=D), "y": torch.zeros(2, dtype=D), "theta": torch.zeros(2, dtype=D)}
    return ParticleBelief(gaussian_prior(), ToyModels(), values, torch.full((2,), -math.log(2), dtype=D))


AT_A = Grasp(-0.02, 0.0, 0.0)  # centred on pose A, approaching along x: E[S] = (1 + e^-8) / 2
ACROSS = Grasp(0.0, 0.0, math.pi / 2)  # between them, approaching along y: r_y = +-2 cm, tells A from B
ALONG = Grasp(0.0, 0.0, 0.0)  # between them along x: r_y = 0 for both, tells nothing
GRASPS = GraspSet.from_grasps([AT_A, ACROSS, ALONG])


def test_expected_stability_closed_form():
    s = expected_stability(two_pose_belief(), GRASPS)
    assert s.tolist() == pytest.approx([(1 + math.exp(-8)) / 2, math.exp(-2), math.exp(-2)], rel=1e-9)
    eps = expected_stability(two_pose_belief(), GRASPS, measure="epsilon")
    assert eps.tolist() == pytest.approx([(1 + math.exp(-16)) / 2, math.exp(-4), math.exp(-4)], rel=1e-9)


def test_expected_entropy_closed_form():
    h = expected_entropy(two_pose_belief(), GRASPS, num_samples=64)  # float32
    # At A and along x the readings are the same for both poses: the entropy stays log 2.
    assert h[0].item() == pytest.approx(math.log(2), abs=1e-6)
    assert h[2].item() == pytest.approx(math.log(2), abs=1e-6)
    # Across, the readings differ by 0.8 rad against a 0.01 rad noise: the pose is revealed.
    assert h[1].item() < 1e-6
    # Counting the shake outcome too, grasping at A tells as well: it holds only if A is true.
    with_outcome = expected_entropy(two_pose_belief(), GRASPS, num_samples=64, include_stable=True)
    assert with_outcome[0].item() < 0.01 and with_outcome[2].item() == pytest.approx(math.log(2), abs=1e-6)
    assert torch.allclose(h, expected_entropy(two_pose_belief(), GRASPS, num_samples=64, dtype=D), atol=1e-5)


def test_planners_pick_what_they_should():
    belief = two_pose_belief()
    decide = lambda name, **kw: make_planner(name, **kw).decide(belief, grasps=GRASPS)  # noqa: E731
    assert decide("stability").grasp == AT_A
    explore = decide("informative", tau=0.6)
    assert explore.grasp == ACROSS and explore.mode == "explore"
    exploit = decide("informative", tau=0.4)
    assert exploit.grasp == AT_A and exploit.mode == "exploit"
    assert decide("hybrid", lam=1.0).grasp == ACROSS  # exp(-2) + log 2 > 0.5
    assert decide("hybrid", lam=0.1).grasp == AT_A
    chosen = decide("stability")
    assert chosen.expected_stability == pytest.approx((1 + math.exp(-8)) / 2) and chosen.expected_entropy == pytest.approx(math.log(2))


def test_informative_threshold_switch_at_and_around_tau():
    belief = two_pose_belief()
    best = (1 + math.exp(-8)) / 2
    for tau, mode in [(best - 1e-9, "exploit"), (best, "exploit"), (best + 1e-9, "explore")]:
        assert make_planner("informative", tau=tau).decide(belief, grasps=GRASPS).mode == mode, tau


def test_batched_expected_entropy_equals_loop():
    prior = gaussian_prior(sigma_xy=0.02, kappa=4.0)
    belief = ParticleBelief.from_prior(prior, 40, seed=0, models=ToyModels())
    belief.log_weights = torch.log_softmax(torch.randn(40, dtype=D, generator=torch.Generator().manual_seed(1)), 0)
    grasps = candidate_grasps(belief, ("side",), num_grasps=12, seed=0)
    batched = expected_entropy(belief, grasps, num_samples=5, seed=3, max_elements=100, dtype=D)  # forces chunking
    (index, part), = belief.likelihood.next_attempt([], grasps, belief.poses, SENSOR_HEADS).parts
    readings = part.sample(reading_draws(belief.weights, 5, 3), 3)
    for g in range(len(grasps)):
        values = []
        for k in range(5):
            z = readings.map(lambda t: t[g, k])
            ll = torch.stack([part.rows(slice(g, g + 1)).log_prob(z.map(lambda t: t[None, None]), include_stable=False)[0, 0, i] for i in range(40)])
            values.append(discrete_entropy(belief.log_weights + ll))
        assert batched[index[g]].item() == pytest.approx(torch.stack(values).mean().item(), rel=1e-10, abs=1e-12)
    # a grasp's readings do not depend on the other candidates scored beside it
    alone = expected_entropy(belief, GraspSet(grasps.poses[3:4], grasps.approach[3:4]), num_samples=5, seed=3, dtype=D)
    assert alone.item() == pytest.approx(batched[3].item(), rel=1e-12)


def test_decisions_predict_only_the_heads_they_need():
    belief = two_pose_belief()
    make_planner("stability").decide(belief, grasps=GRASPS)
    assert set(belief.models.heads[:-1]) == {STABILITY_HEADS}  # the last call: the chosen grasp's entropy, for the record
    belief.models.heads.clear()
    make_planner("informative", tau=0.6).decide(belief, grasps=GRASPS)
    assert belief.models.heads[0] == STABILITY_HEADS and belief.models.heads[1] == SENSOR_HEADS and len(belief.models.heads) == 2


def test_expected_stability_equals_monte_carlo():
    belief = ParticleBelief.from_prior(large_uncertainty(), 500, seed=4, models=ToyModels())
    belief.log_weights = torch.log_softmax(-belief.poses[:, 0] * 50, 0)
    grasps = GraspSet.from_grasps([Grasp(0.0, 0.0, 0.0), Grasp(0.01, 0.0, 1.0)])
    exact = expected_stability(belief, grasps)
    g = torch.Generator().manual_seed(5)
    draws = torch.multinomial(belief.weights, 200000, replacement=True, generator=g)
    mc = belief.models.predict(grasps.relative(belief.poses[draws]), "side", heads=STABILITY_HEADS).stable_prob.mean(1)
    assert torch.allclose(exact, mc, atol=3e-3)


def test_candidates_are_centred_on_the_belief():
    belief = ParticleBelief.from_prior(gaussian_prior(mean=(0.1, -0.05, 0.3), sigma_xy=0.002, kappa=400.0), 300, seed=6, models=ToyModels())
    grasps = candidate_grasps(belief, ("side", "top"), num_grasps=60, seed=0)
    assert len(grasps) == 60 and set(grasps.approach) == {"side", "top"}
    assert (grasps.poses.x - 0.1).abs().max() < 0.04 and (grasps.poses.y + 0.05).abs().max() < 0.04


def test_mean_pose_and_random_planners():
    belief = two_pose_belief()
    d = make_planner("mean_pose").decide(belief)
    assert (d.grasp.x, d.grasp.y) == pytest.approx((0.0, 0.0), abs=1e-12)  # centred on the mean, between the two poses
    assert make_planner("no_update").updates_belief is False
    r1 = make_planner("random", seed=1).decide(belief, grasps=GRASPS, step=0)
    assert r1.index == make_planner("random", seed=1).decide(belief, grasps=GRASPS, step=0).index
    with pytest.raises(ValueError, match="known: informative, stability"):
        make_planner("greedy")


def test_subsampled_expected_entropy_is_the_full_one_on_a_thinned_belief():
    # 100 distinct particles, each held 4 times: a systematic subsample of 100 keeps one copy of
    # each, so its expected entropy is the full one less log 4 (up to the simulated readings).
    prior = gaussian_prior(sigma_xy=0.02, kappa=4.0)
    distinct = ParticleBelief.from_prior(prior, 100, seed=2, models=ToyModels())
    values = {k: v.repeat_interleave(4) for k, v in distinct.values.items()}
    belief = ParticleBelief(prior, ToyModels(), values, torch.full((400,), -math.log(400), dtype=D))
    grasps = candidate_grasps(distinct, ("side",), num_grasps=12, seed=1)
    full = expected_entropy(belief, grasps, num_samples=256, seed=5, dtype=D)
    assert torch.allclose(expected_entropy(belief, grasps, num_samples=256, seed=5, dtype=D, max_particles=400), full)
    thin = expected_entropy(belief, grasps, num_samples=256, seed=5, dtype=D, max_particles=100)
    assert (thin - (full - math.log(4))).abs().max() < 0.05
    assert full.max() - full.min() > 0.2  # the grasps differ by more than that


# -- the lookahead planner on a problem solved by hand ------------------------------------------
# Two equally likely poses, A at x=0 and B at x=1; candidate j sits at y=10 j approaching along
# x, so r = (particle's x, -10 j, 0) tells the model which (candidate, pose) pair it is asked about.
# P(stable) per candidate at (A, B), and whether joint 0 reads the pose (1 rad apart, 0.01 noise).
TABLE = [((0.5, 0.5), False),  # 0: greedy, the most stable now, tells nothing
         ((0.4, 0.4), True),  # 1: a probe that may hold, and reveals the pose when it fails
         ((0.9, 0.0), False),  # 2: at A
         ((0.0, 0.85), False),  # 3: at B
         ((0.0, 0.0), True)]  # 4: a probe that never holds
PROBE_GRASPS = GraspSet.from_grasps([Grasp(0.0, 10.0 * j, 0.0) for j in range(len(TABLE))])


class TableModels(ToyModels):
    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        pred = super().predict(r, grasp_type, heads)
        pose = r[..., 0].round().long().clamp(0, 1)
        grasp = (-r[..., 1] / 10).round().long()
        stable = torch.tensor([s for s, _ in TABLE], dtype=D)
        informative = torch.tensor([i for _, i in TABLE], dtype=D)
        pred.stable_prob = stable[grasp, pose]
        pred.joint_mean = torch.zeros(r.shape[:-1] + (6,), dtype=D)
        pred.joint_mean[..., 0] = informative[grasp] * pose
        return pred


def table_belief():
    values = {"x": torch.tensor([0.0, 1.0], dtype=D), "y": torch.zeros(2, dtype=D), "theta": torch.zeros(2, dtype=D)}
    return ParticleBelief(gaussian_prior(), TableModels(), values, torch.full((2,), -math.log(2), dtype=D))


def test_lookahead_values_closed_form():
    # V(g) = P(S|g) + (1 - P(S|g)) E_z[max_g' sum_i w'_i p_i(g')], by hand:
    # 0: the failure leaves (1/2, 1/2); the best next is itself: 0.5 + 0.5 * 0.5.
    # 1: the failure leaves (1/2, 1/2) and the reading reveals the pose: next 2 at A (0.9), 3 at B (0.85).
    # 2: the failure leaves (0.05, 0.5)/0.55 -> next 3: 0.85 * 0.5 / 0.55.
    # 3: the failure leaves (0.5, 0.075)/0.575 -> next 2: 0.9 * 0.5 / 0.575.
    # 4: never holds; reveals the pose.
    expected = [0.5 + 0.5 * 0.5, 0.4 + 0.6 * (0.5 * 0.9 + 0.5 * 0.85), 0.45 + 0.55 * (0.85 * 0.5 / 0.55),
                0.425 + 0.575 * (0.9 * 0.5 / 0.575), 0.9 * 0.5 + 0.85 * 0.5]
    planner = make_planner("lookahead", num_samples=16, next_grasps=5)
    values, next_index = planner.values(table_belief(), TableModels(), PROBE_GRASPS)
    assert values.tolist() == pytest.approx(expected, abs=1e-5)
    assert sorted(next_index.tolist()) == [0, 1, 2, 3, 4]
    chosen = planner.decide(table_belief(), grasps=PROBE_GRASPS)
    assert chosen.index == 1 and chosen.mode == "explore"  # the probe, then success
    greedy = make_planner("stability").decide(table_belief(), grasps=PROBE_GRASPS)
    assert greedy.index == 0 and greedy.mode == "exploit"
    assert chosen.expected_stability == pytest.approx(0.4) and greedy.expected_stability == pytest.approx(0.5)


def test_lookahead_next_grasp_set_and_its_size():
    belief = table_belief()
    stable = belief.likelihood.stable_prob(PROBE_GRASPS, belief.poses)  # (G, N)
    # Three next grasps: the two most stable (0, then 2 at A), then the best for B's mass (3).
    assert next_grasp_set(stable, belief.weights, 3).tolist() == [0, 2, 3]
    assert next_grasp_set(stable, belief.weights, 9).tolist() == [0, 1, 2, 3, 4]
    values, _ = make_planner("lookahead", num_samples=16, next_grasps=3).values(belief, belief.models, PROBE_GRASPS)
    assert values[1].item() == pytest.approx(0.4 + 0.6 * (0.5 * 0.9 + 0.5 * 0.85), abs=1e-5)
    # With the greedy grasp alone as the next one, probing is worth 0.4 + 0.6 * 0.5 < 0.75: greedy wins.
    one = make_planner("lookahead", num_samples=16, next_grasps=1)
    values, next_index = one.values(belief, belief.models, PROBE_GRASPS)
    assert next_index.tolist() == [0] and values[1].item() == pytest.approx(0.7, abs=1e-5)
    assert one.decide(belief, grasps=PROBE_GRASPS).index == 0


def test_lookahead_values_do_not_depend_on_the_other_candidates():
    belief = ParticleBelief.from_prior(gaussian_prior(sigma_xy=0.02, kappa=4.0), 40, seed=0, models=ToyModels())
    grasps = candidate_grasps(belief, ("side",), num_grasps=12, seed=0)
    planner = make_planner("lookahead", num_samples=8, next_grasps=12, seed=2)
    values, _ = planner.values(belief, belief.models, grasps)
    assert ((values >= expected_stability(belief, grasps) - 1e-6) & (values <= 1 + 1e-6)).all()  # a second try never hurts
    chunked = lookahead_values(belief.likelihood.next_attempt([], grasps, belief.poses, STABILITY_HEADS + SENSOR_HEADS),
                               belief.log_weights - torch.logsumexp(belief.log_weights, 0), num_samples=8, seed=2, num_next=12,
                               max_elements=50, dtype=D)[0]
    assert torch.allclose(values.to(D), chunked, atol=1e-5)


def test_lookahead_options_and_method_specs():
    with pytest.raises(ValueError, match="next_grasps"):
        make_planner("lookahead", next_grasps=0)
    assert parse_method("informative@tau=0.3") == ("informative", {"tau": 0.3})
    assert parse_method("lookahead@next_grasps=40@entropy_particles=none") == ("lookahead", {"next_grasps": 40, "entropy_particles": None})
    assert make_planner("informative@tau=0.9").tau == 0.9
    for bad, match in [("informative@tau", "OPTION=VALUE"), ("informative@lam=1", "lam"), ("informative@tau=x", "tau must be a number"),
                       ("informative@tau=1@tau=2", "twice"), ("greedy@tau=1", "unknown method 'greedy'")]:
        with pytest.raises(ValueError, match=match):
            parse_method(bad)
    with pytest.raises(ValueError, match="tau"):
        make_planner("informative@tau=-1")
    with pytest.raises(ValueError, match="given again"):
        make_planner("informative@tau=0.3", tau=0.4)


def test_realised_entropy_is_what_the_expected_entropy_averages():
    belief = two_pose_belief()
    (_, part), = belief.likelihood.next_attempt([], GRASPS, belief.poses, SENSOR_HEADS).parts
    readings = part.sample(torch.tensor([0]), seed=0)  # a reading of pose A at every grasp
    planner = make_planner("informative")
    realised = [planner.realised_entropy(belief, GRASPS.grasp(g), readings.map(lambda t: t[g, 0])) for g in range(3)]
    assert realised[0] == pytest.approx(math.log(2), abs=1e-9) and realised[2] == pytest.approx(math.log(2), abs=1e-9)
    assert realised[1] < 1e-6  # across: the reading tells A from B


def test_lookahead_tempers_the_update_as_the_belief_does():
    tempered = GraspLikelihood(TableModels(), Calibration({"side": TypeCalibration(rate=0.5)}))
    values = {"x": torch.tensor([0.0, 1.0], dtype=D), "y": torch.zeros(2, dtype=D), "theta": torch.zeros(2, dtype=D)}
    belief = ParticleBelief(gaussian_prior(), tempered, values, torch.full((2,), -math.log(2), dtype=D))
    got, _ = make_planner("lookahead", num_samples=16, next_grasps=5).values(belief, None, PROBE_GRASPS)  # the belief's own likelihood
    # Failing at 2 (at A) leaves w ∝ (0.1^0.5, 1): the next grasp 3 at B then holds with 0.85 * P(B).
    b = 1 / (1 + 0.1**0.5)
    assert got[2].item() == pytest.approx(0.45 + 0.55 * 0.85 * b, abs=1e-5)
    assert got[1].item() == pytest.approx(0.4 + 0.6 * (0.5 * 0.9 + 0.5 * 0.85), abs=1e-5)  # the probe's reading still decides


def test_the_known_pose_oracle_plans_at_the_truth_and_from_the_belief_before_from_attempt():
    truth = (0.02, 0.0, 0.0)
    wide = ParticleBelief.from_prior(gaussian_prior(mean=(0.0, 0.03, 0.5), sigma_xy=0.02, kappa=4.0), 200, seed=2, models=ToyModels())
    sharp = two_pose_belief()
    oracle = make_planner("known_pose")
    # At the truth the toy's stability is a bump centred on the pose: the oracle's grasp is centred
    # on the truth whatever the belief.
    for belief in (wide, sharp):
        d = oracle.decide(belief, true_pose=truth, step=0)
        assert (d.grasp.x, d.grasp.y) == pytest.approx(truth[:2], abs=1e-12) and d.mode == "exploit"
    # Before from_attempt it is the stability planner on the belief.
    late = make_planner("known_pose@from_attempt=2", num_grasps=40, seed=3)
    first = late.decide(wide, true_pose=truth, step=0)
    assert first.grasp == make_planner("stability", num_grasps=40, seed=3).decide(wide, step=0).grasp
    assert (first.grasp.x, first.grasp.y) != pytest.approx(truth[:2], abs=1e-3)
    second = late.decide(wide, true_pose=truth, step=1)
    assert (second.grasp.x, second.grasp.y) == pytest.approx(truth[:2], abs=1e-12)


def test_the_known_pose_oracle_needs_the_truth_and_one_object():
    with pytest.raises(ValueError, match="pass true_pose="):
        make_planner("known_pose").decide(two_pose_belief())
    make_planner("known_pose@from_attempt=2").decide(two_pose_belief(), step=0)  # not told yet: not needed
    with pytest.raises(ValueError, match="from_attempt"):
        make_planner("known_pose@from_attempt=0")
    from probgrasp import priors, run_episode

    with pytest.raises(ValueError, match="oracle knows one object's pose"):
        run_episode(priors.unknown_object(["box", "mug"]), "box", "known_pose", attempts=1)


# --- the options that make the explore rule fair ---------------------------------------------


def test_floor_keeps_exploring_among_grasps_that_may_hold():
    belief = two_pose_belief()
    # Exploring always (tau 1): ACROSS (E[S] = e^-2 = 0.135) is the most informative; a floor of
    # half the best expected stability (0.5) leaves only AT_A; a floor of 0.2 (0.1) admits ACROSS.
    decide = lambda spec: make_planner(spec).decide(belief, grasps=GRASPS)  # noqa: E731
    assert decide("informative@tau=1").grasp == ACROSS
    floored = decide("informative@tau=1@floor=0.5")
    assert floored.grasp == AT_A and floored.mode == "explore"
    assert decide("informative@tau=1@floor=0.2").grasp == ACROSS


def test_expected_logdet_closed_form_and_choice():
    from probgrasp.planning.expected import COVARIANCE_JITTER, HEADING_SCALE, expected_logdet, pose_features

    belief = two_pose_belief()
    got = expected_logdet(belief, GRASPS, num_samples=64, dtype=D)
    # ALONG tells nothing: the weights stay (1/2, 1/2), the x variance is 0.02^2, every other is 0.
    j = COVARIANCE_JITTER
    assert got[2].item() == pytest.approx(math.log((0.02**2 + j) * j**3), rel=1e-6)
    # ACROSS tells A from B: one particle is left, every variance is the jitter alone.
    assert got[1].item() == pytest.approx(4 * math.log(j), rel=1e-3)
    assert pose_features(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=D), 2)[0, 2:].tolist() == pytest.approx([-HEADING_SCALE / 2, 0.0], abs=1e-12)
    assert pose_features(belief.poses, 0).shape == (2, 2)  # a body of revolution has no heading
    assert make_planner("informative@tau=1@measure=logdet").decide(belief, grasps=GRASPS).grasp == ACROSS


def test_shake_option_simulates_and_realises_the_shake_outcome():
    belief = two_pose_belief()
    planner = make_planner("stability@shake=1@num_samples=64")
    decision = planner.decide(belief, grasps=GRASPS)
    with_outcome = expected_entropy(belief, GRASPS, num_samples=64, seed=0, include_stable=True, max_particles=planner.entropy_particles)
    assert decision.expected_entropy == pytest.approx(float(with_outcome[0]), abs=1e-6)
    (_, part), = belief.likelihood.next_attempt([], GRASPS, belief.poses, SENSOR_HEADS + STABILITY_HEADS).parts
    readings = part.sample(torch.tensor([0]), seed=0)  # pose A at AT_A: it holds
    reading = readings.map(lambda t: t[0, 0])
    # The joints at AT_A tell nothing (r_y = 0 at both poses); the shake outcome tells A (holds) from B (e^-8).
    assert make_planner("stability").realised_entropy(belief, AT_A, reading) == pytest.approx(math.log(2), abs=1e-9)
    assert planner.realised_entropy(belief, AT_A, reading) < 0.01


def test_revalue_values_the_choice_on_independent_readings():
    from probgrasp.planning.planners import REVALUE_SEED_OFFSET

    belief = two_pose_belief()
    decision = make_planner("informative@tau=1@revalue=1@num_samples=4", seed=3).decide(belief, grasps=GRASPS, step=2)
    choosing = expected_entropy(belief, GRASPS, num_samples=4, seed=5, max_particles=250)
    valuing = expected_entropy(belief, GRASPS, num_samples=4, seed=5 + REVALUE_SEED_OFFSET, max_particles=250)
    assert decision.index == int(choosing.argmin())
    assert decision.chosen_entropy == pytest.approx(float(choosing[decision.index]))
    assert decision.expected_entropy == pytest.approx(float(valuing[decision.index]))
    assert make_planner("informative@tau=1").decide(belief, grasps=GRASPS).chosen_entropy is None


def test_probing_anchors_sit_where_the_hypotheses_disagree():
    from probgrasp.planning.candidates import PROBE_SPREAD, probing_anchors

    belief = two_pose_belief()
    anchors = probing_anchors(belief)
    xs = sorted(round(a, 6) for a in anchors[:, 0].tolist())
    # Between the two modes, and 1.5 standard deviations (2 cm) out both ways along x.
    assert 0.0 in xs and round(PROBE_SPREAD * 0.02, 6) in xs and round(-PROBE_SPREAD * 0.02, 6) in xs
    plain = candidate_grasps(belief, ("side",), 200, seed=0)
    probing = candidate_grasps(belief, ("side",), 200, seed=0, probe=True)
    assert len(probing) == len(plain) == 200
    at_extreme = (probing.poses.x - PROBE_SPREAD * 0.02).abs() < 1e-9
    assert at_extreme.any() and not ((plain.poses.x - PROBE_SPREAD * 0.02).abs() < 1e-9).any()


def test_fair_options_parse_and_are_checked():
    assert parse_method("informative@measure=logdet@probe=1@floor=0.5@revalue=0") == (
        "informative", {"measure": "logdet", "probe": True, "floor": 0.5, "revalue": False})
    for bad, match in [("informative@probe=2", "flag"), ("informative@measure=kde", "measure"), ("informative@floor=1.5", "floor"),
                       ("mean_pose@probe=1", "probe"), ("stability@revalue=1", "not OPTION=VALUE")]:
        with pytest.raises(ValueError, match=match):
            make_planner(bad)
