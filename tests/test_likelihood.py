"""The likelihood object against exact computations at small size: the warped marginal, the
masked Gaussian's sequential terms, the joint over attempts against a brute-force joint Gaussian,
the planners' conditional against the belief's increment, the sampler's moments, the Pyro trace."""

import math
from types import SimpleNamespace

import pytest
import torch

from probgrasp.gp import warping
from probgrasp.gp.prediction import NUM_CONTINUOUS, Prediction, Readings, SensorParams
from probgrasp.likelihood import (Calibration, GraspLikelihood, TypeCalibration, attempt_log_prob, attempt_terms, joint_covariance,
                                  likelihood_for, masked_gaussian_terms, pose_kernel)
from probgrasp.model import traced_log_likelihood
from probgrasp.pose import Grasp, GraspSet, Pose2D

D = torch.float64
A = torch.tensor([[1.0, 0.5, 0.2], [-0.3, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.1], [0.1, 0.1, 0.1], [0.0, 3.0, -0.5]], dtype=D)
CORR = torch.tensor([[1.0, 0.3, 0.0, 0.2, 0.0, 0.1, 0.0]] + [[0.0] * 7] * 6, dtype=D)


def _corr() -> torch.Tensor:
    g = torch.Generator().manual_seed(3)
    X = torch.randn(7, 12, generator=g, dtype=D)
    C = X @ X.T
    d = C.diagonal().sqrt()
    return C / (d[:, None] * d[None, :])


def fake_params(tied: bool) -> SensorParams:
    return SensorParams(joint_df=torch.tensor([3.0, 5.0, 8.0, 4.0, 20.0, 6.0], dtype=D), approach_df=torch.tensor(4.0, dtype=D),
                        closed_mean=torch.tensor([2.35, 0.81] * 3, dtype=D), closed_scale=torch.full((6,), 0.01, dtype=D), tied=tied,
                        tie_scale=torch.full((2,), 0.002, dtype=D), free_mean=torch.tensor(0.0, dtype=D), free_scale=torch.tensor(0.0005, dtype=D),
                        reading_corr=_corr())


class FakeModels:
    """Closed-form predictions of r; side grasps have fingers 1 and 2 tied, top grasps not."""

    object_name = "fake"
    grasp_types = ("side", "top")
    symmetry = 1

    def __init__(self):
        self.types = {k: SimpleNamespace(params=fake_params(k == "side")) for k in self.grasp_types}

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        off = 0.25 if grasp_type == "top" else 0.0
        batch = r.shape[:-1]
        return Prediction(self.types[grasp_type].params, joint_mean=0.5 + r @ A.T * 5 + off, joint_scale=0.2 + 0.05 * torch.sin(r[..., :1] * 50).expand(batch + (6,)) ** 2,
                          closed_prob=torch.sigmoid(r @ A[:3].T * 20), pad_prob=torch.sigmoid(torch.cat([r, r, r[..., :1]], -1) * 30),
                          approach_free_prob=torch.sigmoid(10 * r[..., 1]), approach_mean=0.1 - r[..., 0], approach_scale=torch.full(batch, 0.01, dtype=D),
                          stable_prob=torch.sigmoid(-(r**2).sum(-1) / 0.02), epsilon_mean=torch.zeros(batch, dtype=D), epsilon_var=torch.ones(batch, dtype=D))


def readings(stopped_fingers=(True, False, True), approach=0.08, stable=0.0, seed=0) -> Readings:
    g = torch.Generator().manual_seed(seed)
    joints = torch.tensor([2.35, 0.81] * 3, dtype=D)
    for f, stopped in enumerate(stopped_fingers):
        if stopped:
            joints[2 * f: 2 * f + 2] = torch.rand(2, generator=g, dtype=D) * 0.8
    pads = torch.tensor([1.0, 1, 0, 0, 0, 1, 1], dtype=D) * torch.tensor([1] + [float(s) for s in stopped_fingers for _ in range(2)], dtype=D)
    return Readings(joints, pads, torch.tensor(approach, dtype=D), torch.tensor(stable, dtype=D))


ATTEMPTS = [(Grasp(0.0, 0.0, 0.1), readings(seed=1)), (Grasp(0.004, -0.002, 0.15), readings((True, True, False), 0.0, 0.0, 2)),
            (Grasp(0.01, 0.0, 1.4, approach="top"), readings((False, True, True), 0.12, 1.0, 3)), (Grasp(0.002, 0.001, 0.12), readings(seed=4))]
