import math

import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from scipy.special import i0

from probgrasp.gp.prediction import Prediction, Readings
from probgrasp.model import (
    PROB_EPS,
    ReadingDistribution,
    attempt_log_likelihoods,
    check_prior,
    grasp_model,
    grasp_type,
    log_joint,
    log_likelihood,
    log_likelihood_from_prediction,
    log_prior,
    sample_prior,
)
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import gaussian_prior, mixture_prior

D = torch.float64
# Fake models: closed-form functions of r = (rx, ry, rth).
A = torch.tensor([[1.0, 0.5, 0.2], [-0.3, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.1], [0.1, 0.1, 0.1], [0.0, 3.0, -0.5]], dtype=D)
B = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], dtype=D)
C = torch.tensor([[10.0, 0.0, 1.0], [0.0, 10.0, 0.0], [-10.0, 5.0, 0.0], [0.0, 0.0, 2.0], [5.0, 5.0, 5.0], [1.0, -1.0, 0.0], [0.0, 0.0, 0.0]], dtype=D)
W = torch.tensor([[5.0, -3.0, 0.5], [-2.0, 4.0, -0.3], [1.0, 1.0, 0.8]], dtype=D)  # closed_prob logits per finger
W0 = torch.tensor([-1.0, 0.5, 0.0], dtype=D)
SCALE, DF = 0.2, 5.0  # Student-t of a stopped finger
CLOSED_MEAN = [2.35, 0.81] * 3
CLOSED_SCALE = 0.01
S_SCALE = 0.02
TYPE_OFFSET = {"side": 0.0, "top": 0.25}


class FakeModels:
    object_name = "fake"

    def __init__(self):
        self.types = []

    def predict(self, r, grasp_type):
        self.types.append(grasp_type)
        off = TYPE_OFFSET[grasp_type.split("@")[0]]
        batch = r.shape[:-1]
        return Prediction(
            joint_mean=r @ A.T + B + off,
            joint_scale=torch.full(batch + (6,), SCALE, dtype=D),
            joint_df=torch.full(batch + (6,), DF, dtype=D),
            closed_prob=torch.sigmoid(r @ W.T + W0),
            closed_mean=torch.tensor(CLOSED_MEAN, dtype=D).expand(batch + (6,)),
            closed_scale=torch.full(batch + (6,), CLOSED_SCALE, dtype=D),
            pad_prob=torch.sigmoid(r @ C.T),
            stable_prob=torch.sigmoid(-(r**2).sum(-1) / S_SCALE),
            epsilon_mean=torch.zeros(batch, dtype=D),
            epsilon_var=torch.ones(batch, dtype=D),
        )


def sigmoid(v):
    return 1.0 / (1.0 + math.exp(-v))


def clamp(p):
    return min(max(p, PROB_EPS), 1 - PROB_EPS)


def logaddexp(a, b):
    hi, lo = max(a, b), min(a, b)
    return hi + math.log1p(math.exp(lo - hi))


def studentt_lp(v, df, m, s):
    return (math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi) - math.log(s)
            - (df + 1) / 2 * math.log1p(((v - m) / s) ** 2 / df))


def joints_lp(z, closed_prob, closed_mean, closed_scale, mean, scale, df):
    """log p(joint angles) by hand: per finger, a mixture of closed (Normal) and stopped (Student-t)."""
    total = 0.0
    for f in range(3):
        c = clamp(closed_prob[f])
        closed = sum(normal_lp(z[j], closed_mean[j], closed_scale[j]) for j in (2 * f, 2 * f + 1))
        stopped = sum(studentt_lp(z[j], df[j], mean[j], scale[j]) for j in (2 * f, 2 * f + 1))
        total += logaddexp(math.log(c) + closed, math.log(1 - c) + stopped)
    return total


def hand_loglik(pose, grasp, readings):
    """log p(z, s | pose) by hand with math (no torch distributions)."""
    x, y, th = pose
    c, s = math.cos(grasp.psi), math.sin(grasp.psi)
    dx, dy = x - grasp.x, y - grasp.y
    r = [c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(th - grasp.psi), math.cos(th - grasp.psi))]
    off = TYPE_OFFSET[grasp.approach]
    mean = [sum(A[j, k].item() * r[k] for k in range(3)) + B[j].item() + off for j in range(6)]
    closed_prob = [sigmoid(sum(W[f, k].item() * r[k] for k in range(3)) + W0[f].item()) for f in range(3)]
    z = readings.joint_angles.tolist()
    total = joints_lp(z, closed_prob, CLOSED_MEAN, [CLOSED_SCALE] * 6, mean, [SCALE] * 6, [DF] * 6)
    for j in range(7):
        p = clamp(sigmoid(sum(C[j, k].item() * r[k] for k in range(3))))
        total += math.log(p) if readings.pads[j].item() == 1 else math.log(1 - p)
    ps = clamp(sigmoid(-sum(v * v for v in r) / S_SCALE))
    total += math.log(ps) if readings.stable.item() == 1 else math.log(1 - ps)
    return total


