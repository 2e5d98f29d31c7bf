"""The particle belief against exact answers, and its robustness."""

import math

import numpy as np
import pytest
import torch

from probgrasp import model as gm
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.inference.smc import systematic_resample
from probgrasp.inference.summaries import circular_mean, discrete_entropy, find_modes, knn_entropy
from probgrasp.inference.kernels import GibbsSweep
from probgrasp.inference.target import Target
from probgrasp.gp.prediction import Prediction, Readings, SensorParams
from probgrasp.likelihood import GraspLikelihood
from probgrasp.pose import Grasp
from probgrasp.priors import gaussian_prior, mixture_prior

D = torch.float64
NOISE = 0.01  # std of the toy joint readings


class LinearGaussianModels:
    """Toy sensor: joints 0 and 1 read the relative position (r_x, r_y) with Gaussian noise
    (Student-t with 1e6 degrees of freedom), no finger ever closes, pads and outcome carry no
    information (probability 1/2): the posterior is the Kalman filter's."""

    object_name = "toy"

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        b = r.shape[:-1]
        mean = torch.zeros(b + (6,), dtype=D)
        mean[..., 0], mean[..., 1] = r[..., 0], r[..., 1]
        full = lambda v, w: torch.full(b + (w,), v, dtype=D)  # noqa: E731
        return Prediction(toy_params(), joint_mean=mean, joint_scale=full(NOISE, 6), closed_prob=full(0.0, 3), pad_prob=full(0.5, 7),
                          approach_free_prob=torch.full(b, 0.5, dtype=D), approach_mean=torch.zeros(b, dtype=D),
                          approach_scale=torch.ones(b, dtype=D), stable_prob=torch.full(b, 0.5, dtype=D),
                          epsilon_mean=torch.zeros(b, dtype=D), epsilon_var=torch.ones(b, dtype=D))


def toy_params():
    """Nearly Gaussian joints (1e6 degrees of freedom), no correlation between readings, no tie;
    an approach reading that says nothing (its distribution does not depend on the pose)."""
    return SensorParams(joint_df=torch.full((6,), 1e6, dtype=D), approach_df=torch.tensor(5.0, dtype=D), closed_mean=torch.full((6,), 2.4, dtype=D),
                        closed_scale=torch.full((6,), 0.01, dtype=D), tied=False, tie_scale=torch.full((2,), 0.01, dtype=D),
                        free_mean=torch.tensor(0.0, dtype=D), free_scale=torch.tensor(1.0, dtype=D), reading_corr=torch.eye(7, dtype=D))


def reading(zx, zy):
    return Readings(torch.tensor([zx, zy, 0, 0, 0, 0], dtype=D), torch.zeros(7, dtype=D), torch.tensor(0.0, dtype=D), torch.tensor(0.0, dtype=D))


def test_linear_gaussian_matches_kalman_filter():
    mu0, sigma0 = np.array([0.01, -0.02]), 0.02
    prior = gaussian_prior(mean=(mu0[0], mu0[1], 0.0), sigma_xy=sigma0, kappa=50.0)
    belief = ParticleBelief.from_prior(prior, 20000, seed=0, models=LinearGaussianModels())
    mean, var = mu0.copy(), np.array([sigma0**2, sigma0**2])
    # Two attempts from grasps at the origin, psi = 0 (so r = O) and psi = pi/2 (r = R^T O).
    observations = [(Grasp(0.0, 0.0, 0.0), np.array([0.015, -0.01])), (Grasp(0.0, 0.0, math.pi / 2), np.array([-0.012, -0.013]))]
    for grasp, z in observations:
        belief.update(grasp, reading(*z))
        if grasp.psi == 0.0:
            zx, zy = z  # reads (x, y)
        else:
            zx, zy = -z[1], z[0]  # r = (y, -x): reads y and -x
        gain = var / (var + NOISE**2)
        mean = mean + gain * (np.array([zx, zy]) - mean)
        var = (1 - gain) * var
    got_mean = belief.mean()[:2].numpy()
    got_var = torch.diagonal(belief.covariance())[:2].numpy()
    assert np.abs(got_mean - mean).max() < 0.1 * math.sqrt(var[0])
    assert np.allclose(got_var, var, rtol=0.1)
    # Theta is not observed: it keeps its prior spread (von Mises kappa 50, std ~0.14 rad).
    assert belief.covariance()[2, 2].item() == pytest.approx(1 / 50, rel=0.15)


