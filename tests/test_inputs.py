"""Inputs that used to hang, corrupt the particles or crash deep inside: each now ends in a clear
error naming the argument, or in a defined answer."""

import json
import math

import numpy as np
import pyro
import pyro.distributions as dist
import pytest
import torch
from test_transactional_update import ToyModels

from probgrasp import Grasp, ParticleBelief, Pose2D, priors, run_episode
from probgrasp.gp.prediction import Readings
from probgrasp.planning import expected, make_planner
from probgrasp.pose import GraspSet, as_pose2d


def toy_belief(n: int = 20) -> ParticleBelief:
    """A belief whose models are cheap (``test_transactional_update.ToyModels``)."""
    return ParticleBelief.from_prior(priors.gaussian_prior(sigma_xy=0.02, kappa=20.0), n, seed=3, models=ToyModels())


@pytest.mark.parametrize("kwargs, message", [
    (dict(kappa=1e20), "kappa must be at most 1e\\+12"),  # its von Mises draws never returned
    (dict(sigma_xy=1e300), "sigma_xy must be at most 1"),
])
def test_a_prior_too_sharp_or_too_wide_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        priors.gaussian_prior(**kwargs)
    with pytest.raises(ValueError, match=message):
        priors.mixture_prior([(0, 0, 0), (0.02, 0, 0)], **kwargs)


@pytest.mark.parametrize("mean, std", [(math.nan, 0.01), (0.0, -1.0), (0.0, math.inf), (math.inf, 0.0)])
def test_propagate_refuses_a_displacement_that_is_not_finite_or_a_negative_std(mean, std):
    belief = ParticleBelief.from_prior(priors.large_uncertainty(), 20, seed=0)
    before, rng = belief.to_dict(), belief.generator.get_state()
    with pytest.raises(ValueError, match="displacement"):
        belief.propagate(torch.tensor(mean), torch.tensor(std))
    assert belief.to_dict() == before and torch.equal(belief.generator.get_state(), rng)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_a_belief_of_a_few_particles_summarises(n):
    summary = ParticleBelief.from_prior(priors.large_uncertainty(), n, seed=0).summary()
    assert (n == 1 and math.isnan(summary["differential_entropy"])) or math.isfinite(summary["differential_entropy"])


def test_an_episode_with_one_particle_runs():
    episode = run_episode(priors.large_uncertainty(), "box", "stability", attempts=1, seed=0, num_particles=1,
                          planner_options={"num_grasps": 10})
    assert episode.attempts_used == 1


# -- the remaining cases of the issue: each fails on the old code -----------------------------
@pytest.mark.parametrize("fields, name", [((math.nan, 0, 0), "Pose2D.x"), ((0, 0, math.inf), "Pose2D.theta"), ((0, np.float64("nan"), 0), "Pose2D.y")])
def test_a_pose_of_plain_numbers_must_be_finite(fields, name):
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        Pose2D(*fields)


def test_a_pose_of_tensors_is_checked_where_it_enters():
    # Pose2D of tensors is built in the hot paths (documented): not checked on construction ...
    assert bool(Pose2D(torch.tensor([math.nan]), torch.zeros(1), torch.zeros(1)).is_finite().any()) is False
    with pytest.raises(ValueError, match="true_pose must be finite"):  # ... but where a pose enters
        as_pose2d(Pose2D(torch.tensor(math.nan), torch.tensor(0.0), torch.tensor(0.0)), "true_pose")


@pytest.mark.parametrize("psi", [1e300, -1e4, 1000.001])
def test_a_grasp_direction_beyond_a_thousand_radians_is_refused(psi):
    with pytest.raises(ValueError, match=r"Grasp.psi must be finite and in \[-1000, 1000\]"):
        Grasp(0.0, 0.0, psi)
    assert -math.pi < Grasp(0.0, 0.0, 1000.0).psi <= math.pi


def _prior_with_a_nan_extra_site():
    pyro.sample("x", dist.Normal(0.0, 0.01))
    pyro.sample("y", dist.Normal(0.0, 0.01))
    pyro.sample("theta", dist.VonMises(0.0, 4.0))
    pyro.sample("extra", dist.Normal(torch.tensor(math.nan), 1.0, validate_args=False))


