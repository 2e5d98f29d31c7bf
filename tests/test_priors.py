import math

import pyro
import pyro.distributions as dist
import pytest
import torch
from scipy.special import i0e, i1e

from probgrasp.model import check_prior, log_prior, sample_prior
from probgrasp.priors import (
    LARGE_KAPPA,
    LARGE_SIGMA_XY,
    SMALL_KAPPA,
    VERY_LARGE_SIGMA_XY,
    SMALL_SIGMA_XY,
    gaussian_prior,
    get_prior,
    large_uncertainty,
    mixture_prior,
    small_uncertainty,
    uniform_prior,
    very_large_uncertainty,
)
from probgrasp.gp.dataset import POSITION_RANGE

N = 10_000


def circular_stats(theta):
    c, s = torch.cos(theta).mean(), torch.sin(theta).mean()
    return math.atan2(s, c), math.hypot(c, s)


def assert_wrapped(theta):
    assert (theta > -math.pi).all() and (theta <= math.pi).all()


def angle_diff(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


@pytest.mark.parametrize(
    "prior, mean, sigma, kappa",
    [
        (small_uncertainty((0.1, -0.2, 3.1)), (0.1, -0.2, 3.1), SMALL_SIGMA_XY, SMALL_KAPPA),  # theta near the seam
        (large_uncertainty((0.0, 0.05, -1.0)), (0.0, 0.05, -1.0), LARGE_SIGMA_XY, LARGE_KAPPA),
        (gaussian_prior((0.3, 0.0, 0.5), sigma_xy=0.05, kappa=1.0), (0.3, 0.0, 0.5), 0.05, 1.0),
    ],
)
def test_gaussian_priors_match_declared_moments(prior, mean, sigma, kappa):
    v = sample_prior(prior, N, seed=0)
    assert set(v) == {"x", "y", "theta"} and all(t.shape == (N,) and t.dtype == torch.float64 for t in v.values())
    for k, m in zip(("x", "y"), mean):
        assert abs(v[k].mean().item() - m) < 4 * sigma / math.sqrt(N)
        assert v[k].std().item() == pytest.approx(sigma, rel=0.03)
    assert_wrapped(v["theta"])
    circ_mean, resultant = circular_stats(v["theta"])
    expected_r = i1e(kappa) / i0e(kappa)  # mean resultant length of VonMises(kappa)
    assert angle_diff(circ_mean, mean[2]) < 0.03
    assert resultant == pytest.approx(expected_r, abs=0.01)


def test_documented_levels():
    assert (SMALL_SIGMA_XY, SMALL_KAPPA, LARGE_SIGMA_XY, LARGE_KAPPA) == (0.01, 100.0, 0.025, 4.0)
    assert 1 / math.sqrt(SMALL_KAPPA) == pytest.approx(0.1)
    assert math.sqrt(-2 * math.log(i1e(LARGE_KAPPA) / i0e(LARGE_KAPPA))) == pytest.approx(0.5, abs=0.05)  # circular std
    assert "small_uncertainty" in repr(small_uncertainty()) and "kappa=100" in repr(small_uncertainty())
    assert repr(gaussian_prior((1, 2, 0))).startswith("gaussian_prior(mean=(1, 2, 0)")


def test_seams_wrap_and_large_uncertainty_sees_both_sides():
    v = sample_prior(large_uncertainty((0, 0, math.pi)), N, seed=1)
    assert_wrapped(v["theta"])
    assert (v["theta"] > 3.0).any() and (v["theta"] < -3.0).any()


def test_uniform_prior_bounds_and_moments():
    low, high = (-0.05, 0.0, -math.pi), (0.05, 0.02, math.pi / 2)
    prior = uniform_prior(low, high)
    v = sample_prior(prior, N, seed=2)
    for i, k in enumerate(("x", "y", "theta")):
        assert (v[k] >= low[i]).all() and (v[k] <= high[i]).all()
        width = high[i] - low[i]
        assert abs(v[k].mean().item() - (low[i] + high[i]) / 2) < 4 * width / math.sqrt(12 * N)
        assert v[k].std().item() == pytest.approx(width / math.sqrt(12), rel=0.03)
    assert_wrapped(v["theta"])
    # density inside the box, -inf outside (no exception: MCMC proposals may step out)
    lp = log_prior(prior, {"x": torch.tensor([0.0, 0.06]), "y": torch.tensor([0.01, 0.01]), "theta": torch.tensor([0.0, 0.0])})
    vol = math.prod(h - l for l, h in zip(low, high))
    assert lp[0].item() == pytest.approx(-math.log(vol)) and lp[1].item() == -math.inf
    with pytest.raises(ValueError, match="low < high"):
        uniform_prior((0, 0, 0), (1, -1, 1))
    with pytest.raises(ValueError, match="theta"):
        uniform_prior((0, 0, -4), (1, 1, 0))


def test_mixture_prior_components_and_modes():
    means = [(0.0, 0.0, 0.0), (0.1, -0.05, math.pi), (-0.1, 0.05, -math.pi / 2)]
    weights = [0.5, 0.3, 0.2]
    prior = mixture_prior(means, weights, sigma_xy=0.005, kappa=50.0)
    assert check_prior(prior) == ("component", "x", "y", "theta")
    v = sample_prior(prior, N, seed=3)
    k = v["component"]
    assert k.shape == (N,)
    assert_wrapped(v["theta"])
    for c, (m, w) in enumerate(zip(means, weights)):
        sel = k == c
        assert sel.float().mean().item() == pytest.approx(w, abs=4 * math.sqrt(w * (1 - w) / N))
        assert v["x"][sel].mean().item() == pytest.approx(m[0], abs=1e-3)
        assert v["y"][sel].mean().item() == pytest.approx(m[1], abs=1e-3)
        assert v["x"][sel].std().item() == pytest.approx(0.005, rel=0.08)
        assert angle_diff(circular_stats(v["theta"][sel])[0], m[2]) < 0.02
    # equal weights by default; log_prior of the joint (component, pose)
    assert mixture_prior(means).weights.tolist() == pytest.approx([1 / 3] * 3)
    one = {name: t[:1] for name, t in v.items()}
    c = int(one["component"])
    m = means[c]
    hand = math.log(weights[c])
    for val, mu in ((one["x"], m[0]), (one["y"], m[1])):
        hand += -0.5 * ((val.item() - mu) / 0.005) ** 2 - math.log(0.005 * math.sqrt(2 * math.pi))
    hand += 50.0 * math.cos(one["theta"].item() - m[2]) - math.log(2 * math.pi) - (50.0 + math.log(i0e(50.0)))
    assert log_prior(prior, one).item() == pytest.approx(hand, abs=1e-6)  # torch approximates log I0
    with pytest.raises(ValueError, match="weights"):
        mixture_prior(means, [1.0, 2.0])


def test_same_seed_same_samples_and_global_rng_untouched():
    prior = mixture_prior([(0, 0, 0), (0.1, 0, 1.0)])
    state = torch.get_rng_state()
    a, b = sample_prior(prior, 100, seed=7), sample_prior(prior, 100, seed=7)
    assert torch.equal(torch.get_rng_state(), state)
    assert all(torch.equal(a[k], b[k]) for k in a)
    c = sample_prior(prior, 100, seed=8)
    assert not torch.equal(a["x"], c["x"])
    torch.manual_seed(5)
    d = sample_prior(prior, 100)
    torch.manual_seed(5)
    assert torch.equal(d["x"], sample_prior(prior, 100)["x"])


def test_custom_priors():
    def ring():  # object somewhere on a ring of radius 0.1 with an extra angle site
        phi = pyro.sample("phi", dist.Uniform(-math.pi, math.pi))
        pyro.sample("x", dist.Normal(0.1 * torch.cos(phi), 0.001))
        pyro.sample("y", dist.Normal(0.1 * torch.sin(phi), 0.001))
        pyro.sample("theta", dist.VonMises(phi, 20.0))

    assert check_prior(ring) == ("phi", "x", "y", "theta")
    v = sample_prior(ring, N, seed=0)
    radius = torch.hypot(v["x"], v["y"])
    assert radius.mean().item() == pytest.approx(0.1, abs=2e-4)
    assert_wrapped(v["theta"])
    offset = circular_stats(v["theta"] - v["phi"])
    assert abs(offset[0]) < 0.02 and offset[1] == pytest.approx(i1e(20.0) / i0e(20.0), abs=0.01)

    def plain():
        pyro.sample("x", dist.Uniform(0.0, 1.0))
        pyro.sample("y", dist.Uniform(0.0, 1.0))
        pyro.sample("theta", dist.Uniform(-1.0, 1.0))

    v = sample_prior(plain, 1000, seed=0)
    assert set(v) == {"x", "y", "theta"} and log_prior(plain, v).tolist() == pytest.approx([-math.log(2)] * 1000)


def test_raw_theta_comes_back_wrapped():
    def past_the_seam():  # raw theta in [3, 4): the model and sample_prior wrap it
        pyro.sample("x", dist.Normal(0.0, 0.01))
        pyro.sample("y", dist.Normal(0.0, 0.01))
        pyro.sample("theta", dist.Uniform(3.0, 4.0))

    th = sample_prior(past_the_seam, 1000, seed=0)["theta"]
    assert_wrapped(th)
    assert ((th >= 3.0) | (th < 4.0 - 2 * math.pi + 1e-6)).all() and (th < 0).float().mean().item() == pytest.approx(0.86, abs=0.05)


def test_get_prior():
    assert repr(get_prior("small", (0.1, 0, 0))) == repr(small_uncertainty((0.1, 0, 0)))
    assert float(get_prior("large").kappa) == LARGE_KAPPA
    assert repr(get_prior("very_large")) == repr(very_large_uncertainty())
    with pytest.raises(ValueError, match="small, large, very_large"):
        get_prior("huge")


def test_very_large_uncertainty_any_heading_within_the_models_range():
    prior = very_large_uncertainty((0.01, 0.0, 0.0))
    v = sample_prior(prior, N, seed=3)
    for k, m in (("x", 0.01), ("y", 0.0)):
        assert abs(v[k].mean().item() - m) < 4 * VERY_LARGE_SIGMA_XY / math.sqrt(N)
        assert v[k].std().item() == pytest.approx(VERY_LARGE_SIGMA_XY, rel=0.03)
    assert 3 * VERY_LARGE_SIGMA_XY <= POSITION_RANGE  # the GPs' training range covers 3 std
    assert_wrapped(v["theta"])
    _, resultant = circular_stats(v["theta"])
    assert resultant < 4 / math.sqrt(N)  # uniform heading: no preferred direction
    counts = torch.histc(v["theta"], bins=8, min=-math.pi, max=math.pi)
    assert (counts / N - 1 / 8).abs().max() < 0.02
    # The density is 1/(2 pi) at every angle, periodic: an MCMC move across +-pi is not rejected.
    values = {"x": torch.zeros(3, dtype=torch.float64), "y": torch.zeros(3, dtype=torch.float64),
              "theta": torch.tensor([0.0, math.pi + 0.1, -7.0], dtype=torch.float64)}
    lp = log_prior(prior, values)
    assert torch.isfinite(lp).all() and torch.allclose(lp, lp[0].expand(3))
    normal = torch.distributions.Normal(torch.tensor(0.0, dtype=torch.float64), VERY_LARGE_SIGMA_XY)
    expected = normal.log_prob(torch.tensor(-0.01, dtype=torch.float64)) + normal.log_prob(torch.tensor(0.0, dtype=torch.float64)) - math.log(2 * math.pi)
    assert lp[0].item() == pytest.approx(expected.item(), abs=1e-9)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="sigma_xy"):
        gaussian_prior(sigma_xy=0.0)
    with pytest.raises(ValueError, match="mean"):
        gaussian_prior(mean=(0, 0))
    with pytest.raises(ValueError, match="num_particles"):
        sample_prior(small_uncertainty(), 0)
    # Below 1e-12 a heading is uniform (kappa = 0 says so); at a subnormal one torch's sampler never returns.
    with pytest.raises(ValueError, match=r"kappa must be 0 or at least 1e-12, got 1e-310"):
        gaussian_prior(kappa=1e-310)
    with pytest.raises(ValueError, match=r"kappa must be at least 1e-12, got 1e-13"):
        mixture_prior([(0, 0, 0), (0.01, 0, 0)], kappa=1e-13)