POSES = torch.tensor([[0.002, -0.001, 0.05], [0.01, 0.004, -0.2], [-0.006, 0.0, 0.3]], dtype=D)
SHARED = Calibration({"side": TypeCalibration(share=0.7, lengthscale=(0.01, 0.008, 0.3)), "top": TypeCalibration(share=0.4, rate=0.8)})


def test_warped_marginal_is_a_density_close_to_student_t():
    e = torch.linspace(-200, 200, 400001, dtype=D)
    for df in (2.0, 5.0, 30.0):
        lp = warping.log_prob(e, torch.tensor(df, dtype=D))
        assert float(lp.exp().sum() * (e[1] - e[0])) == pytest.approx(1.0, abs=2e-3)
        body = e.abs() < 4
        assert float((lp - torch.distributions.StudentT(df).log_prob(e))[body].abs().max()) < 0.04
    z = torch.randn(50, dtype=D)
    assert torch.allclose(warping.warp(warping.unwarp(z, 3.0), 3.0), z)
    x = torch.linspace(-5, 5, 40, dtype=D).requires_grad_()  # not 0: the autograd of sqrt there is not finite
    (grad,) = torch.autograd.grad(warping.warp(x, 4.0).sum(), x)
    assert torch.allclose(warping.log_slope(x.detach(), 4.0), grad.log(), atol=1e-6)


def test_masked_gaussian_terms_are_the_sequential_conditionals_of_the_present_entries():
    g = torch.Generator().manual_seed(0)
    X = torch.randn(5, 9, 9, generator=g, dtype=D)
    sigma = X @ X.mT + 0.5 * torch.eye(9, dtype=D)
    z = torch.randn(5, 9, generator=g, dtype=D)
    present = torch.tensor([1, 0, 1, 1, 0, 1, 1, 1, 0], dtype=torch.bool)
    terms = masked_gaussian_terms(z, sigma, present)
    keep = present.nonzero().reshape(-1)
    assert (terms[:, ~present] == 0).all()
    for k in range(1, len(keep) + 1):
        sub = keep[:k]
        exact = torch.distributions.MultivariateNormal(torch.zeros(k, dtype=D), sigma[:, sub][:, :, sub]).log_prob(z[:, sub])
        assert torch.allclose(terms[:, keep[:k]].sum(-1), exact)


def brute_force_joint(models, calibration, attempts, pose) -> float:
    """The joint log-likelihood of one pose by the definition: discrete terms and Jacobians per
    attempt, then per grasp type one multivariate normal over the present warped residuals with
    Sigma built entry by entry."""
    total = 0.0
    frame = Pose2D.from_tensor(pose[None])
    for kind in ("side", "top"):
        mine = [(g, z) for g, z in attempts if g.approach == kind]
        if not mine:
            continue
        c = calibration.of(kind)
        zs, rs = [], []
        part = 0.0
        for g, z in mine:
            r = g.relative(frame).as_tensor()[0]
            terms = attempt_terms(models.predict(r, kind), z)
            part += float(terms.discrete + terms.jacobian)
            zs += [(float(terms.z[i]), bool(terms.present[i])) for i in range(NUM_CONTINUOUS)]
            rs.append(r)
        C = models.types[kind].params.reading_corr
        index = [i for i, (_, p) in enumerate(zs) if p]
        sigma = torch.empty(len(index), len(index), dtype=D)
        for a, i in enumerate(index):
            for b, j in enumerate(index):
                s, t = i // NUM_CONTINUOUS, j // NUM_CONTINUOUS
                k = 1.0 if s == t else c.share * float(pose_kernel(rs[s], rs[t], c.lengthscale, models.symmetry))
                sigma[a, b] = C[i % NUM_CONTINUOUS, j % NUM_CONTINUOUS] * k
        x = torch.tensor([zs[i][0] for i in index], dtype=D)
        part += float(torch.distributions.MultivariateNormal(torch.zeros(len(index), dtype=D), sigma).log_prob(x))
        total += c.rate * part
    return total


