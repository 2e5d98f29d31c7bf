"""The likelihood of the object's pose given the grasp attempts made on it.

One object, ``GraspLikelihood``, scores and simulates readings for everything that needs them:
the Pyro model's sites (``probgrasp.model``), the belief's reweighting and MCMC moves, and every
planner's simulated updates (``next_attempt``). Its parts:

**One attempt.** At the relative pose ``r_t = G_t^-1 O`` an attempt's readings split in two.
The *discrete* ones are independent given ``r_t``, each from its GP classifier: whether each
finger closed to its limit touching nothing (its joints then Normal at the limit, its pads
silent) or was stopped (its pads each touch with their probability), whether the object stopped
the approach (else the shortfall is the free approach's Normal), the palm pad, and the shake
test's outcome. Which regime a finger or the approach was in is read off the readings
(``SensorParams.approach_stopped``, ``observed_stopped``), as the training data were labelled.
The *continuous* ones are the joints of the stopped fingers and the shortfall of a stopped
approach: each standardised residual ``e = (y - mu(r)) / s(r)`` is warped to a normal deviate
``z = g(e)`` (``probgrasp.gp.warping``: heavy tails, closed form). Where fingers 1 and 2 are
tied, finger 2 is finger 1's copy plus noise and adds no evidence.

**Errors shared across readings and attempts.** The ``z`` of all attempts of one grasp type are
jointly Gaussian, with covariance (rows and columns indexed by attempt ``s, t`` and reading
``c, c'``, in ``NUM_CONTINUOUS`` order)

    Sigma = C kron R,        R[s, t] = share * k(r_s, r_t) + (1 - share) [s = t],

* ``C``: the readings' correlation within an attempt (``SensorParams.reading_corr``): an
  attempt's readings err together;
* ``R``: a fraction ``share`` of each reading's error is a smooth function of the relative pose,
  the emulator's discrepancy (Kennedy and O'Hagan 2001), with a squared-exponential kernel ``k``
  of ``lengthscale`` (x, y in metres, theta in radians, modulo the object's symmetry), so
  attempts at nearby relative poses repeat each other's errors instead of counting as
  independent evidence (a grasp repeated at the same relative pose adds almost nothing).

``Sigma`` has a unit diagonal and is positive semi-definite (a Kronecker product of correlation
matrices). Attempts of different grasp types are independent. (The sparse GPs' own function
uncertainty, shared by attempts the same way, was measured as a term of its own and left out:
on 1,600 held-out episodes its log score was no better; it stays in each reading's variance.) An attempt's log-likelihood given the ones before it is its discrete terms,
its readings' log-Jacobian ``sum log g'(e) - log s`` and its rows of the Gaussian's sequential
factorisation; summed over attempts, that is the joint. ``share`` and ``lengthscale`` (and one
learning rate per grasp type, if any) are the ``Calibration`` record beside the checkpoint,
fitted by the recipe on simulated episodes; without one, ``share = 0`` and the rate is 1.

Modules: ``attempt`` (one attempt's terms and sampler), ``gaussian`` (the shared errors'
Gaussian), ``joint`` (``GraspLikelihood``), ``calibration`` (the record); their public names are
here.

Shapes: ``N`` particles, ``T`` attempts, ``G`` candidate grasps, ``K`` simulated readings.
"""

from probgrasp.likelihood.attempt import (
    LIKELIHOOD_HEADS, PROB_EPS, SENSOR_HEADS, TIED_CHANNELS, attempt_log_prob, attempt_terms, AttemptTerms,
    bernoulli_log_prob, clamp_prob, observed_stopped, present_readings, sample_readings, standard_noise, unused_outputs)
from probgrasp.likelihood.calibration import CALIBRATION_FILE, CALIBRATION_KIND, CALIBRATION_VERSION, Calibration, TypeCalibration
from probgrasp.likelihood.gaussian import (
    grouped_gaussian_log_prob, joint_covariance, kronecker_gaussian_terms, masked_gaussian_terms, pose_kernel,
    present_covariance)
from probgrasp.likelihood.joint import grasp_type, GraspLikelihood, likelihood_for, NextAttempt, NextAttempts

__all__ = [
    "AttemptTerms", "CALIBRATION_FILE", "CALIBRATION_KIND", "CALIBRATION_VERSION", "Calibration",
    "GraspLikelihood", "LIKELIHOOD_HEADS", "NextAttempt", "NextAttempts", "PROB_EPS", "SENSOR_HEADS",
    "TIED_CHANNELS", "TypeCalibration", "attempt_log_prob", "attempt_terms", "bernoulli_log_prob",
    "clamp_prob", "grasp_type", "grouped_gaussian_log_prob", "joint_covariance", "kronecker_gaussian_terms",
    "likelihood_for", "masked_gaussian_terms", "observed_stopped", "pose_kernel", "present_covariance", "present_readings",
    "sample_readings", "standard_noise", "unused_outputs",
]