def grid_posterior(prior, models, attempts, n=41):
    xs = torch.linspace(-0.06, 0.06, n, dtype=D)
    ts = torch.linspace(-math.pi, math.pi, 37, dtype=D)[:-1]
    X, Y, T = torch.meshgrid(xs, xs, ts, indexing="ij")
    values = {"x": X.reshape(-1), "y": Y.reshape(-1), "theta": T.reshape(-1)}
    log_p = gm.log_joint(prior, GraspLikelihood(models), attempts, values)
    w = torch.exp(log_p - torch.logsumexp(log_p, 0))
    return values, w


def test_particle_posterior_matches_grid_posterior():
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=0.015, kappa=10.0)
    models = LinearGaussianModels()
    attempts = [(Grasp(0.005, 0.0, 0.3), reading(0.012, 0.004))]
    belief = ParticleBelief.from_prior(prior, 4000, seed=1, models=models)
    for g, z in attempts:
        belief.update(g, z)
    values, w = grid_posterior(prior, models, attempts)
    grid_mean = torch.stack([w @ values["x"], w @ values["y"]])
    assert torch.allclose(belief.mean()[:2], grid_mean, atol=1.5e-3)
    # Total variation between the x marginals on 1 cm bins.
    bins = torch.linspace(-0.06, 0.06, 13, dtype=D)
    hist = lambda x, weights: torch.zeros(12, dtype=D).index_add_(0, (torch.bucketize(x, bins) - 1).clamp(0, 11), weights)  # noqa: E731
    tv = 0.5 * (hist(belief.poses[:, 0].contiguous(), belief.weights) - hist(values["x"], w)).abs().sum()
    assert tv < 0.1


def test_bimodal_belief_keeps_the_right_mode():
    prior = mixture_prior(means=[(-0.03, 0.0, 0.0), (0.03, 0.0, 0.0)], sigma_xy=0.005, kappa=50.0)
    belief = ParticleBelief.from_prior(prior, 2000, seed=2, models=LinearGaussianModels())
    assert len(belief.modes()) == 2
    belief.update(Grasp(0.0, 0.0, 0.0), reading(0.029, 0.001))
    modes = belief.modes()
    assert modes[0]["pose"][0] == pytest.approx(0.03, abs=0.005) and modes[0]["mass"] > 0.95
    assert belief.mean()[0].item() == pytest.approx(0.03, abs=0.005)  # not the average of the modes


def test_systematic_resampling_frequencies():
    weights = torch.tensor([0.5, 0.25, 0.125, 0.0625, 0.0625], dtype=D)
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        counts = torch.bincount(systematic_resample(torch.log(weights), g), minlength=5)
        expected = 5 * weights
        assert torch.all(counts >= torch.floor(expected)) and torch.all(counts <= torch.ceil(expected))
        assert counts.sum() == 5
    big = torch.rand(1000, dtype=D, generator=g)
    counts = torch.bincount(systematic_resample(torch.log(big), g), minlength=1000)
    expected = 1000 * big / big.sum()
    assert torch.all((counts - expected).abs() < 1.0 + 1e-9)


def test_circular_mean_across_the_seam():
    theta = torch.tensor([math.pi - 0.1, -math.pi + 0.1, math.pi - 0.05, -math.pi + 0.05], dtype=D)
    mean = circular_mean(theta, torch.full((4,), 0.25, dtype=D))
    assert abs(abs(mean.item()) - math.pi) < 1e-9  # the arithmetic mean would say 0
    prior = gaussian_prior(mean=(0.0, 0.0, math.pi), sigma_xy=0.01, kappa=100.0)
    belief = ParticleBelief.from_prior(prior, 5000, seed=3)
    assert abs(abs(belief.mean()[2].item()) - math.pi) < 0.01
    assert belief.covariance()[2, 2].item() == pytest.approx(0.01, rel=0.1)  # 1/kappa, not ~pi^2


