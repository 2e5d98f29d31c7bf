"""The sensor constants fitted beside the GPs: the residual coupling of the continuous readings
(``SensorParams.chain``: the density is the chain factorisation of a multivariate normal, the
sampler draws from it, readings out of their continuous regime drop out, ``reading_coupling``
recovers it from data), the noise shape (``noise_shape``) and the likelihood's learning rate
(``probgrasp.gp.tempering``, and how updates apply it)."""

import math

import torch

from probgrasp.gp.models import noise_shape, reading_coupling
from probgrasp.gp.tempering import sandwich_temperature, score_and_curvature
from probgrasp.gp.prediction import CHAIN_SIZE, Prediction, Readings, SensorParams
from probgrasp.sensing import finger_log_probs, learning_rate, log_prob, sample, standard_noise

D = torch.float64
BIG_DF = 1e7  # Student-t with these degrees of freedom is a normal to ~1e-7


def random_corr(seed: int, exclude=()) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(CHAIN_SIZE, CHAIN_SIZE, generator=g, dtype=D)
    cov = a @ a.T + 2.0 * torch.eye(CHAIN_SIZE, dtype=D)
    d = cov.diagonal().sqrt()
    corr = cov / (d[:, None] * d[None, :])
    for i in exclude:
        corr[i, :] = corr[:, i] = 0.0
        corr[i, i] = 1.0
    return corr


def chain_of(corr: torch.Tensor) -> torch.Tensor:
    chain = torch.zeros_like(corr)
    for i in range(1, CHAIN_SIZE):
        chain[i, :i] = torch.linalg.solve(corr[:i, :i], corr[:i, i])
    return chain


def params_with(corr: torch.Tensor) -> SensorParams:
    return SensorParams(joint_df=torch.full((6,), BIG_DF, dtype=D), joint_rho=torch.zeros(3, dtype=D), approach_beta=torch.zeros(3, dtype=D),
                        closed_mean=torch.tensor([2.35, 0.81] * 3, dtype=D), closed_scale=torch.full((6,), 0.01, dtype=D), tied=False,
                        tie_scale=torch.full((2,), 0.002, dtype=D), approach_df=torch.tensor(BIG_DF, dtype=D),
                        free_mean=torch.tensor(1.0, dtype=D), free_scale=torch.tensor(1e-3, dtype=D), chain=chain_of(corr), chain_corr=corr)


def prediction(params: SensorParams, batch=(), closed_prob=1e-9) -> Prediction:
    ones = lambda *tail: torch.ones(batch + tail, dtype=D)  # noqa: E731
    return Prediction(params, closed_prob=closed_prob * ones(3), joint_mean=torch.tensor([0.5, 0.3, 0.6, 0.2, 0.4, 0.35], dtype=D) * ones(6),
                      joint_scale=torch.tensor([0.05, 0.04, 0.06, 0.03, 0.05, 0.045], dtype=D) * ones(6), pad_prob=0.5 * ones(7),
                      approach_free_prob=1e-9 * ones(), approach_mean=0.02 * ones(), approach_scale=0.004 * ones(), stable_prob=0.5 * ones())


def readings_at(pred: Prediction, e: torch.Tensor) -> Readings:
    """Readings whose standardised residuals (chain order) are ``e (n, 7)``."""
    n = len(e)
    return Readings(pred.joint_mean + pred.joint_scale * e[:, 1:], torch.zeros(n, 7, dtype=D),
                    pred.approach_mean + pred.approach_scale * e[:, 0], torch.zeros(n, dtype=D))


def test_chain_density_is_the_multivariate_normal_of_its_correlations():
    corr = random_corr(0)
    pred = prediction(params_with(corr))
    e = torch.distributions.MultivariateNormal(torch.zeros(CHAIN_SIZE, dtype=D), corr).sample((2000,))
    e = e[(e.abs() < 3).all(1)][:200]  # the coupling clips residuals at 3
    got = log_prob(pred, readings_at(pred, e), include_stable=False)
    scales = torch.cat([pred.approach_scale[None], pred.joint_scale])
    expected = (torch.distributions.MultivariateNormal(torch.zeros(CHAIN_SIZE, dtype=D), corr).log_prob(e)
                - torch.log(scales).sum() + 7 * math.log(0.5))
    assert torch.allclose(got, expected, atol=1e-4), (got - expected).abs().max()


