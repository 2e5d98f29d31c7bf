"""Inputs that used to hang, corrupt the particles or crash deep inside: each now ends in a clear
error naming the argument, or in a defined answer."""

import math

import pytest
import torch

from probgrasp import ParticleBelief, priors, run_episode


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
