"""Writing priors: Gaussian, mixtures, an identity prior, and any Pyro callable.

    python docs/tutorials/priors.py [--tiny]

A prior is any callable with ``pyro.sample`` sites ``x``, ``y`` and ``theta`` (metres, metres,
radians, world frame). The belief calls it inside a particle plate, so it is written for one
particle and the plate broadcasts it. No learned models are needed to draw from a prior.
"""

import math
import sys

import pyro
import pyro.distributions as dist
import torch

from probgrasp import ParticleBelief, priors

TINY = "--tiny" in sys.argv
N = 200 if TINY else 5000  # particles drawn from each prior


def describe(name, prior):
    """Draw N particles from ``prior`` (no models: nothing to update on) and print their spread."""
    belief = ParticleBelief.from_prior(prior, N, seed=0)
    mean, cov = belief.mean(), belief.covariance()
    sd = cov.diagonal().sqrt()
    print(f"{name:28s} mean x {1000 * mean[0]:+6.1f} mm, y {1000 * mean[1]:+6.1f} mm, theta {math.degrees(mean[2]):+6.1f} deg; "
          f"sd x {1000 * sd[0]:5.1f} mm, y {1000 * sd[1]:5.1f} mm, theta {math.degrees(sd[2]):5.1f} deg")
    return belief


# 1. The built-in levels of the paper (and one beyond it), centred on a nominal pose.
describe("small_uncertainty", priors.small_uncertainty())            # 1 cm per axis, kappa 100 (~0.1 rad)
describe("large_uncertainty", priors.large_uncertainty((0.0, 0.01, 0.3)))  # 2.5 cm, kappa 4 (~0.5 rad), about (0, 1 cm, 0.3 rad)
describe("very_large_uncertainty", priors.very_large_uncertainty())  # 4 cm, any heading

# 2. A Gaussian of your own: 15 mm per axis, heading concentrated around 0.5 rad.
describe("gaussian_prior", priors.gaussian_prior((0.02, 0.0, 0.5), sigma_xy=0.015, kappa=20.0))

# 3. A mixture: the object is at one of two places (6 cm apart), equally likely a priori.
#    The extra site "component" is a discrete latent the belief moves by exact Gibbs sweeps.
two_places = priors.mixture_prior([(-0.03, 0.0, 0.0), (0.03, 0.0, 0.0)], sigma_xy=0.01, kappa=10.0)
belief = describe("mixture_prior", two_places)
print("  modes:", [(round(1000 * m["pose"][0]), round(m["mass"], 2)) for m in belief.modes()][:2], "(x in mm, mass)")

# 4. Any Pyro callable: x Gaussian, y uniform on a 6 cm strip, heading von Mises.
def my_prior():
    pyro.sample("x", dist.Normal(0.02, 0.01))
    pyro.sample("y", dist.Uniform(-0.03, 0.03))
    pyro.sample("theta", dist.VonMises(0.5, 8.0))


describe("my_prior", my_prior)

# A prior without the three sites is refused with an error that names the missing ones.
def no_heading():
    pyro.sample("x", dist.Normal(0.0, 0.01))
    pyro.sample("y", dist.Normal(0.0, 0.01))


try:
    ParticleBelief.from_prior(no_heading, 10)
except ValueError as e:
    print("refused:", str(e).splitlines()[0])

# 5. Which object is it, too: a discrete site "object" over objects that have learned models,
#    then any pose prior. Beliefs over it report object_probs.
identity = priors.unknown_object(["box", "cylinder", "mug"], pose=priors.large_uncertainty(), probs=[0.5, 0.25, 0.25])
belief = ParticleBelief.from_prior(identity, N, seed=0)
print("unknown_object               object_probs", {k: round(v, 2) for k, v in belief.object_probs().items()})

# The named levels are what every command's --uncertainty takes.
print("levels:", ", ".join(priors.PRIORS))
assert torch.isfinite(belief.poses).all()
