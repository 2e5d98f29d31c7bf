import math

import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from scipy.special import i0

from probgrasp.gp.prediction import Prediction, Readings, SensorParams
from probgrasp.model import (
    PROB_EPS,
    attempt_log_likelihoods,
    check_prior,
    grasp_model,
    grasp_type,
    log_joint,
    log_likelihood,
    log_prior,
    sample_prior,
)
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import gaussian_prior, mixture_prior
from probgrasp.sensing import ReadingDistribution, approach_log_prob, log_prob, sample, standard_noise

D = torch.float64
# Fake models: closed-form functions of r = (rx, ry, rth).
A = torch.tensor([[1.0, 0.5, 0.2], [-0.3, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.1], [0.1, 0.1, 0.1], [0.0, 3.0, -0.5]], dtype=D)
B = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], dtype=D)
C = torch.tensor([[10.0, 0.0, 1.0], [0.0, 10.0, 0.0], [-10.0, 5.0, 0.0], [0.0, 0.0, 2.0], [5.0, 5.0, 5.0], [1.0, -1.0, 0.0], [0.0, 0.0, 0.0]], dtype=D)
W = torch.tensor([[5.0, -3.0, 0.5], [-2.0, 4.0, -0.3], [1.0, 1.0, 0.8]], dtype=D)  # closed_prob logits per finger
W0 = torch.tensor([-1.0, 0.5, 0.0], dtype=D)
SCALE, DF = 0.2, 5.0  # Student-t of a stopped finger
RHO = [0.5, -0.3, 0.0]  # distal-on-proximal residual slope per finger
BETA = [0.4, 0.0, -0.2]  # proximal-on-approach residual slope per finger
CLOSED_MEAN = [2.35, 0.81] * 3
CLOSED_SCALE = 0.01
S_SCALE = 0.02
TYPE_OFFSET = {"side": 0.0, "top": 0.25}
APPROACH_DF, FREE_MEAN, FREE_SCALE = 4.0, 0.0, 0.001
TIE_SCALE = 0.002


def fake_params(tied=False):
    return SensorParams(joint_df=torch.full((6,), DF, dtype=D), joint_rho=torch.tensor(RHO, dtype=D), approach_beta=torch.tensor(BETA, dtype=D),
                        closed_mean=torch.tensor(CLOSED_MEAN, dtype=D), closed_scale=torch.full((6,), CLOSED_SCALE, dtype=D),
                        tied=tied, tie_scale=torch.full((2,), TIE_SCALE, dtype=D), approach_df=torch.tensor(APPROACH_DF, dtype=D),
                        free_mean=torch.tensor(FREE_MEAN, dtype=D), free_scale=torch.tensor(FREE_SCALE, dtype=D))