def test_entropies():
    assert discrete_entropy(torch.zeros(100, dtype=D)).item() == pytest.approx(math.log(100))
    assert discrete_entropy(torch.tensor([0.0, -math.inf, -math.inf], dtype=D)).item() == pytest.approx(0.0)
    # k-NN differential entropy of a Gaussian, std (1 cm, 1 cm, 0.1 rad): 1.5 log(2 pi e) + log(1e-5).
    g = torch.Generator().manual_seed(0)
    std = torch.tensor([0.01, 0.01, 0.1], dtype=D)
    poses = torch.randn(2000, 3, generator=g, dtype=D) * std
    exact = 1.5 * math.log(2 * math.pi * math.e) + math.log(1e-5)
    assert knn_entropy(poses, torch.full((2000,), 1 / 2000, dtype=D)) == pytest.approx(exact, abs=0.15)
    # Weighted: the same Gaussian's particles reweighted to half its spread.
    wide = torch.randn(4000, 3, generator=g, dtype=D) * std
    log_w = -0.5 * ((wide / (std / 2)) ** 2).sum(1) + 0.5 * ((wide / std) ** 2).sum(1)
    narrow = exact + 3 * math.log(0.5)
    assert knn_entropy(wide, torch.softmax(log_w, 0)) == pytest.approx(narrow, abs=0.25)


def test_underflowing_likelihoods_stay_finite(monkeypatch):
    belief = ParticleBelief.from_prior(gaussian_prior(), 100, seed=4, models=LinearGaussianModels())
    ll = -900.0 - torch.arange(100, dtype=D)  # e^-900 underflows to 0 in float64
    monkeypatch.setattr(GraspLikelihood, "attempt_log_likelihoods", lambda self, attempts, poses, *a, **k: ll.clone()[None])
    info = belief.update(Grasp(0, 0, 0), reading(0, 0))
    assert torch.isfinite(belief.log_weights).all() and not info.recovered
    expected = torch.softmax(-torch.arange(100, dtype=D), 0)  # what linear space would give, were it not 0/0
    assert info.ess_before_resampling == pytest.approx(1 / (expected**2).sum().item(), rel=1e-9)
    assert info.resampled


def test_zero_likelihood_everywhere_recovers_with_a_warning(monkeypatch):
    belief = ParticleBelief.from_prior(gaussian_prior(sigma_xy=0.01), 200, seed=5, models=LinearGaussianModels())
    spread_before = belief.covariance()[0, 0].item()
    monkeypatch.setattr(GraspLikelihood, "attempt_log_likelihoods",
                        lambda self, attempts, poses, *a, **k: torch.full((len(attempts), len(poses)), -math.inf, dtype=D))
    with pytest.warns(RuntimeWarning, match="zero likelihood"):
        info = belief.update(Grasp(0, 0, 0), reading(0, 0))
    assert info.recovered
    assert torch.isfinite(belief.log_weights).all() and not torch.isnan(belief.poses).any()
    assert belief.covariance()[0, 0].item() > 2.0 * spread_before  # broadened (2x in std)


def test_bad_readings_raise():
    belief = ParticleBelief.from_prior(gaussian_prior(), 50, seed=6, models=LinearGaussianModels())

    class Result:
        joint_angles = [float("nan")] * 6
        pad_contacts = [False] * 7
        approach_shortfall = 0.0
        stable = False

    with pytest.raises(ValueError, match="finite"):
        belief.update(Grasp(0, 0, 0), Result())
    Result.joint_angles = [0.0] * 5
    with pytest.raises(ValueError, match="6 joint angles"):
        belief.update(Grasp(0, 0, 0), Result())


def test_rejuvenation_targets_the_posterior_and_adapts():
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=0.02, kappa=20.0)
    belief = ParticleBelief.from_prior(prior, 3000, seed=7, models=LinearGaussianModels(),
                                       config=BeliefConfig(ess_threshold=1.0, mcmc_steps=20))
    info = belief.update(Grasp(0, 0, 0), reading(0.01, 0.0))
    assert info.resampled and 0.1 < info.acceptance < 0.7
    distinct = len(torch.unique(belief.values["x"]))
    assert distinct > 0.8 * belief.num_particles  # moves spread the resampled duplicates
    post_var = 1 / (1 / 0.02**2 + 1 / NOISE**2)
    post_mean = post_var * 0.01 / NOISE**2
    assert belief.mean()[0].item() == pytest.approx(post_mean, abs=0.1 * math.sqrt(post_var))
    assert belief.covariance()[0, 0].item() == pytest.approx(post_var, rel=0.15)


