"""The Pyro model: the prior's sites, the attempts' sites and the densities traced from it,
against hand-computed sums (the likelihood object itself is tested in test_likelihood.py)."""

import math

import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from scipy.special import i0

from probgrasp.gp.prediction import Readings
from probgrasp.likelihood import GraspLikelihood, grasp_type
from probgrasp.model import check_prior, grasp_model, log_joint, log_prior, readings_vector, sample_prior, traced_log_likelihood
from probgrasp.pose import Grasp
from probgrasp.priors import gaussian_prior, large_uncertainty, mixture_prior, very_large_uncertainty

from test_likelihood import ATTEMPTS, SHARED, FakeModels

D = torch.float64
PRIOR = gaussian_prior(mean=(0.0, 0.01, 3.0), sigma_xy=0.02, kappa=5.0)
POSES = [(0.01, -0.02, 2.5), (-0.005, 0.03, -3.0)]


def values_of(poses):
    t = torch.tensor(poses, dtype=D)
    return {"x": t[:, 0], "y": t[:, 1], "theta": t[:, 2]}


def normal_lp(v, m, s):
    return -0.5 * ((v - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)


def vonmises_lp(v, m, k):
    return k * math.cos(v - m) - math.log(2 * math.pi * i0(k))


def test_grasp_type():
    assert grasp_type(Grasp(0, 0, 0)) == "side"
    assert grasp_type(Grasp(0, 0, 0, approach="top", spread=0.5)) == "top@0.50"


def test_log_joint_is_the_prior_plus_the_likelihood():
    lik = GraspLikelihood(FakeModels(), SHARED)
    got = log_joint(PRIOR, lik, ATTEMPTS, values_of(POSES))
    prior = [normal_lp(p[0], 0.0, 0.02) + normal_lp(p[1], 0.01, 0.02) + vonmises_lp(p[2], 3.0, 5.0) for p in POSES]
    assert log_prior(PRIOR, values_of(POSES)).tolist() == pytest.approx(prior, rel=1e-10, abs=1e-8)  # pyro's VonMises normaliser: ~3e-9
    assert torch.allclose(got, log_prior(PRIOR, values_of(POSES)) + lik.log_likelihood(ATTEMPTS, torch.tensor(POSES, dtype=D)))
    # The attempts' sites alone, traced, are the likelihood object's (the belief's moves call it directly).
    assert torch.allclose(traced_log_likelihood(lik, ATTEMPTS, torch.tensor(POSES, dtype=D)), lik.log_likelihood(ATTEMPTS, torch.tensor(POSES, dtype=D)))


def test_the_built_in_priors_closed_form_is_their_traced_density():
    v = sample_prior(large_uncertainty(), 7, seed=1)
    for prior in (PRIOR, large_uncertainty(), very_large_uncertainty()):
        assert torch.allclose(prior.log_prob(v), log_prior(prior, v), atol=1e-7)


def test_unobserved_attempts_add_nothing_and_are_sampled_given_the_observed_ones():
    lik = GraspLikelihood(FakeModels(), SHARED)
    v = values_of(POSES)
    with_none = log_joint(PRIOR, lik, ATTEMPTS[:2] + [(Grasp(0, 0, 0), None)], v)
    assert torch.allclose(with_none, log_joint(PRIOR, lik, ATTEMPTS[:2], v))
    tr = poutine.trace(grasp_model).get_trace(PRIOR, lik, ATTEMPTS[:1] + [(Grasp(0, 0, 0.1), None)], 5)
    z = tr.nodes["z_1"]["value"]
    assert z.shape == (5, 14) and ((z[:, 6:13] == 0) | (z[:, 6:13] == 1)).all()
    assert tr.nodes["s_1"]["value"].shape == (5,)
    ret = tr.nodes["_RETURN"]["value"]
    assert ret.shape == (5, 3) and (ret[:, 2] > -math.pi).all() and (ret[:, 2] <= math.pi).all()
    with pytest.raises(ValueError, match="observed attempts come first"):
        log_joint(PRIOR, lik, [(Grasp(0, 0, 0), None), ATTEMPTS[0]], v)


def test_the_readings_site_holds_joints_pads_and_the_approach():
    g, z = ATTEMPTS[0]
    vec = readings_vector(z)
    assert vec.shape == (14,) and torch.equal(vec[:6], z.joint_angles) and torch.equal(vec[6:13], z.pads) and vec[13] == z.approach


def test_bad_inputs_raise():
    lik = GraspLikelihood(FakeModels())
    with pytest.raises(ValueError, match="NaN"):
        Readings([0.1, float("nan"), 0, 0, 0, 0], [0] * 7, 0.0, 1.0)
    with pytest.raises(ValueError, match="joint_angles"):
        Readings([0.1] * 5, [0] * 7, 0.0, 1.0)
    with pytest.raises(ValueError, match="0 or 1"):
        Readings([0.1] * 6, [0.5] * 7, 0.0, 1.0)
    poses = torch.tensor(POSES, dtype=D)
    for bad in (poses[:, :2], poses[0], poses[None]):
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            traced_log_likelihood(lik, ATTEMPTS[:1], bad)
    with pytest.raises(ValueError, match="'component'"):  # mixture values without the discrete site
        log_joint(mixture_prior([(0, 0, 0), (0.1, 0, 1)]), lik, ATTEMPTS, values_of(POSES))
    with pytest.raises(ValueError, match="'bogus'"):
        log_prior(PRIOR, {**values_of(POSES), "bogus": torch.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        log_prior(PRIOR, {"x": torch.zeros(2), "y": torch.zeros(3), "theta": torch.zeros(2)})
    with pytest.raises(ValueError, match="one attempt"):  # batched readings are not one attempt's
        log_joint(PRIOR, lik, [(Grasp(0, 0, 0), ATTEMPTS[0][1].map(lambda t: t[None]))], values_of(POSES))


def test_check_prior_errors():
    def no_theta():
        pyro.sample("x", dist.Normal(0.0, 1.0))
        pyro.sample("y", dist.Normal(0.0, 1.0))

    def only_x():
        pyro.sample("x", dist.Normal(0.0, 1.0))

    with pytest.raises(ValueError, match="no pyro.sample site\\(s\\) 'theta'"):
        check_prior(no_theta)
    with pytest.raises(ValueError, match="'y', 'theta'"):
        check_prior(only_x)
    with pytest.raises(TypeError):
        check_prior("small")

    def own_plate():  # opens its own plate, so its sites are (3, 2) instead of the plate's (2,)
        with pyro.plate("mine", 3, dim=-2):
            for n in ("x", "y", "theta"):
                pyro.sample(n, dist.Normal(0.0, 1.0))

    def batched_params():  # a batch of 5 that cannot broadcast against the particles plate
        for n in ("x", "y", "theta"):
            pyro.sample(n, dist.Normal(torch.zeros(5), 1.0))

    def vector_x():  # x as a 2-vector event
        pyro.sample("x", dist.Normal(torch.zeros(2), 1.0).to_event(1))
        pyro.sample("y", dist.Normal(0.0, 1.0))
        pyro.sample("theta", dist.Normal(0.0, 1.0))

    def reserved():
        for n in ("x", "y", "theta", "z_0"):
            pyro.sample(n, dist.Normal(0.0, 1.0))

    for bad in (own_plate, batched_params, vector_x):
        with pytest.raises(ValueError, match="particles"):
            check_prior(bad)
    with pytest.raises(ValueError, match="reserved"):
        check_prior(reserved)


def test_custom_prior_with_extra_continuous_site():
    def hierarchical():
        scale = pyro.sample("scale", dist.LogNormal(math.log(0.01), 0.5))
        pyro.sample("x", dist.Normal(0.0, scale))
        pyro.sample("y", dist.Normal(0.0, scale))
        pyro.sample("theta", dist.VonMises(0.0, 10.0))

    assert check_prior(hierarchical) == ("scale", "x", "y", "theta")
    v = sample_prior(hierarchical, 50, seed=3)
    assert set(v) == {"scale", "x", "y", "theta"} and v["scale"].shape == (50,) and (v["scale"] > 0).all()
    vals = {**values_of(POSES), "scale": torch.tensor([0.015, 0.008], dtype=D)}
    lik = GraspLikelihood(FakeModels())
    got = log_joint(hierarchical, lik, ATTEMPTS, vals)
    rows = lik.log_likelihood(ATTEMPTS, torch.tensor(POSES, dtype=D))
    for i, pose in enumerate(POSES):
        sc = vals["scale"][i].item()
        lp = normal_lp(math.log(sc), math.log(0.01), 0.5) - math.log(sc)  # LogNormal density
        lp += normal_lp(pose[0], 0.0, sc) + normal_lp(pose[1], 0.0, sc) + vonmises_lp(pose[2], 0.0, 10.0)
        assert got[i].item() == pytest.approx(lp + rows[i].item(), rel=1e-6)  # VonMises(0., 10.) has float32 parameters