def test_a_nan_in_a_custom_priors_extra_site_is_refused():
    with pytest.raises(ValueError, match="non-finite values for extra"):
        ParticleBelief.from_prior(_prior_with_a_nan_extra_site, 10)


def test_mixture_weights_whose_sum_overflows_are_normalised():
    assert priors.mixture_prior([(0, 0, 0), (0.02, 0, 0)], weights=[1e308, 1.5e308]).weights.tolist() == pytest.approx([0.4, 0.6])
    assert priors.unknown_object(["box", "mug"], probs=[1e308, 1e308]).probs.tolist() == [0.5, 0.5]
    assert torch.isfinite(ParticleBelief.from_prior(priors.mixture_prior([(0, 0, 0), (0.02, 0, 0)], weights=[1e308, 1e308]), 10).weights).all()


@pytest.mark.parametrize("std", [-1.0, math.nan, math.inf, 0.5, "0.1"])
def test_joint_noise_must_be_between_0_and_a_tenth_of_a_radian(std):
    from simulators import world_class

    with pytest.raises((TypeError, ValueError), match="joint_noise_std"):
        world_class()("box", joint_noise_std=std)


@pytest.mark.parametrize("joints, approach, named", [([1e6] * 6, 0.0, "joint_angles"), ([0.5, 3.2, 0.5, 0.5, 0.5, 0.5], 0.0, "joint_angles"),
                                                    ([-3.2] + [0.5] * 5, 0.0, "joint_angles"), ([0.5] * 6, -1e9, "approach"),
                                                    ([0.5] * 6, 5.0, "approach")])
def test_readings_the_hand_cannot_produce_are_refused_by_update(joints, approach, named):
    belief = toy_belief()
    before, rng = belief.to_dict(), belief.generator.get_state()
    with pytest.raises(ValueError, match=f"Readings.{named} must lie within"):
        belief.update(Grasp(0.0, 0.0, 0.0), Readings(joints, [0.0] * 7, approach, 0.0))
    assert belief.to_dict() == before and torch.equal(belief.generator.get_state(), rng)


@pytest.mark.filterwarnings("ignore:every particle has zero likelihood")  # the toy models explain no such reading
def test_a_finger_pushed_back_beyond_its_joint_limit_is_a_reading():
    # PyBullet's joint limits are soft: distal joints read down to -0.74 rad (limit 0) on the report seed.
    belief = toy_belief()
    belief.update(Grasp(0.0, 0.0, 0.0), Readings([0.5, -0.74, 0.5, 0.9, 2.5, 0.5], [0.0] * 7, 0.0, 0.0))
    assert all(torch.isfinite(v).all() for v in belief.values.values()) and abs(float(belief.weights.sum()) - 1.0) < 1e-9


def test_batched_readings_are_refused_by_update():
    belief = toy_belief()
    before = belief.to_dict()
    with pytest.raises(ValueError, match="readings must be one attempt's"):
        belief.update(Grasp(0.0, 0.0, 0.0), Readings(torch.zeros(2, 6), torch.zeros(2, 7), torch.zeros(2), torch.zeros(2)))
    assert belief.to_dict() == before


@pytest.mark.parametrize("tau", [2, 1.0001, -0.1])
def test_tau_is_a_probability(tau):
    with pytest.raises(ValueError, match=r"tau must be a finite number in \[0, 1\]"):
        make_planner(f"informative@tau={tau}")
    assert make_planner("informative@tau=1").tau == 1 and make_planner("informative@tau=0").tau == 0


def test_a_grasp_set_needs_one_approach_per_pose():
    three = Pose2D(torch.zeros(3), torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError, match=r"one approach per pose \(3\), got 1"):
        GraspSet(three, ["side"])
    with pytest.raises(ValueError, match="side, top only"):
        GraspSet(three, ["side", "under", "top"])
    with pytest.raises(TypeError, match="GraspSet.poses"):
        GraspSet([0, 0, 0], ["side"])