def test_serialisation_round_trip():
    prior = gaussian_prior()
    belief = ParticleBelief.from_prior(prior, 100, seed=9, models=LinearGaussianModels())
    belief.update(Grasp(0, 0, 0), reading(0.001, 0.0))
    again = ParticleBelief.from_dict(belief.to_dict(), prior, LinearGaussianModels())
    assert torch.equal(again.poses, belief.poses) and torch.equal(again.log_weights, belief.log_weights)
    assert len(again.attempts) == 1 and torch.equal(again.attempts[0][1].joint_angles, belief.attempts[0][1].joint_angles)


def test_modes_of_a_single_gaussian():
    belief = ParticleBelief.from_prior(gaussian_prior(sigma_xy=0.005, kappa=100.0), 1000, seed=10)
    modes = find_modes(belief.poses, belief.weights)
    assert len(modes) == 1 and modes[0]["mass"] > 0.95


def kalman(mean, var, observations, noise=NOISE):
    """Exact posterior of the toy's (x, y) after ``(grasp, z)`` readings from grasps at the
    origin with psi = 0 (reads (x, y)); per axis mean and variance."""
    for z in observations:
        gain = var / (var + noise**2)
        mean, var = mean + gain * (z - mean), (1 - gain) * var
    return mean, var


def tv_x(belief, values, w, bins=torch.linspace(-0.06, 0.06, 25, dtype=D)):
    hist = lambda x, weights: torch.zeros(len(bins) - 1, dtype=D).index_add_(0, (torch.bucketize(x, bins) - 1).clamp(0, len(bins) - 2), weights)  # noqa: E731
    return float(0.5 * (hist(belief.poses[:, 0].contiguous(), belief.weights) - hist(values["x"], w)).abs().sum())


def bimodal_grid(prior, models, attempts):
    """The grid posterior over (x, y) at theta = 0 of a two-component mixture prior, the
    component marginalised (the mixture's density at each pose): ``(grid values, weights)``."""
    xs = torch.linspace(-0.06, 0.06, 241, dtype=D)
    X, Y = torch.meshgrid(xs, xs, indexing="ij")
    grid = {"x": X.reshape(-1), "y": Y.reshape(-1), "theta": torch.zeros(X.numel(), dtype=D)}
    likelihood = GraspLikelihood(models)
    log_p = torch.logsumexp(torch.stack([gm.log_joint(prior, likelihood, attempts, {**grid, "component": torch.full_like(grid["x"], k)})
                                         for k in (0.0, 1.0)]), 0)
    return grid, torch.exp(log_p - torch.logsumexp(log_p, 0))


def test_bimodal_prior_after_three_attempts_smc_matches_the_grid_at_least_as_well_as_importance_sampling():
    # Two modes 4 cm apart; three readings between them pull the posterior off both prior modes,
    # where the component label of each particle must be able to follow (the Gibbs sweep).
    prior = mixture_prior(means=[(-0.02, 0.0, 0.0), (0.02, 0.0, 0.0)], sigma_xy=0.01, kappa=20.0)
    models = LinearGaussianModels()
    readings = [reading(0.008, 0.0), reading(0.006, 0.001), reading(0.007, -0.001)]
    attempts = [(Grasp(0.0, 0.0, 0.0), z) for z in readings]
    smc = ParticleBelief.from_prior(prior, 2000, seed=11, models=models, config=BeliefConfig(mcmc_steps=10))
    plain = ParticleBelief.from_prior(prior, 2000, seed=11, models=models, config=BeliefConfig(ess_threshold=0.0))
    for g, z in attempts:
        smc.update(g, z)
        plain.update(g, z)
    grid, w = bimodal_grid(prior, models, attempts)
    grid_mean = float(w @ grid["x"])
    assert abs(float(smc.mean()[0]) - grid_mean) <= max(abs(float(plain.mean()[0]) - grid_mean), 5e-4)
    assert tv_x(smc, grid, w) <= tv_x(plain, grid, w) + 0.02
    # the labels moved: particles near x = 0.007 belong to either mode with their true odds
    assert 0 < float(smc.values["component"].double().mean()) < 1