def test_the_joint_likelihood_equals_a_brute_force_joint_gaussian():
    models = FakeModels()
    lik = GraspLikelihood(models, SHARED)
    rows = lik.attempt_log_likelihoods(ATTEMPTS, POSES)
    for n, pose in enumerate(POSES):
        assert float(rows[:, n].sum()) == pytest.approx(brute_force_joint(models, SHARED, ATTEMPTS, pose), rel=1e-9, abs=1e-9)
    # Each row is the attempt's log-likelihood given those before it: differences of the joints of prefixes.
    for t in range(1, len(ATTEMPTS) + 1):
        assert torch.allclose(rows[:t].sum(0), lik.log_likelihood(ATTEMPTS[:t], POSES))
    # Without a shared error the attempts are independent: every row is that attempt's own density.
    alone = GraspLikelihood(models).attempt_log_likelihoods(ATTEMPTS, POSES, tempered=False)
    for t, (g, z) in enumerate(ATTEMPTS):
        pred = models.predict(g.relative(Pose2D.from_tensor(POSES)).as_tensor(), g.approach)
        assert torch.allclose(alone[t], attempt_log_prob(pred, z))
    # A shared error changes a repeated side grasp's row, and nothing of the first attempt of each type.
    assert torch.allclose(rows[0], alone[0]) and not torch.allclose(rows[3], alone[3])
    assert torch.allclose(rows[2], 0.8 * alone[2])  # the top grasp: the first of its type, tempered by its rate


def test_the_planners_conditional_is_the_belief_update():
    lik = GraspLikelihood(FakeModels(), SHARED)
    poses = POSES.repeat(20, 1) + torch.randn(60, 3, generator=torch.Generator().manual_seed(1), dtype=D) * 0.003
    past, (grasp, z) = ATTEMPTS[:3], ATTEMPTS[3]
    (_, part), = lik.next_attempt(past, GraspSet.from_grasps([grasp]), poses).parts
    increment = lik.attempt_log_likelihoods(past + [(grasp, z)], poses)[-1]
    assert torch.allclose(part.log_prob(z.map(lambda t: t[None, None]))[0, 0], increment, atol=1e-8)


def test_sampled_readings_have_the_conditional_distribution():
    lik = GraspLikelihood(FakeModels(), SHARED)
    pose = POSES[:1]
    grasp = Grasp(0.003, -0.001, 0.11)
    (_, part), = lik.next_attempt(ATTEMPTS[:2], GraspSet.from_grasps([grasp]), pose).parts
    K = 20000
    drawn = part.sample(torch.zeros(K, dtype=torch.long), seed=5)
    terms = attempt_terms(part.pred.map(lambda t: t[:, :1]), drawn)  # (1, K, 7)
    z, present = terms.z[0], terms.present[0]
    mean, cov = part.mean[0, 0], part.cov[0, 0]  # conditioned on the earlier side grasps
    checked = 0
    # The regimes are drawn apart from the warped residuals, so the draws where a pair of readings
    # is present have the pair's conditional moments.
    for i in range(NUM_CONTINUOUS):
        for j in range(i, NUM_CONTINUOUS):
            both = present[:, i] & present[:, j]
            if int(both.sum()) < 3000:
                continue
            zi, zj = z[both, i], z[both, j]
            assert float(zi.mean()) == pytest.approx(float(mean[i]), abs=0.05)
            assert float(((zi - zi.mean()) * (zj - zj.mean())).mean()) == pytest.approx(float(cov[i, j]), abs=0.06)
            checked += 1
    assert checked >= 6
    assert float(mean.abs().max()) > 0.1  # the earlier attempts do move it
    # The same seed gives the same readings; another seed others.
    again = part.sample(torch.zeros(K, dtype=torch.long), seed=5)
    assert torch.equal(again.joint_angles, drawn.joint_angles) and not torch.equal(part.sample(torch.zeros(K, dtype=torch.long), seed=6).joint_angles, drawn.joint_angles)


def test_the_pyro_model_scores_the_readings_as_the_likelihood_does():
    lik = GraspLikelihood(FakeModels(), SHARED)
    assert torch.allclose(traced_log_likelihood(lik, ATTEMPTS, POSES), lik.log_likelihood(ATTEMPTS, POSES), atol=1e-9)