class FakeModels:
    """Side grasps have fingers 1 and 2 tied; top grasps do not."""

    object_name = "fake"

    def __init__(self):
        self.types = []

    def predict(self, r, grasp_type, heads=None):
        self.types.append(grasp_type)
        kind = grasp_type.split("@")[0]
        off = TYPE_OFFSET[kind]
        batch = r.shape[:-1]
        return Prediction(
            fake_params(tied=kind == "side"),
            joint_mean=r @ A.T + B + off,
            joint_scale=torch.full(batch + (6,), SCALE, dtype=D),
            closed_prob=torch.sigmoid(r @ W.T + W0),
            pad_prob=torch.sigmoid(r @ C.T),
            approach_free_prob=torch.sigmoid(10 * r[..., 1]),
            approach_mean=0.1 - r[..., 0],
            approach_scale=torch.full(batch, 0.01, dtype=D),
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


def bern_lp(y, p):
    p = clamp(p)
    return math.log(p) if y == 1 else math.log(1 - p)


def fingers_lp(z, pads, closed_prob, mean, scale, pad_prob, tied, approach_residual=None, rho=RHO, beta=BETA, df=(DF,) * 6,
               closed_mean=CLOSED_MEAN, closed_scale=(CLOSED_SCALE,) * 6, tie_scale=TIE_SCALE):
    """log p(finger joints, finger pads) by hand: per finger a mixture of closed (Normal joints,
    no pad touches) and stopped (Student-t proximal, conditioned on the approach's residual when
    given, distal given the proximal, Bernoulli pads); finger 2 as a copy of finger 1 when tied."""
    total = 0.0
    for f in range(3):
        j1, j2, p1, p2 = 2 * f, 2 * f + 1, 1 + 2 * f, 2 + 2 * f
        if tied and f == 1:
            total += normal_lp(z[2], z[0], tie_scale) + normal_lp(z[3], z[1], tie_scale)
            total += sum(math.log1p(-PROB_EPS) if pads[q] == pads[q - 2] else math.log(PROB_EPS) for q in (3, 4))
            continue
        c = clamp(closed_prob[f])
        closed = normal_lp(z[j1], closed_mean[j1], closed_scale[j1]) + normal_lp(z[j2], closed_mean[j2], closed_scale[j2])
        closed += sum(math.log(PROB_EPS) if pads[q] == 1 else math.log1p(-PROB_EPS) for q in (p1, p2))
        e1 = max(-3.0, min(3.0, (z[j1] - mean[j1]) / scale[j1]))
        if approach_residual is None:
            stopped = studentt_lp(z[j1], df[j1], mean[j1], scale[j1])
        else:
            stopped = studentt_lp(z[j1], df[j1], mean[j1] + beta[f] * scale[j1] * approach_residual, scale[j1] * math.sqrt(1 - beta[f] ** 2))
        stopped += studentt_lp(z[j2], df[j2], mean[j2] + rho[f] * scale[j2] * e1, scale[j2] * math.sqrt(1 - rho[f] ** 2))
        stopped += bern_lp(pads[p1], pad_prob[p1]) + bern_lp(pads[p2], pad_prob[p2])
        total += logaddexp(math.log(c) + closed, math.log(1 - c) + stopped)
    return total


def reading_lp(z, pads, closed_prob, mean, scale, pad_prob, tied, d, free_prob, approach_mean, approach_scale, **kw):
    """log p(joints, pads | d): the palm pad, and the fingers mixed over the approach's regime
    given d (free: fingers on their own; stopped by the object: conditioned on d's residual)."""
    a = clamp(free_prob)
    free = math.log(a) + normal_lp(d, FREE_MEAN, FREE_SCALE)
    stopped = math.log(1 - a) + studentt_lp(d, APPROACH_DF, approach_mean, approach_scale)
    norm = logaddexp(free, stopped)
    residual = max(-3.0, min(3.0, (d - approach_mean) / approach_scale))
    fingers = logaddexp(free - norm + fingers_lp(z, pads, closed_prob, mean, scale, pad_prob, tied, **kw),
                        stopped - norm + fingers_lp(z, pads, closed_prob, mean, scale, pad_prob, tied, residual, **kw))
    return bern_lp(pads[0], pad_prob[0]) + fingers


def hand_loglik(pose, grasp, readings):
    """log p(z, d, s | pose) by hand with math (no torch distributions)."""
    x, y, th = pose
    c, s = math.cos(grasp.psi), math.sin(grasp.psi)
    dx, dy = x - grasp.x, y - grasp.y
    r = [c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(th - grasp.psi), math.cos(th - grasp.psi))]
    off = TYPE_OFFSET[grasp.approach]
    mean = [sum(A[j, k].item() * r[k] for k in range(3)) + B[j].item() + off for j in range(6)]
    closed_prob = [sigmoid(sum(W[f, k].item() * r[k] for k in range(3)) + W0[f].item()) for f in range(3)]
    pad_prob = [sigmoid(sum(C[j, k].item() * r[k] for k in range(3))) for j in range(7)]
    d = readings.approach.item()
    total = reading_lp(readings.joint_angles.tolist(), readings.pads.tolist(), closed_prob, mean, [SCALE] * 6, pad_prob,
                       tied=grasp.approach == "side", d=d, free_prob=sigmoid(10 * r[1]), approach_mean=0.1 - r[0], approach_scale=0.01)
    a = clamp(sigmoid(10 * r[1]))
    total += logaddexp(math.log(a) + normal_lp(d, FREE_MEAN, FREE_SCALE), math.log(1 - a) + studentt_lp(d, APPROACH_DF, 0.1 - r[0], 0.01))
    total += bern_lp(readings.stable.item(), sigmoid(-sum(v * v for v in r) / S_SCALE))
    return total