def test_recovery_is_importance_corrected():
    # Force the recovery (no reading is "explainable"): the fresh particles, weighted by prior
    # over proposal times likelihood, must describe the exact posterior.
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=0.01, kappa=20.0)
    belief = ParticleBelief.from_prior(prior, 10000, seed=12, models=LinearGaussianModels(),
                                       config=BeliefConfig(min_log_likelihood=math.inf, ess_threshold=0.0))
    with pytest.warns(RuntimeWarning, match="zero likelihood"):
        info = belief.update(Grasp(0.0, 0.0, 0.0), reading(0.004, -0.003))
    assert info.recovered
    mean, var = kalman(np.zeros(2), np.full(2, 0.01**2), [np.array([0.004, -0.003])])
    assert np.abs(belief.mean()[:2].numpy() - mean).max() < 0.1 * math.sqrt(var[0])
    assert np.allclose(torch.diagonal(belief.covariance())[:2].numpy(), var, rtol=0.15)
    # theta is unobserved: its prior, not the broadened proposal's spread
    assert belief.covariance()[2, 2].item() == pytest.approx(1 / 20, rel=0.2)


def test_physical_mode_rejuvenation_targets_the_filtering_posterior():
    # Kalman filter with process noise: observe, move (noise q), observe again. The SMC+MH belief
    # (the MH target is the transition from each particle's ancestor times the new likelihood)
    # must match it, not the static posterior of both readings at the moved pose.
    sigma0, q = 0.01, 0.02
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=sigma0, kappa=20.0)
    belief = ParticleBelief.from_prior(prior, 5000, seed=13, models=LinearGaussianModels(), config=BeliefConfig(ess_threshold=1.0))
    z1, z2 = np.array([0.01, 0.0]), np.array([-0.01, 0.004])
    belief.update(Grasp(0.0, 0.0, 0.0), reading(*z1))
    belief.propagate(torch.zeros(3, dtype=D), torch.tensor([q, q, 0.01], dtype=D))
    belief.update(Grasp(0.0, 0.0, 0.0), reading(*z2))
    mean, var = kalman(np.zeros(2), np.full(2, sigma0**2), [z1])
    mean, var = kalman(mean, var + q**2, [z2])
    assert np.abs(belief.mean()[:2].numpy() - mean).max() < 0.15 * math.sqrt(var[0])
    assert np.allclose(torch.diagonal(belief.covariance())[:2].numpy(), var, rtol=0.2)
    static_mean, static_var = kalman(np.zeros(2), np.full(2, sigma0**2), [z1, z2])
    assert np.abs(mean - static_mean).max() > 0.5 * math.sqrt(var[0]) and (var > 2 * static_var).all()  # the check can tell them apart


