"""The belief against the simulator, on the shipped box models (small sizes)."""

import math

import pytest
import torch
from simulators import PYBULLET_REASON

pytest.importorskip("pybullet", reason=PYBULLET_REASON)

from probgrasp.belief import ParticleBelief
from probgrasp.gp.checkpoint import load_models
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import mixture_prior
from probgrasp.sim import GraspWorld


@pytest.fixture(scope="module")
def box_models():
    return load_models("box")


@pytest.mark.parametrize("spot", [-0.045, 0.045])
def test_a_grasp_along_the_axis_of_a_two_spot_prior_leaves_the_belief_on_the_right_spot(box_models, spot):
    # The object is at one of two spots 9 cm apart on the approach axis. A side grasp between
    # them along that axis gives nearly the same finger readings at either spot; where the
    # guarded approach stopped tells them apart.
    prior = mixture_prior(means=[(-0.045, 0.0, 0.0), (0.045, 0.0, 0.0)], sigma_xy=0.005, kappa=50.0)
    belief = ParticleBelief.from_prior(prior, 800, seed=1, models=box_models)
    grasp = Grasp(0.0, 0.0, 0.0)
    with GraspWorld("box") as world:
        result = world.execute(grasp, Pose2D(spot + 0.003, 0.002, 0.05))
    belief.update(grasp, result)
    on_spot = float(belief.weights[(belief.poses[:, 0] - spot).abs() < 0.02].sum())
    assert on_spot > 0.95, (on_spot, result.approach_shortfall, result.stable)
    assert float(belief.mean()[0]) == pytest.approx(spot, abs=0.01)


def test_readings_the_models_predict_cover_what_the_simulator_reads(box_models):
    # A handful of simulated grasps near the centre: each reading's log-likelihood at the true
    # pose lies within the spread of log-likelihoods of readings the model itself samples there.
    from probgrasp.gp.prediction import Readings
    from probgrasp.likelihood import likelihood_for
    from probgrasp.pose import GraspSet

    likelihood = likelihood_for(box_models)
    g = torch.Generator().manual_seed(0)
    with GraspWorld("box") as world:
        for k in range(4):
            truth = (torch.randn(3, generator=g, dtype=torch.float64) * torch.tensor([0.015, 0.015, 0.5], dtype=torch.float64)).tolist()
            grasp = Grasp(0.0, 0.0, k * math.pi / 4)
            result = world.execute(grasp, Pose2D(*truth))
            readings = Readings.from_result(result)
            pose = torch.tensor([truth], dtype=torch.float64)
            ll = float(likelihood.log_likelihood([(grasp, readings)], pose)[0])  # tempered, as updates are
            (_, part), = likelihood.next_attempt([], GraspSet.from_grasps([grasp]), pose).parts
            sampled = part.sample(torch.zeros(400, dtype=torch.long), seed=k)  # (1, 400) readings at the true pose
            own = part.log_prob(sampled).reshape(-1)  # tempered likewise
            assert ll > float(torch.quantile(own, 0.005)), (k, ll, float(own.median()))
