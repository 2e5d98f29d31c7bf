"""Planners on a small synthetic problem whose best and most informative grasps are known."""

import math

import pytest
import torch

from probgrasp.belief import ParticleBelief, discrete_entropy
from probgrasp.gp.models import SENSOR_HEADS, STABILITY_HEADS
from probgrasp.gp.prediction import Prediction, SensorParams
from probgrasp.planning import GraspSet, candidate_grasps, expected_entropy, expected_stability, make_planner, predict_grasps
from probgrasp.planning.expected import reading_draws, simulate_readings
from probgrasp.sensing import log_prob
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

    def predict(self, r, grasp_type, heads=None):
        self.heads.append(tuple(heads))
        b = r.shape[:-1]
        full = lambda v, w: torch.full(b + (w,), v, dtype=D)  # noqa: E731
        mean = torch.zeros(b + (6,), dtype=D)
        mean[..., 0] = 20 * r[..., 1]
        params = SensorParams(joint_df=torch.full((6,), 1e6, dtype=D), joint_rho=torch.zeros(3, dtype=D), approach_beta=torch.zeros(3, dtype=D), closed_mean=torch.full((6,), 2.4, dtype=D),
                              closed_scale=torch.full((6,), 0.01, dtype=D), tied=False, tie_scale=torch.full((2,), 0.01, dtype=D),
                              approach_df=torch.tensor(5.0, dtype=D), free_mean=torch.tensor(0.0, dtype=D), free_scale=torch.tensor(1.0, dtype=D))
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
    pred = predict_grasps(belief.models, grasps, belief.poses, SENSOR_HEADS)
    batched = expected_entropy(belief, grasps, num_samples=5, seed=3, pred=pred, max_elements=100, dtype=D)  # forces chunking
    (index, part), = pred.parts
    readings = simulate_readings(part, reading_draws(belief.weights, 5, 3), 3)
    for g in range(len(grasps)):
        values = []
        for k in range(5):
            z = readings.map(lambda t: t[g, k])
            ll = torch.stack([log_prob(part.map(lambda t: t[g, i]), z, include_stable=False) for i in range(40)])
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
    assert belief.models.heads[0] == STABILITY_HEADS and belief.models.heads[1] == SENSOR_HEADS


def test_expected_stability_equals_monte_carlo():
    belief = ParticleBelief.from_prior(large_uncertainty(), 500, seed=4, models=ToyModels())
    belief.log_weights = torch.log_softmax(-belief.poses[:, 0] * 50, 0)
    grasps = GraspSet.from_grasps([Grasp(0.0, 0.0, 0.0), Grasp(0.01, 0.0, 1.0)])
    exact = expected_stability(belief, grasps)
    g = torch.Generator().manual_seed(5)
    draws = torch.multinomial(belief.weights, 200000, replacement=True, generator=g)
    mc = predict_grasps(belief.models, grasps, belief.poses[draws], STABILITY_HEADS).scatter(lambda p: p.stable_prob.mean(1))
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