def test_a_failing_update_leaves_the_belief_unchanged(monkeypatch):
    belief = ParticleBelief.from_prior(gaussian_prior(sigma_xy=0.02), 300, seed=14, models=LinearGaussianModels(),
                                       config=BeliefConfig(ess_threshold=1.0))
    belief.update(Grasp(0, 0, 0), reading(0.01, 0.0))
    before, rng = belief.to_dict(), belief.generator.get_state()
    calls = {"n": 0}
    real = Target.__call__

    def interrupted(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Target, "__call__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        belief.update(Grasp(0, 0, 0.5), reading(0.012, 0.001))
    assert belief.to_dict() == before and torch.equal(belief.generator.get_state(), rng)
    monkeypatch.undo()
    belief.update(Grasp(0, 0, 0.5), reading(0.012, 0.001))  # and it still works
    assert len(belief.attempts) == 2


def test_symmetric_object_summaries_are_modulo_the_symmetry():
    class HalfTurn(LinearGaussianModels):
        symmetry = 2

    values = {"x": torch.zeros(4, dtype=D), "y": torch.zeros(4, dtype=D), "theta": torch.tensor([0.1, 0.1 + math.pi, 0.12, 0.12 - math.pi], dtype=D)}
    belief = ParticleBelief(gaussian_prior(), HalfTurn(), values, torch.full((4,), -math.log(4), dtype=D))
    assert wrap(belief.mean()[2].item() - 0.11, math.pi) == pytest.approx(0.0, abs=1e-9)
    assert belief.covariance()[2, 2].item() == pytest.approx(1e-4, rel=1e-6)  # not ~pi^2 / 4


def wrap(a, period):
    return (a + period / 2) % period - period / 2


def test_gibbs_sweep_draws_the_component_from_its_exact_conditional():
    # Particles pinned at x = 0.004 between two modes: the label's conditional is
    # p(k | x) ~ w_k N(x; m_k, s) (the readings do not depend on k).
    prior = mixture_prior(means=[(-0.01, 0.0, 0.0), (0.02, 0.0, 0.0)], weights=[0.3, 0.7], sigma_xy=0.01, kappa=20.0)
    n = 40000
    values = {"component": torch.zeros(n, dtype=torch.long), "x": torch.full((n,), 0.004, dtype=D), "y": torch.zeros(n, dtype=D),
              "theta": torch.zeros(n, dtype=D)}
    belief = ParticleBelief(prior, LinearGaussianModels(), values, torch.full((n,), -math.log(n), dtype=D), seed=15)
    belief.attempts = [(Grasp(0, 0, 0), reading(0.004, 0.0))]
    moved = GibbsSweep(gm.discrete_sites(prior)).move(belief.values, None, Target(prior, belief.likelihood, belief.attempts), belief.generator)[0]
    odds = [w * math.exp(-0.5 * ((0.004 - m) / 0.01) ** 2) for w, m in ((0.3, -0.01), (0.7, 0.02))]
    p1 = odds[1] / sum(odds)
    assert float(moved["component"].double().mean()) == pytest.approx(p1, abs=5 * math.sqrt(p1 * (1 - p1) / n))
    assert (moved["x"] == values["x"]).all()  # a Gibbs sweep on the label leaves the pose alone


class SharpModels(LinearGaussianModels):
    """The toy sensor with 0.3 mm noise: one reading's likelihood is 70 times narrower than a
    2 cm prior, and a few hundred prior particles hold about one particle's worth of it."""

    noise = 3e-4

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        pred = super().predict(r, grasp_type, heads, skip)
        pred.joint_scale = torch.full_like(pred.joint_scale, self.noise)
        return pred


def test_bridging_finds_a_sharp_likelihood_that_one_step_collapses_on():
    """Against the Kalman posterior (sd 0.3 mm): with bridging the update's powers bring the
    particles to the likelihood's peak; in one step they collapse onto the one or two particles
    the prior happened to put nearest and MH cannot spread them back out (1.8 and 3.4 times too
    wide for these seeds)."""
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=0.02, kappa=10.0)
    z = np.array([0.013, -0.007])
    mean, var = kalman(np.zeros(2), np.full(2, 0.02**2), [z], noise=SharpModels.noise)
    one_step_ratio = []
    for seed in (0, 1):
        for bridging in (True, False):
            belief = ParticleBelief.from_prior(prior, 300, seed=seed, models=SharpModels(), config=BeliefConfig(bridging=bridging))
            info = belief.update(Grasp(0.0, 0.0, 0.0), reading(*z))
            sd = torch.diagonal(belief.covariance())[:2].sqrt().numpy()
            if bridging:
                assert info.bridges > 1 and info.resampled
                assert np.abs(belief.mean()[:2].numpy() - mean).max() < 0.5 * math.sqrt(var[0])
                assert np.allclose(sd, np.sqrt(var), rtol=0.2)
            else:
                assert info.bridges == 1
                one_step_ratio.append(float(sd.max() / math.sqrt(var[0])))
    assert max(one_step_ratio) > 1.5  # the check can tell them apart


@pytest.mark.parametrize("config, bridged", [(None, False), (BeliefConfig(bridging=False), False), (BeliefConfig(bridging=True), True)])
def test_a_belief_bridges_as_its_config_says(config, bridged):
    """A likelihood 70 times narrower than the prior: bridged, the update takes several powers;
    the default config does not bridge, and ``bridging`` is True or False only."""
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=0.02, kappa=10.0)
    belief = ParticleBelief.from_prior(prior, 300, seed=0, models=SharpModels(), config=config)
    assert belief.config.bridging is bridged
    info = belief.update(Grasp(0.0, 0.0, 0.0), reading(*np.array([0.013, -0.007])))
    assert (info.bridges > 1) is bridged
    with pytest.raises(TypeError, match="bridging"):
        BeliefConfig(bridging=None)