def normal_lp(v, m, s):
    return -0.5 * ((v - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)


def vonmises_lp(v, m, k):
    return k * math.cos(v - m) - math.log(2 * math.pi * i0(k))


def readings(joints, pads, stable, approach=0.05):
    return Readings(torch.tensor(joints, dtype=D), torch.tensor(pads, dtype=D), torch.tensor(approach, dtype=D), torch.tensor(float(stable), dtype=D))


# R1: fingers 0 and 1 nearly agree (the side grasp's tie), finger 2 stopped; R2: finger 2 closed,
# the approach free.
R1 = readings([0.1, 0.3, 0.101, 0.298, 0.55, 0.7], [1, 1, 0, 1, 0, 1, 0], 0, approach=0.08)
R2 = readings([0.3, 0.1, 0.0, 0.6, 2.34, 0.815], [0, 1, 1, 1, 0, 0, 0], 1, approach=0.0005)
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
    assert tr.nodes["s_0"]["value"].shape == (5,) and tr.nodes["d_0"]["value"].shape == (5,)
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
    batched = log_prob(pred, R1)
    assert batched.shape == (3, 4)
    assert torch.allclose(batched, loop, rtol=1e-12, atol=1e-10)
    # (G, K, N): K batched readings per grasp against (G, 1, N) predictions
    K = 2
    rk = Readings(torch.stack([R1.joint_angles, R2.joint_angles]).expand(3, K, 6)[:, :, None],
                  torch.stack([R1.pads, R2.pads]).expand(3, K, 7)[:, :, None],
                  torch.stack([R1.approach, R2.approach]).expand(3, K)[:, :, None],
                  torch.stack([R1.stable, R2.stable]).expand(3, K)[:, :, None])
    gkn = log_prob(pred.map(lambda t: t[:, None]), rk)
    assert gkn.shape == (3, K, 4)
    for k, rd in enumerate([R1, R2]):
        expect = torch.stack([log_likelihood(models, g, rd, poses) for g in grasps])
        assert torch.allclose(gkn[:, k], expect, rtol=1e-12, atol=1e-10)
    # dropping the stability term
    no_s = log_prob(pred, R1, include_stable=False)
    s_term = torch.log1p(-pred.stable_prob.clamp(PROB_EPS, 1 - PROB_EPS))  # R1.stable == 0
    assert torch.allclose(no_s + s_term, batched)


def test_bad_inputs_raise():
    models = FakeModels()
    poses = torch.tensor(POSES, dtype=D)
    # Bad readings are refused when the Readings are made, before any model sees them.
    with pytest.raises(ValueError, match="NaN"):
        readings([0.1, float("nan"), 0, 0, 0, 0], [0] * 7, 1)
    with pytest.raises(ValueError, match="NaN"):
        readings([0.1] * 6, [0] * 7, 1, approach=float("inf"))
    with pytest.raises(ValueError, match="joint_angles"):
        readings([0.1] * 5, [0] * 7, 1)
    with pytest.raises(ValueError, match="0 or 1"):
        readings([0.1] * 6, [0.5] * 7, 1)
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


def batch_prediction(tied=False):
    """A batch of 2 predictions: closed_prob includes 0 and 1 (clamped), a finger that really mixes."""
    return Prediction(
        fake_params(tied),
        joint_mean=torch.tensor([[0.1, -0.2, 0.3, 0.0, 2.2, 0.9], [0.0] * 6], dtype=D),
        joint_scale=torch.tensor([0.05, 0.03, 0.05, 0.03, 0.1, 0.15], dtype=D).expand(2, 6),
        closed_prob=torch.tensor([[0.2, 0.5, 0.5], [0.0, 1.0, 0.05]], dtype=D),
        pad_prob=torch.tensor([0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0], dtype=D).expand(2, 7),
        approach_free_prob=torch.tensor([0.3, 0.9], dtype=D),
        approach_mean=torch.tensor([0.05, 0.12], dtype=D),
        approach_scale=torch.tensor([0.01, 0.02], dtype=D),
        stable_prob=torch.tensor([0.4, 0.0], dtype=D),
    )


@pytest.mark.parametrize("tied", [False, True])
def test_reading_log_prob_by_hand_with_clamping(tied):
    pred = batch_prediction(tied)
    # sample 1: finger 0 has closed_prob 0 but reads at its limit, finger 1 has closed_prob 1 but
    # reads stopped: both cost log(1e-6) instead of -inf. Sample 0, finger 2: both branches comparable.
    z = torch.tensor([[0.12, -0.25, 0.121, -0.251, 2.28, 0.86], [2.355, 0.805, 0.1, -0.05, 0.02, 0.3]], dtype=D)
    pads = torch.tensor([1, 0, 1, 0, 1, 0, 0], dtype=D)  # pad 0 (p=0) reads 1
    d = torch.tensor([0.06, 0.001], dtype=D)  # sample 0: the object stopped the hand; sample 1: mostly free
    got = ReadingDistribution(pred, d).log_prob(torch.cat([z, pads.expand(2, 7)], -1))
    for b in range(2):
        hand = reading_lp(z[b].tolist(), pads.tolist(), pred.closed_prob[b].tolist(), pred.joint_mean[b].tolist(),
                          pred.joint_scale[b].tolist(), pred.pad_prob[b].tolist(), tied, d=d[b].item(),
                          free_prob=pred.approach_free_prob[b].item(), approach_mean=pred.approach_mean[b].item(),
                          approach_scale=pred.approach_scale[b].item(), closed_scale=[CLOSED_SCALE] * 6)
        assert got[b].item() == pytest.approx(hand, rel=1e-12)
    assert math.isfinite(got[1].item())


def test_sampler_agrees_with_the_density():
    torch.manual_seed(0)
    pred = batch_prediction(tied=True)
    n = 100_000
    noise = standard_noise((n, 2), pred.params)
    s = sample(pred, noise)
    assert s.joint_angles.shape == (n, 2, 6) and s.pads.shape == (n, 2, 7) and s.approach.shape == (n, 2)
    # closed-regime frequency per (untied) finger, and a closed finger's pads never touch
    near = (s.joint_angles - torch.tensor(CLOSED_MEAN, dtype=D)).abs() < 0.05
    closed = near[..., 0::2] & near[..., 1::2]  # (n, 2, 3); in batch 0 finger 2's stopped mean lies near the limit
    p = pred.closed_prob.clamp(PROB_EPS, 1 - PROB_EPS)
    for f, b in ((0, 0), (0, 1), (2, 1)):
        freq = closed[:, b, f].to(D).mean()
        assert (freq - p[b, f]).abs() <= 5 * (p[b, f] * (1 - p[b, f]) / n).sqrt() + 1e-4
        assert not (s.pads[:, b, 1 + 2 * f:3 + 2 * f].bool() & closed[:, b, f, None]).any()
    # the tie: finger 2 reads finger 1's joints (within tie noise) and pads
    assert ((s.joint_angles[..., 2:4] - s.joint_angles[..., 0:2]).abs() < 10 * TIE_SCALE).all()
    assert torch.equal(s.pads[..., 3:5], s.pads[..., 1:3])
    # the distal joint follows the proximal: regression slope of their residuals ~ rho (finger 0,
    # sample 0, stopped draws only; the t's clipping at 3 leaves the slope within a few percent)
    stopped = ~closed[:, 0, 0]
    e1 = (s.joint_angles[stopped, 0, 0] - 0.1) / 0.05
    e2 = (s.joint_angles[stopped, 0, 1] + 0.2) / 0.03
    keep = e1.abs() < 3
    slope = (e1[keep] * e2[keep]).sum() / (e1[keep] ** 2).sum()
    assert slope.item() == pytest.approx(RHO[0], abs=0.03)
    # the proximal joint follows the approach where the object stopped it: slope ~ beta
    by_object = stopped & (s.approach[:, 0] > 0.01)
    res = (s.approach[by_object, 0] - 0.05) / 0.01
    e1 = (s.joint_angles[by_object, 0, 0] - 0.1) / 0.05
    keep = res.abs() < 3  # (truncating e1 too would bias the slope)
    assert ((res[keep] * e1[keep]).sum() / (res[keep] ** 2).sum()).item() == pytest.approx(BETA[0], abs=0.04)
    # the approach shortfall: histogram against the density integrated over the bins
    edges = torch.linspace(-0.01, 0.2, 43, dtype=D)
    fine = torch.linspace(-0.01, 0.2, 42 * 200 + 1, dtype=D)
    pdf = torch.exp(approach_log_prob(pred.map(lambda t: t[None]), fine[:, None]))  # (F, 2)
    mass = torch.stack([torch.trapezoid(pdf[200 * i:200 * (i + 1) + 1], fine[200 * i:200 * (i + 1) + 1], dim=0) for i in range(42)])
    counts = torch.stack([((s.approach[:, b] >= edges[:-1, None]) & (s.approach[:, b] < edges[1:, None])).sum(1) for b in range(2)], 1)
    assert (counts / n - mass).abs().max() < 0.01


def test_reading_distribution_shapes_and_validation():
    pred = batch_prediction()
    d = ReadingDistribution(pred, torch.tensor([0.05, 0.0], dtype=D))
    assert d.batch_shape == (2,) and d.event_shape == (13,)
    s = d.sample((7,))
    assert s.shape == (7, 2, 13) and s.dtype == D
    assert ((s[..., 6:] == 0) | (s[..., 6:] == 1)).all() and torch.isfinite(s).all()
    assert d.log_prob(s).shape == (7, 2)
    e = d.expand((4, 2))
    assert e.batch_shape == (4, 2) and e.sample().shape == (4, 2, 13)
    assert torch.allclose(e.log_prob(s[0]), d.log_prob(s[0]).expand(4, 2))
    checked = ReadingDistribution(pred, torch.tensor([0.05, 0.0], dtype=D), validate_args=True)
    with pytest.raises(ValueError):
        checked.log_prob(torch.full((13,), float("nan"), dtype=D))
    with pytest.raises(ValueError):
        checked.log_prob(torch.cat([torch.zeros(6, dtype=D), torch.full((7,), 0.5, dtype=D)]))


def test_log_joint_is_differentiable_for_gradient_based_mcmc():
    v = {k: t.clone().requires_grad_(True) for k, t in values_of(POSES).items()}
    log_joint(PRIOR, FakeModels(), [], v).sum().backward()
    assert v["x"].grad.tolist() == pytest.approx([-(p[0] - 0.0) / 0.02**2 for p in POSES])
    v["x"].grad = None
    log_joint(PRIOR, FakeModels(), ATTEMPTS, v).sum().backward()
    assert torch.isfinite(v["x"].grad).all() and torch.isfinite(v["theta"].grad).all()