def normal_lp(v, m, s):
    return -0.5 * ((v - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)


def vonmises_lp(v, m, k):
    return k * math.cos(v - m) - math.log(2 * math.pi * i0(k))


def readings(joints, pads, stable):
    return Readings(torch.tensor(joints, dtype=D), torch.tensor(pads, dtype=D), torch.tensor(float(stable), dtype=D))


# R1: finger 1 closed to its limit (near CLOSED_MEAN), fingers 0 and 2 stopped; R2: finger 2 closed.
R1 = readings([0.1, 0.3, 2.36, 0.795, 0.55, 0.7], [1, 0, 1, 0, 1, 0, 0], 0)
R2 = readings([0.3, 0.1, 0.0, 0.6, 2.34, 0.815], [0, 1, 1, 1, 0, 0, 1], 1)
ATTEMPTS = [(Grasp(0.01, -0.02, 0.3), R1), (Grasp(-0.01, 0.0, 2.9, approach="top"), R2)]
POSES = [(0.012, -0.015, 0.25), (-0.02, 0.01, -3.05)]
PRIOR = gaussian_prior(mean=(0.0, 0.01, 3.0), sigma_xy=0.02, kappa=5.0)


def values_of(poses):
    t = torch.tensor(poses, dtype=D)
    return {"x": t[:, 0], "y": t[:, 1], "theta": t[:, 2]}


def test_grasp_type():
    assert grasp_type(Grasp(0, 0, 0)) == "side"
    assert grasp_type(Grasp(0, 0, 0, approach="top", spread=0.5)) == "top@0.50"


def test_log_joint_equals_hand_computed_sum():
    models = FakeModels()
    got = log_joint(PRIOR, models, ATTEMPTS, values_of(POSES))
    expected = []
    for pose in POSES:
        lp = normal_lp(pose[0], 0.0, 0.02) + normal_lp(pose[1], 0.01, 0.02) + vonmises_lp(pose[2], 3.0, 5.0)
        expected.append(lp + sum(hand_loglik(pose, g, z) for g, z in ATTEMPTS))
    assert got.shape == (2,)
    # abs: pyro's VonMises log-normaliser is an approximation good to ~3e-9
    assert got.tolist() == pytest.approx(expected, rel=1e-10, abs=1e-8)
    assert models.types == ["side", "top"]  # one vectorised predict per attempt
    # prior part alone, and per-attempt rows
    lp = log_prior(PRIOR, values_of(POSES))
    rows = attempt_log_likelihoods(models, ATTEMPTS, torch.tensor(POSES, dtype=D))
    assert rows.shape == (2, 2)
    for t in range(2):
        assert rows[t].tolist() == pytest.approx([hand_loglik(p, *ATTEMPTS[t]) for p in POSES], rel=1e-10, abs=1e-12)
    assert torch.allclose(lp + rows.sum(0), got)


def test_unobserved_attempt_adds_nothing_and_is_sampled():
    models = FakeModels()
    v = values_of(POSES)
    with_none = log_joint(PRIOR, models, [ATTEMPTS[0], (Grasp(0, 0, 0), None)], v)
    assert torch.allclose(with_none, log_joint(PRIOR, models, ATTEMPTS[:1], v))
    rows = attempt_log_likelihoods(models, [(Grasp(0, 0, 0), None), ATTEMPTS[1]], torch.tensor(POSES, dtype=D))
    assert rows[0].tolist() == [0.0, 0.0]
    tr = poutine.trace(grasp_model).get_trace(PRIOR, models, [(Grasp(0, 0, 0), None)], 5)
    z = tr.nodes["z_0"]["value"]
    assert z.shape == (5, 13) and ((z[:, 6:] == 0) | (z[:, 6:] == 1)).all()
    assert tr.nodes["s_0"]["value"].shape == (5,)
    ret = tr.nodes["_RETURN"]["value"]
    assert ret.shape == (5, 3) and (ret[:, 2] > -math.pi).all() and (ret[:, 2] <= math.pi).all()


def test_log_likelihood_trace_matches_prediction_path():
    models = FakeModels()
    poses = torch.tensor(POSES + [(0.0, 0.0, 0.0), (0.03, -0.01, 1.5)], dtype=D)
    grasps = [Grasp(0.0, 0.0, 0.0), Grasp(0.02, 0.01, -1.0), Grasp(-0.01, 0.02, 3.1)]
    loop = torch.stack([log_likelihood(models, g, R1, poses) for g in grasps])  # (G, N)
    assert loop[0].tolist() == pytest.approx([hand_loglik(p.tolist(), grasps[0], R1) for p in poses], rel=1e-10)
    frames = Pose2D(torch.tensor([g.x for g in grasps], dtype=D), torch.tensor([g.y for g in grasps], dtype=D), torch.tensor([g.psi for g in grasps], dtype=D))
    r = Pose2D.from_tensor(poses).relative_to(frames[:, None]).as_tensor()  # (G, N, 3)
    pred = models.predict(r, "side")
    batched = log_likelihood_from_prediction(pred, R1)
    assert batched.shape == (3, 4)
    assert torch.allclose(batched, loop, rtol=1e-12, atol=1e-10)
    # (G, K, N): K batched readings per grasp against (G, 1, N) predictions
    K = 2
    rk = Readings(torch.stack([R1.joint_angles, R2.joint_angles]).expand(3, K, 6)[:, :, None],
                  torch.stack([R1.pads, R2.pads]).expand(3, K, 7)[:, :, None],
                  torch.stack([R1.stable, R2.stable]).expand(3, K)[:, :, None])
    gkn = log_likelihood_from_prediction(pred.map(lambda t: t[:, None]), rk)
    assert gkn.shape == (3, K, 4)
    for k, rd in enumerate([R1, R2]):
        expect = torch.stack([log_likelihood(models, g, rd, poses) for g in grasps])
        assert torch.allclose(gkn[:, k], expect, rtol=1e-12, atol=1e-10)
    # dropping the stability term
    no_s = log_likelihood_from_prediction(pred, R1, include_stable=False)
    s_term = torch.log1p(-pred.stable_prob.clamp(PROB_EPS, 1 - PROB_EPS))  # R1.stable == 0
    assert torch.allclose(no_s + s_term, batched)


def test_bad_inputs_raise():
    models = FakeModels()
    poses = torch.tensor(POSES, dtype=D)
    nan = readings([0.1, float("nan"), 0, 0, 0, 0], [0] * 7, 1)
    with pytest.raises(ValueError, match="NaN"):
        log_likelihood(models, Grasp(0, 0, 0), nan, poses)
    with pytest.raises(ValueError, match="NaN"):
        log_likelihood_from_prediction(models.predict(torch.zeros(3, 3, dtype=D), "side"), nan)
    with pytest.raises(ValueError, match="joint_angles"):
        log_likelihood(models, Grasp(0, 0, 0), readings([0.1] * 5, [0] * 7, 1), poses)
    with pytest.raises(ValueError, match="0 or 1"):
        log_likelihood(models, Grasp(0, 0, 0), readings([0.1] * 6, [0.5] * 7, 1), poses)
    for bad in (poses[:, :2], poses[0], poses[None]):
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            log_likelihood(models, Grasp(0, 0, 0), R1, bad)
    with pytest.raises(ValueError, match="'component'"):  # mixture values without the discrete site
        log_joint(mixture_prior([(0, 0, 0), (0.1, 0, 1)]), models, ATTEMPTS, values_of(POSES))
    with pytest.raises(ValueError, match="'bogus'"):
        log_prior(PRIOR, {**values_of(POSES), "bogus": torch.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        log_prior(PRIOR, {"x": torch.zeros(2), "y": torch.zeros(3), "theta": torch.zeros(2)})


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

    for bad in (own_plate, batched_params, vector_x):
        with pytest.raises(ValueError, match="particles"):
            check_prior(bad)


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
    got = log_joint(hierarchical, FakeModels(), ATTEMPTS, vals)
    for i, pose in enumerate(POSES):
        sc = vals["scale"][i].item()
        lp = normal_lp(math.log(sc), math.log(0.01), 0.5) - math.log(sc)  # LogNormal density
        lp += normal_lp(pose[0], 0.0, sc) + normal_lp(pose[1], 0.0, sc) + vonmises_lp(pose[2], 0.0, 10.0)
        lp += sum(hand_loglik(pose, g, z) for g, z in ATTEMPTS)
        assert got[i].item() == pytest.approx(lp, rel=1e-6)  # VonMises(0., 10.) has float32 parameters


def rd_args():
    """Batch of 2: closed_prob includes 0 and 1 (clamped); stopped fingers are far from the limit."""
    return dict(
        joint_mean=torch.tensor([[0.1, -0.2, 0.3, 0.0, 1.0, 0.2], [0.0] * 6], dtype=D),
        joint_scale=torch.tensor([0.05, 0.03, 0.05, 0.03, 0.05, 0.03], dtype=D),
        joint_df=torch.tensor([5.0, 8.0, 12.0, 30.0, 6.0, 100.0], dtype=D),
        closed_prob=torch.tensor([[0.2, 0.5, 0.9], [0.0, 1.0, 0.05]], dtype=D),
        closed_mean=torch.tensor(CLOSED_MEAN, dtype=D),
        closed_scale=torch.tensor([0.01, 0.02, 0.01, 0.015, 0.01, 0.01], dtype=D),
        pad_prob=torch.tensor([0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0], dtype=D),
    )


def test_reading_distribution_shapes():
    a = rd_args()
    d = ReadingDistribution(**a)
    assert d.batch_shape == (2,) and d.event_shape == (13,)
    assert d.mean.shape == (2, 13) and d.variance.shape == (2, 13)
    s = d.sample((7,))
    assert s.shape == (7, 2, 13) and s.dtype == D
    assert ((s[..., 6:] == 0) | (s[..., 6:] == 1)).all() and torch.isfinite(s).all()
    assert d.log_prob(s).shape == (7, 2) and d.joint_log_prob(s[..., :6]).shape == (7, 2)
    e = d.expand((4, 2))
    assert e.batch_shape == (4, 2) and e.sample().shape == (4, 2, 13)
    assert torch.allclose(e.log_prob(s[0]), d.log_prob(s[0]).expand(4, 2))
    # arguments broadcast together: a single closed_prob against a batch of joint means
    b = ReadingDistribution(**{**a, "closed_prob": a["closed_prob"][0], "joint_mean": a["joint_mean"][:, None].expand(2, 3, 6)})
    assert b.batch_shape == (2, 3) and b.sample((5,)).shape == (5, 2, 3, 13)


def test_reading_distribution_sample_moments_and_closed_frequency():
    torch.manual_seed(0)
    a = rd_args()
    d = ReadingDistribution(**a)
    n = 200_000
    s = d.sample((n,))
    mean, var = d.mean, d.variance
    # mixture mean and variance by hand, against the properties
    c = a["closed_prob"].clamp(PROB_EPS, 1 - PROB_EPS).repeat_interleave(2, -1)
    cm, cs, jm, js, df = a["closed_mean"], a["closed_scale"], a["joint_mean"], a["joint_scale"], a["joint_df"]
    m_hand = c * cm + (1 - c) * jm
    v_hand = c * (cs**2 + (cm - m_hand) ** 2) + (1 - c) * (js**2 * df / (df - 2) + (jm - m_hand) ** 2)
    assert torch.allclose(mean[:, :6], m_hand, rtol=1e-12) and torch.allclose(var[:, :6], v_hand, rtol=1e-10)
    pc = a["pad_prob"].clamp(PROB_EPS, 1 - PROB_EPS)
    assert torch.allclose(mean[:, 6:], pc.expand(2, 7)) and torch.allclose(var[:, 6:], (pc * (1 - pc)).expand(2, 7))
    # sample moments against .mean / .variance, within 5 standard errors (plus a little for the
    # clamped 1e-6 regimes, which 200k samples cannot resolve)
    dev2 = (s - s.mean(0)) ** 2
    assert ((s.mean(0) - mean).abs() <= 5 * (var / n).sqrt() + 1e-5).all()
    assert ((dev2.mean(0) - var).abs() <= 5 * (dev2.var(0) / n).sqrt() + 5e-5).all()
    # closed-regime frequency per finger: a joint counts as closed within 0.1 of closed_mean
    closed = (s[..., :6] - cm).abs() < 0.1  # (n, 2, 6)
    assert (closed[..., 0::2] == closed[..., 1::2]).all()  # a finger's two joints share the regime
    freq = closed[..., 0::2].to(D).mean(0)  # (2, 3)
    p = a["closed_prob"].clamp(PROB_EPS, 1 - PROB_EPS)
    assert ((freq - p).abs() <= 5 * (p * (1 - p) / n).sqrt() + 1e-4).all()
    assert freq[1, 0] < 1e-4 and freq[1, 1] > 1 - 1e-4  # clamped 0 and 1


def test_reading_distribution_log_prob_by_hand_with_clamping():
    a = rd_args()
    # sample 1: finger 0 has closed_prob 0 but reads at its limit, finger 1 has closed_prob 1 but
    # reads stopped: both cost log(1e-6) instead of -inf. Sample 0, finger 2: both branches comparable.
    a["joint_mean"][0, 4:] = torch.tensor([2.2, 0.9], dtype=D)
    a["closed_scale"][4:] = torch.tensor([0.1, 0.08], dtype=D)
    a["joint_scale"][4:] = torch.tensor([0.1, 0.15], dtype=D)
    a["closed_prob"][0, 2] = 0.5
    d = ReadingDistribution(**a)
    z = torch.tensor([[0.12, -0.25, 2.349, 0.82, 2.28, 0.86], [2.355, 0.805, 0.1, -0.05, 0.02, 0.3]], dtype=D)
    pads = torch.tensor([1, 0, 1, 0, 1, 0, 0], dtype=D)  # pad 0 (p=0) reads 1, pad 6 (p=1) reads 0
    lp = d.log_prob(torch.cat([z, pads.expand(2, 7)], -1))
    pc = [clamp(p) for p in a["pad_prob"].tolist()]
    pad_lp = sum(math.log(pc[j]) if pads[j] == 1 else math.log(1 - pc[j]) for j in range(7))
    for b in range(2):
        hand = joints_lp(z[b].tolist(), a["closed_prob"][b].tolist(), CLOSED_MEAN, a["closed_scale"].tolist(),
                         a["joint_mean"][b].tolist(), a["joint_scale"].tolist(), a["joint_df"].tolist())
        assert d.joint_log_prob(z[b])[b].item() == pytest.approx(hand, rel=1e-12)
        assert lp[b].item() == pytest.approx(hand + pad_lp, rel=1e-12)
    assert math.isfinite(lp[1].item()) and lp[1].item() < 2 * math.log(PROB_EPS) + 30
    # finger 2 of sample 0 really mixes: neither branch alone gives its density
    zc, jm = z[0].tolist(), a["joint_mean"][0].tolist()
    df, js, cs = a["joint_df"].tolist(), a["joint_scale"].tolist(), a["closed_scale"].tolist()
    lc = math.log(0.5) + sum(normal_lp(zc[j], CLOSED_MEAN[j], cs[j]) for j in (4, 5))
    ls = math.log(0.5) + sum(studentt_lp(zc[j], df[j], jm[j], js[j]) for j in (4, 5))
    assert abs(lc - ls) < 1 and logaddexp(lc, ls) - max(lc, ls) > 0.3


def test_reading_distribution_validation():
    a = rd_args()
    d = ReadingDistribution(**a)
    with pytest.raises(ValueError):
        d.log_prob(torch.full((13,), float("nan"), dtype=D))
    with pytest.raises(ValueError):
        d.log_prob(torch.cat([torch.zeros(6, dtype=D), torch.full((7,), 0.5, dtype=D)]))
    for name, bad in [("joint_mean", torch.zeros(5, dtype=D)), ("joint_scale", torch.ones(7, dtype=D)),
                      ("joint_df", torch.ones(3, dtype=D)), ("closed_prob", torch.full((6,), 0.5, dtype=D)),
                      ("closed_mean", torch.zeros(3, dtype=D)), ("closed_scale", torch.ones(12, dtype=D)),
                      ("pad_prob", torch.full((6,), 0.5, dtype=D))]:
        with pytest.raises(ValueError, match="width"):
            ReadingDistribution(**{**a, name: bad})
    for name in ("joint_scale", "joint_df", "closed_scale"):
        with pytest.raises(ValueError):
            ReadingDistribution(**{**a, name: -a[name]})
    for name in ("closed_prob", "pad_prob"):
        with pytest.raises(ValueError):
            ReadingDistribution(**{**a, name: a[name] + 0.5})


def test_log_joint_is_differentiable_for_gradient_based_mcmc():
    v = {k: t.clone().requires_grad_(True) for k, t in values_of(POSES).items()}
    log_joint(PRIOR, FakeModels(), [], v).sum().backward()
    assert v["x"].grad.tolist() == pytest.approx([-(p[0] - 0.0) / 0.02**2 for p in POSES])
    v["x"].grad = None
    log_joint(PRIOR, FakeModels(), ATTEMPTS, v).sum().backward()
    assert torch.isfinite(v["x"].grad).all() and torch.isfinite(v["theta"].grad).all()