def test_bridging_with_one_step_is_the_update_without_it_and_keeps_the_grid_posterior():
    """``max_bridges=1`` takes the whole likelihood in the one step through the bridging code:
    the same belief as without bridging, exactly. The bimodal mixture after three bridged
    readings matches the grid."""
    prior = mixture_prior(means=[(-0.02, 0.0, 0.0), (0.02, 0.0, 0.0)], sigma_xy=0.01, kappa=20.0)
    models = SharpModels()
    one = {b: ParticleBelief.from_prior(prior, 300, seed=3, models=models, config=BeliefConfig(bridging=b, max_bridges=1)) for b in (True, False)}
    infos = {b: belief.update(Grasp(0.0, 0.0, 0.0), reading(0.008, 0.0)) for b, belief in one.items()}
    assert infos[True].resampled and infos[True].bridges == 1 and infos[True].acceptance == infos[False].acceptance
    for name in ("x", "y", "theta", "component"):
        torch.testing.assert_close(one[True].values[name], one[False].values[name], rtol=0, atol=0)
    models = LinearGaussianModels()
    readings = [reading(0.008, 0.0), reading(0.006, 0.001), reading(0.007, -0.001)]
    attempts = [(Grasp(0.0, 0.0, 0.0), z) for z in readings]
    bridged = ParticleBelief.from_prior(prior, 2000, seed=11, models=models, config=BeliefConfig(bridging=True))
    steps = [bridged.update(g, z).bridges for g, z in attempts]
    assert max(steps) > 1
    grid, w = bimodal_grid(prior, models, attempts)
    assert abs(float(bridged.mean()[0]) - float(w @ grid["x"])) < 5e-4 and tv_x(bridged, grid, w) < 0.1
    assert 0 < float(bridged.values["component"].double().mean()) < 1


def test_bridge_increment_hits_the_conditional_ess():
    """The step's power: all that is left when the ESS allows it; otherwise the power whose
    conditional ESS is the target, also from uneven weights; the floor when any step is too much."""
    from probgrasp.inference.smc import bridge_increment as _bridge_increment, effective_sample_size

    g = torch.Generator().manual_seed(0)
    log_lik = -0.5 * (torch.randn(1000, generator=g, dtype=D) * 30) ** 2
    flat = torch.zeros(1000, dtype=D)
    assert _bridge_increment(flat, log_lik * 1e-6, 1.0, 500.0) == 1.0
    delta = _bridge_increment(flat, log_lik, 1.0, 500.0)
    assert 0 < delta < 1 and effective_sample_size(delta * log_lik) == pytest.approx(500.0, rel=1e-3)
    uneven = -0.5 * torch.linspace(-2, 2, 1000, dtype=D) ** 2
    delta = _bridge_increment(uneven, log_lik, 0.5, 500.0)
    w = torch.softmax(uneven, 0)
    v = torch.exp(delta * log_lik)
    assert 0 < delta < 0.5 and float(1000 * (w @ v) ** 2 / (w @ v**2)) == pytest.approx(500.0, rel=1e-3)
    ruled_out = torch.where(torch.arange(1000) < 990, -math.inf, 0.0).to(D)  # 10 particles left whatever the power
    assert _bridge_increment(flat, ruled_out, 0.8, 500.0) == pytest.approx(0.8 / 1000)


class SharpXModels(SharpModels):
    """The sharp toy sensor in x; its y reading says nothing (a 1 m spread)."""

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        pred = super().predict(r, grasp_type, heads, skip)
        pred.joint_scale[..., 1] = 1.0
        return pred


def test_bridging_in_physical_mode_targets_the_filtering_posterior():
    """After a move the bridged steps temper the new likelihood against the transition from each
    particle's ancestor. y is never observed, so its posterior is the transition's alone (the
    prior's spread plus the process noise): the static posterior, or a target that left the
    transition out, would keep the prior's."""
    sigma0, q = 0.01, 0.02
    prior = gaussian_prior(mean=(0.0, 0.0, 0.0), sigma_xy=sigma0, kappa=20.0)
    belief = ParticleBelief.from_prior(prior, 5000, seed=13, models=SharpXModels(), config=BeliefConfig(bridging=True))
    belief.update(Grasp(0.0, 0.0, 0.0), reading(0.01, 0.0))
    belief.propagate(torch.zeros(3, dtype=D), torch.tensor([q, q, 0.01], dtype=D))
    info = belief.update(Grasp(0.0, 0.0, 0.0), reading(-0.01, 0.004))
    mean_x, var_x = kalman(np.zeros(1), np.full(1, sigma0**2), [np.array([0.01])], noise=SharpModels.noise)
    mean_x, var_x = kalman(mean_x, var_x + q**2, [np.array([-0.01])], noise=SharpModels.noise)
    assert info.bridges > 1
    assert abs(float(belief.mean()[0]) - mean_x[0]) < 0.5 * math.sqrt(var_x[0])
    assert float(belief.covariance()[0, 0]) == pytest.approx(var_x[0], rel=0.25)
    assert abs(float(belief.mean()[1])) < 0.1 * math.sqrt(sigma0**2 + q**2)
    assert float(belief.covariance()[1, 1]) == pytest.approx(sigma0**2 + q**2, rel=0.15)  # static: sigma0^2, 5 times less