def test_the_joint_covariance_is_a_correlation_matrix_and_positive_definite():
    r = torch.tensor([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=D)  # a grasp repeated exactly
    kernel = pose_kernel(r[:, None], r[None], (0.01, 0.01, 0.2), 1)
    sigma = joint_covariance(kernel, _corr(), 0.99)
    assert torch.allclose(sigma.diagonal(), torch.ones(21, dtype=D))
    assert bool((torch.linalg.eigvalsh(sigma) > 0).all())
    # The heading counts modulo the symmetry: a half turn is no turn for a box.
    half = torch.tensor([0.0, 0.0, math.pi], dtype=D)
    assert float(pose_kernel(half, torch.zeros(3, dtype=D), (0.01, 0.01, 0.2), 2)) == pytest.approx(1.0)
    assert float(pose_kernel(half, torch.zeros(3, dtype=D), (0.01, 0.01, 0.2), 1)) < 1e-10


def test_calibration_records_round_trip_and_refuse_what_is_wrong(tmp_path):
    record = Calibration({"side": TypeCalibration(0.9, (0.008, 0.008, 0.1), 0.7, (0.6, 0.8)), "top": TypeCalibration()},
                         checkpoint_sha256="abc", recipe_sha256="def", fit={"seed": 200})
    record.save(tmp_path / "likelihood.json")
    assert Calibration.load(tmp_path / "likelihood.json") == record
    for bad in ({"kind": "other"}, {**record.to_dict(), "format_version": 99}, {**record.to_dict(), "types": {"side": {"share": 0.5}}}):
        with pytest.raises(ValueError):
            Calibration.from_dict(bad)
    with pytest.raises(ValueError, match="share"):
        TypeCalibration(share=1.0)
    with pytest.raises(ValueError, match="lengthscale"):
        TypeCalibration(lengthscale=(0.01, -1.0, 0.1))
    models = SimpleNamespace(object_name="fake", grasp_types=("side", "top"), directory=tmp_path, metadata={"checkpoint_sha256": "abc"})
    assert likelihood_for(models).calibration == record
    models.metadata["checkpoint_sha256"] = "another"
    with pytest.raises(ValueError, match="another checkpoint"):
        likelihood_for(models)


def test_grouped_gaussian_log_prob_equals_one_factorisation_per_reading():
    from probgrasp.likelihood import grouped_gaussian_log_prob

    g = torch.Generator().manual_seed(2)
    G, K, N = 3, 5, 4
    X = torch.randn(G, N, 7, 7, generator=g, dtype=D)
    cov = X @ X.mT + torch.eye(7, dtype=D)
    present = torch.rand(G, K, 7, generator=g) < 0.6
    present[0, :2] = present[0, 2]  # repeated patterns are factorised once
    x = torch.where(present[:, :, None], torch.randn(G, K, N, 7, generator=g, dtype=D), 0.0)
    direct = masked_gaussian_terms(x, cov[:, None], present[:, :, None]).sum(-1)
    assert torch.allclose(grouped_gaussian_log_prob(x, cov, present), direct)
    shared = cov[0, 0]
    assert torch.allclose(grouped_gaussian_log_prob(x, shared, present), masked_gaussian_terms(x, shared, present[:, :, None]).sum(-1))


def test_kronecker_terms_equal_the_full_factorisation():
    from probgrasp.likelihood import kronecker_gaussian_terms

    r = POSES[:, None] + torch.tensor([[0.0, 0.0, 0.0], [0.002, 0.001, 0.05], [0.004, -0.002, 0.1]], dtype=D)  # (3 particles, 3 attempts)
    kernel = pose_kernel(r[:, :, None], r[:, None], (0.01, 0.01, 0.2), 1)
    C = _corr()
    present = torch.tensor([1, 1, 0, 1, 1, 0, 1], dtype=torch.bool)
    z = torch.where(present, torch.randn(3, 3, 7, generator=torch.Generator().manual_seed(4), dtype=D), 0.0)
    R = 0.8 * kernel + 0.2 * torch.eye(3, dtype=D)
    full = masked_gaussian_terms(z.reshape(3, -1), joint_covariance(kernel, C, 0.8), present.repeat(3)).reshape(3, 3, 7)
    assert torch.allclose(kronecker_gaussian_terms(z, R, C, present), full)


def test_the_present_block_of_sigma_is_the_full_matrix_restricted():
    from probgrasp.likelihood import present_covariance

    gen = torch.Generator().manual_seed(3)
    r = torch.rand(4, 3, 3, generator=gen, dtype=torch.float64) * 0.02
    kernel = pose_kernel(r[:, :, None], r[:, None], (0.01, 0.01, 0.2), 1)
    share, C = 0.9, _corr()
    R = share * kernel + (1 - share) * torch.eye(3, dtype=torch.float64)
    keep = torch.tensor([0, 2, 3, 8, 15, 20])
    full = joint_covariance(kernel, C, share)
    assert torch.allclose(present_covariance(R, C, keep), full[:, keep][:, :, keep])