def test_sampler_draws_the_coupled_residuals():
    corr = random_corr(1)
    pred = prediction(params_with(corr), batch=(40_000,))
    readings = sample(pred, standard_noise((40_000,), pred.params, torch.Generator().manual_seed(0)))
    e = torch.cat([((readings.approach - pred.approach_mean) / pred.approach_scale)[:, None],
                   (readings.joint_angles - pred.joint_mean) / pred.joint_scale], dim=1)
    assert (torch.corrcoef(e.T) - corr).abs().max() < 0.03


def test_a_closed_finger_drops_out_of_the_others_conditionals():
    corr = random_corr(2)
    params = params_with(corr)
    pred = prediction(params)
    e = torch.tensor([[0.0, 0.0, 0.0, 0.4, -0.2, 0.7, -0.5]], dtype=D)
    readings = readings_at(pred, e)
    at_limit = readings.joint_angles.clone()
    at_limit[:, 0:2] = params.closed_mean[0:2]  # finger 1 closed to its limit
    lp = finger_log_probs(pred, at_limit, readings.pads)  # approach not stopped by the object: absent too
    moved = at_limit.clone()
    moved[:, 0] += 0.005
    assert torch.allclose(finger_log_probs(pred, moved, readings.pads)[:, 1:], lp[:, 1:])  # its value no longer matters
    # Finger 3 by hand: its proximal given finger 2's joints, its distal given those and its proximal.
    chain = params.chain
    sd = lambda b: math.sqrt(1 - 2 * float(b @ corr[:, i]) + float(b @ corr @ b))  # noqa: E731
    total = 2 * math.log(0.5)  # its two pads
    for i in (5, 6):
        b = chain[i].clone()
        b[[0, 1, 2]] = 0.0  # the approach and finger 1 are absent
        s = float(pred.joint_scale[i - 1])
        mean = float(pred.joint_mean[i - 1]) + s * float(b @ e[0])
        total += torch.distributions.Normal(mean, s * sd(b)).log_prob(at_limit[0, i - 1]).item()
    assert abs(float(lp[0, 2]) - total) < 1e-4


def test_reading_coupling_recovers_correlations_and_regressions():
    corr = random_corr(3, exclude=(3, 4))
    g = torch.Generator().manual_seed(4)
    e = torch.randn(30_000, CHAIN_SIZE, generator=g, dtype=D) @ torch.linalg.cholesky(corr).T
    present = torch.rand(30_000, CHAIN_SIZE, generator=g, dtype=D) > 0.3
    chain, fitted = reading_coupling(e, present, exclude=(3, 4))
    keep = e.abs().lt(3).all(1)  # clipping at 3 barely moves unit-variance correlations
    assert keep.float().mean() > 0.9
    assert (fitted - corr).abs().max() < 0.04
    assert (chain[:, [3, 4]] == 0).all() and (chain[[3, 4]] == 0).all()
    assert (chain.triu() == 0).all()
    i, before = 6, [0, 1, 2, 5]
    assert torch.allclose(chain[i, before], torch.linalg.solve(fitted[before][:, before], fitted[before, i]))


def test_without_a_chain_the_coupling_is_rho_and_beta():
    p = params_with(random_corr(5))
    old = SensorParams(**{**p.__dict__, "chain": None, "chain_corr": None, "joint_rho": torch.tensor([0.5, -0.3, 0.1], dtype=D),
                          "approach_beta": torch.tensor([0.4, 0.0, -0.2], dtype=D)})
    chain, corr = old.coupling()
    assert chain[2, 1] == 0.5 and chain[4, 3] == -0.3 and chain[1, 0] == 0.4 and chain[5, 0] == -0.2
    assert chain.count_nonzero() == 5 and torch.allclose(corr, corr.T) and (corr.diagonal() == 1).all()


def test_noise_shape_recovers_scale_and_tails():
    z = torch.distributions.StudentT(4.0, 0.0, 0.4).sample((20_000,))
    k, df = noise_shape(z)
    assert abs(k - 0.4) < 0.03 and 3.0 < df < 5.5


def test_finite_differences_of_a_quadratic_are_exact():
    A = torch.tensor([[2.0, 0.3, -0.1], [0.3, 1.0, 0.2], [-0.1, 0.2, 0.5]], dtype=D)
    b = torch.tensor([0.5, -1.0, 2.0], dtype=D)
    r = torch.randn(5, 3, dtype=D)
    grad, hess = score_and_curvature(lambda x: -0.5 * ((x @ A) * x).sum(-1) + x @ b, r, (0, 1, 2))
    assert torch.allclose(grad, b - r @ A, atol=1e-6)
    assert torch.allclose(hess, -A.expand(5, 3, 3), atol=1e-4)