def test_the_mh_target_is_the_pyro_models_log_joint():
    """The moves' target, computed without a trace (a built-in prior's closed form, or a trace of
    any other prior, plus the likelihood's rows), is the Pyro model's log joint."""
    import pyro
    import pyro.distributions as dist

    def my_prior():
        pyro.sample("x", dist.Normal(0.0, 0.02))
        pyro.sample("y", dist.Uniform(-0.05, 0.05))
        pyro.sample("theta", dist.VonMises(0.3, 5.0))

    attempts = [(Grasp(0.005, 0.0, 0.3), reading(0.012, 0.004)), (Grasp(0.0, 0.01, 1.2), reading(-0.002, 0.003))]
    for prior in (gaussian_prior(mean=(0.0, 0.01, 0.3), sigma_xy=0.015, kappa=10.0), mixture_prior(means=[(-0.01, 0.0, 0.0), (0.01, 0.0, 1.0)]),
                  my_prior):
        belief = ParticleBelief.from_prior(prior, 50, seed=16, models=LinearGaussianModels())
        for shown in (attempts[:1], attempts):
            torch.testing.assert_close(Target(prior, belief.likelihood, shown)(belief.values), gm.log_joint(prior, belief.likelihood, shown, belief.values))


def test_a_belief_takes_models_or_their_likelihood():
    models = LinearGaussianModels()
    likelihood = GraspLikelihood(models)
    from_models = ParticleBelief.from_prior(gaussian_prior(), 10, seed=17, models=models)
    from_likelihood = ParticleBelief.from_prior(gaussian_prior(), 10, seed=17, models=likelihood)
    assert isinstance(from_models.likelihood, GraspLikelihood) and from_models.likelihood.models is models and from_models.models is models
    assert from_likelihood.likelihood is likelihood and from_likelihood.models is models
    z = reading(0.003, -0.002)
    from_models.update(Grasp(0, 0, 0), z)
    from_likelihood.update(Grasp(0, 0, 0), z)
    assert torch.equal(from_models.log_weights, from_likelihood.log_weights) and torch.equal(from_models.poses, from_likelihood.poses)


def test_posterior_cdf_reads_the_weighted_cdf_at_the_truth():
    from probgrasp.inference.summaries import posterior_cdf

    values = {"x": torch.tensor([0.0, 0.01, 0.02, 0.03], dtype=D), "y": torch.tensor([0.0, -0.01, 0.01, 0.02], dtype=D),
              "theta": torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=D)}
    log_w = torch.log(torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=D))
    belief = ParticleBelief(gaussian_prior(), LinearGaussianModels(), values, log_w)
    cdf = posterior_cdf(belief, (0.015, 0.01, 0.25))
    assert cdf["x"] == pytest.approx(0.3) and cdf["theta"] == pytest.approx(0.3)
    assert cdf["y"] == pytest.approx(0.1 + 0.2 + 0.5 * 0.3)  # a tie counts half
    # Along a grasp approaching along psi = pi/2: x is the world y, y is minus the world x.
    along = posterior_cdf(belief, (0.015, 0.005, 0.25), psi=math.pi / 2)
    assert set(along) == {"x", "y"} and along["x"] == pytest.approx(0.3) and along["y"] == pytest.approx(0.7)

    class HalfTurn(LinearGaussianModels):
        symmetry = 2

    class Round(LinearGaussianModels):
        symmetry = 0

    turned = ParticleBelief(gaussian_prior(), HalfTurn(), values, log_w)
    assert posterior_cdf(turned, (0.015, 0.01, 0.25 + math.pi))["theta"] == pytest.approx(0.3)  # the same heading of a box
    assert set(posterior_cdf(ParticleBelief(gaussian_prior(), Round(), values, log_w), (0.015, 0.01, 0.25))) == {"x", "y"}  # no heading
