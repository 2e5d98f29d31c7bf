"""Inference on a particle belief, in the pieces of an SMC sampler (``probgrasp.belief`` holds the
state and orchestrates them):

* ``smc``: effective sample size, systematic resampling (within objects), the tempering schedule;
* ``target``: the posterior that rejuvenation leaves invariant (prior or physical mode's
  transition, times the attempts' likelihoods);
* ``kernels``: rejuvenation kernels behind one protocol (random-walk MH, Gibbs over discrete sites);
* ``recovery``: fresh particles when none explains the readings;
* ``summaries``: moments, entropies, modes, the posterior's CDF at a pose;
* ``config``: ``BeliefConfig`` and ``UpdateInfo``; ``saved``: the belief's file format.
"""

from probgrasp.inference.config import BeliefConfig, UpdateInfo
from probgrasp.inference.kernels import GibbsSweep, Kernel, RandomWalk, rejuvenate
from probgrasp.inference.smc import effective_sample_size, resample_by_object, systematic_resample
from probgrasp.inference.summaries import discrete_entropy, find_modes, knn_entropy, posterior_cdf, weighted_moments
from probgrasp.inference.target import Target, Transition

__all__ = ["BeliefConfig", "GibbsSweep", "Kernel", "RandomWalk", "Target", "Transition", "UpdateInfo", "discrete_entropy",
           "effective_sample_size", "find_modes", "knn_entropy", "posterior_cdf", "rejuvenate", "resample_by_object",
           "systematic_resample", "weighted_moments"]