def test_learning_rate_of_readings_that_err_together():
    """K readings z_k = r + u + e_k with a shared error u ~ N(0, tau^2), scored as independent
    N(r, 1): the score's variance is K^2 tau^2 + K against a curvature of K, so w = 1 / (K tau^2 + 1)."""
    K, tau, n = 4, 0.5, 40_000
    g = torch.Generator().manual_seed(0)
    u = tau * torch.randn(n, 1, generator=g, dtype=D)
    z = u + torch.randn(n, K, generator=g, dtype=D)  # at r = 0
    grad, hess = score_and_curvature(lambda x: -0.5 * ((z - x[..., :1]) ** 2).sum(-1), torch.zeros(n, 3, dtype=D), (0,))
    w = sandwich_temperature(grad, hess)
    assert abs(w["unclamped"] - 1 / (K * tau**2 + 1)) < 0.02
    independent = score_and_curvature(lambda x: -0.5 * ((z - u - x[..., :1]) ** 2).sum(-1), torch.zeros(n, 3, dtype=D), (0,))
    assert abs(sandwich_temperature(*independent)["temperature"] - 1.0) < 0.03  # a correct model: w = 1


def test_updates_use_the_learning_rate():
    from dataclasses import replace

    from probgrasp.model import log_likelihood
    from probgrasp.pose import Grasp

    class Models:
        grasp_types = ("side",)

        def __init__(self, temperature):
            self.params = replace(params_with(random_corr(6)), temperature=None if temperature is None else torch.tensor(temperature, dtype=D))

        def predict(self, r, grasp_type, heads=None):
            pred = prediction(self.params, batch=r.shape[:-1])
            pred.joint_mean = pred.joint_mean + r[..., :1]  # the likelihood varies with the pose
            return pred

    readings = readings_at(prediction(params_with(random_corr(6))), torch.full((1, CHAIN_SIZE), 0.3, dtype=D))
    readings = readings.map(lambda t: t[0])
    poses = torch.randn(7, 3, dtype=D) * 0.02
    plain = log_likelihood(Models(None), Grasp(0.0, 0.0, 0.0), readings, poses)
    tempered = log_likelihood(Models(0.4), Grasp(0.0, 0.0, 0.0), readings, poses)
    assert torch.allclose(tempered, 0.4 * plain)
    assert learning_rate(Models(None).params) == 1.0


def test_sandwich_by_site_is_one_for_readings_the_model_itself_draws():
    """Readings drawn from the shipped box side model at its held-out relative poses: every
    site's ``J / H`` is about 1 on every axis where it carries information and the approach's score is uncorrelated with the
    fingers' (the chain factorisation's scores are martingale differences). On the simulator's
    readings at the same poses the ratio in y is about 2 in the approach stop and in the
    fingers, and 3 in all together (``experiments.sandwich_sites``)."""
    from experiments.sandwich_sites import held_out
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.models import features
    from probgrasp.gp.tempering import sandwich_by_site

    models = load_models("box")
    side = models.types["side"]
    data = held_out(models, "side", 0)

    class Drawn:  # the held-out poses with readings from the model
        relative = torch.as_tensor(data.relative, dtype=D)[:240].repeat(4, 1)  # four draws at each pose

        def __len__(self):
            return len(self.relative)

        def readings(self):
            pred = side.predict_with_model(features(self.relative, side.symmetry))
            return sample(pred, standard_noise((len(self.relative),), pred.params, torch.Generator().manual_seed(0)))

    report = sandwich_by_site(side, Drawn())
    for site, ratios in report["ratio"].items():
        low, high = (0.6, 1.6) if site == "stable" else (0.75, 1.25)  # the shake outcome says little: a noisy ratio
        # along an axis where a site holds under 1% of the information its ratio is noise (heavy-tailed scores)
        shares = report["information_share"][site]
        assert all(low < v < high for v, share in zip(ratios, shares) if share >= 0.01), (site, ratios, shares)
    assert all(share >= 0.01 for site in ("approach", "fingers") for share in report["information_share"][site])  # these are all checked
    assert all(abs(c) < 0.1 for c in report["approach_fingers_score_correlation"])