EMPTY = GraspSet(Pose2D(torch.zeros(0), torch.zeros(0), torch.zeros(0)), [])
NAN_POSE = GraspSet(Pose2D(torch.tensor([0.0, math.nan]), torch.zeros(2), torch.zeros(2)), ["side", "top"])


@pytest.mark.parametrize("call", ["decide", "expected_stability", "expected_entropy"])
@pytest.mark.parametrize("grasps, error, message", [(EMPTY, ValueError, "grasps must hold at least one grasp"),
                                                    (NAN_POSE, ValueError, r"grasps\[1\] has a pose that is not finite"),
                                                    ([Grasp(0.0, 0.0, 0.0)], TypeError, "grasps must be a probgrasp.pose.GraspSet"),
                                                    ("side", TypeError, "grasps must be a probgrasp.pose.GraspSet")])
def test_planners_refuse_bad_grasp_sets_naming_them(call, grasps, error, message):
    belief = toy_belief()
    with pytest.raises(error, match=message):
        _plan(call, belief, grasps)


@pytest.mark.parametrize("call", ["decide", "expected_stability", "expected_entropy"])
@pytest.mark.parametrize("belief", [None, [1, 2], {"x": 0}])
def test_planners_refuse_what_is_not_a_belief(call, belief):
    with pytest.raises(TypeError, match="belief must be a probgrasp.ParticleBelief"):
        _plan(call, belief, GraspSet.from_grasps([Grasp(0.0, 0.0, 0.0)]))


def _plan(call, belief, grasps):
    if call == "decide":
        return make_planner("informative", num_samples=2).decide(belief, grasps=grasps)
    return getattr(expected, call)(belief, grasps)


@pytest.mark.parametrize("value", [torch.tensor(0.02), np.float32(0.02), np.array(0.02), torch.tensor([0.02])])
def test_scales_may_be_0_dim_tensors_and_numpy_numbers(value):
    assert float(priors.gaussian_prior(sigma_xy=value).sigma_xy) == pytest.approx(0.02)
    assert float(priors.mixture_prior([(0, 0, 0)], kappa=value).kappa) == pytest.approx(0.02)
    with pytest.raises(ValueError, match="sigma_xy must be a positive finite number, got -0.0"):
        priors.gaussian_prior(sigma_xy=-value)


BAD_SEEDS = [(-1, ValueError), (2**32, ValueError), (2**70, ValueError), (1.5, TypeError), (True, TypeError), ("0", TypeError)]


@pytest.mark.parametrize("seed, error", BAD_SEEDS)
def test_every_seed_is_an_int_in_the_32_bit_range(seed, error, monkeypatch):
    from simulators import world_class

    message = r"seed must be an int in \[0, 2\*\*32 - 1\]"
    with pytest.raises(error, match=message):
        ParticleBelief.from_prior(priors.large_uncertainty(), 10, seed=seed)
    with pytest.raises(error, match=message):
        world_class()("box", seed=seed)
    with pytest.raises(error, match=message):
        make_planner("stability", seed=seed)
    import probgrasp.gp.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "load_models", lambda *a, **k: pytest.fail("models loaded before the seed was checked"))
    with pytest.raises(error, match=message):
        run_episode(priors.large_uncertainty(), "box", seed=seed)
    assert ParticleBelief.from_prior(priors.large_uncertainty(), 10, seed=2**32 - 1).seed == 2**32 - 1


@pytest.mark.parametrize("sidecar, named", [([1, 2], "a JSON list, not an object"), ({"kind": "x"}, "without format_version"),
                                            ("hand", "without hand_fingerprint")])
def test_a_sidecar_that_is_not_the_header_save_models_writes_is_refused(tmp_path, sidecar, named):
    from probgrasp.gp.checkpoint import SIDECAR_HEADER, CheckpointError, load_models

    if sidecar == "hand":
        sidecar = {k: "x" for k in SIDECAR_HEADER if k != "hand_fingerprint"}
    (tmp_path / "models.pt").write_bytes(b"not read: the sidecar is checked first")
    (tmp_path / "models.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match=f"sidecar .* is {named}"):
        load_models(tmp_path / "models.pt")
