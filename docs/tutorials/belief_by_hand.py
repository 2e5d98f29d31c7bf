"""Updating a belief by hand from a simulated grasp, and letting a planner choose the next one.

    python docs/tutorials/belief_by_hand.py [--tiny]

What ``run_episode`` does in a loop, step by step: a belief from a prior, a grasp executed in
the PyBullet world at the (unknown to the belief) true pose, the belief updated on what the hand
sensed, then a planner's decision on the updated belief.
"""

import math
import sys

from probgrasp import BeliefConfig, Grasp, GraspWorld, ParticleBelief, Pose2D, load_models, make_planner, priors

TINY = "--tiny" in sys.argv
N = 200 if TINY else 1000  # particles

models = load_models("box")                        # the shipped box's learned models
prior = priors.large_uncertainty()                 # 2.5 cm per axis, about 0.5 rad, around (0, 0, 0)
belief = ParticleBelief.from_prior(prior, N, seed=0, models=models, config=BeliefConfig())
truth = Pose2D(0.03, -0.02, 0.3)                   # where the box really is: the belief never sees it


def show(label):
    mean, sd = belief.mean(), belief.covariance().diagonal().sqrt()
    error = 1000 * math.hypot(mean[0] - truth.x, mean[1] - truth.y)
    print(f"{label:24s} mean ({1000 * mean[0]:+6.1f}, {1000 * mean[1]:+6.1f}) mm, {math.degrees(mean[2]):+6.1f} deg; "
          f"sd x {1000 * sd[0]:4.1f} mm, y {1000 * sd[1]:4.1f} mm; ESS {belief.ess:6.1f}; error {error:5.1f} mm")


show("prior")
with GraspWorld("box", seed=0) as world:
    # A side grasp centred on the prior's mean, approaching along psi = 0 (the world's +x).
    grasp = Grasp(0.0, 0.0, psi=0.0)
    result = world.execute(grasp, truth)           # a GraspResult: what the hand sensed
    print(f"attempt 1: stable={result.stable}, epsilon={result.epsilon:.3f}, approach ended: {result.approach_stop}, "
          f"pads touching {sum(result.pad_contacts)} of 7")
    info = belief.update(grasp, result)            # reweight; resample and move (MH) if the ESS fell low
    print(f"  update: ESS before resampling {info.ess_before_resampling:.1f}, resampled {info.resampled}, "
          f"MH acceptance {info.acceptance if info.acceptance is None else round(info.acceptance, 2)}")
    show("after attempt 1")

    # A planner's decision on the updated belief: the informative planner explores (lowest
    # expected posterior entropy) while the best expected stability is below tau, else exploits.
    planner = make_planner("informative", num_grasps=40 if TINY else 100, num_samples=4 if TINY else 8)
    decision = planner.decide(belief)              # under the belief's own likelihood (belief.likelihood)
    g = decision.grasp
    print(f"planner: {decision.mode}, grasp at ({1000 * g.x:+.1f}, {1000 * g.y:+.1f}) mm from psi {math.degrees(g.psi):+.0f} deg "
          f"({g.approach}); expected stability {decision.expected_stability:.2f}, expected entropy {decision.expected_entropy:.2f}")

    if not result.stable:                          # the episode would go on: execute it and update again
        result = world.execute(g, truth)
        belief.update(g, result)
        print(f"attempt 2: stable={result.stable}")
        show("after attempt 2")

summary = belief.summary()                         # JSON-friendly: mean, covariance, ESS, entropies, modes
print("summary keys:", ", ".join(summary))
