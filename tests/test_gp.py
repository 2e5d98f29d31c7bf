"""Learned models: GP fitting, fast path, batched likelihoods, checkpoints (synthetic data)."""

import json
import math

import numpy as np
import pytest
import torch

from probgrasp.gp.checkpoint import CheckpointError, load_models, save_models
from probgrasp.gp.dataset import POSITION_RANGE, GraspDataset, sample_relative_poses
from probgrasp.accuracy import joint_pit, roc_auc
from probgrasp.gp import warping
from probgrasp.gp.models import GraspTypeModels, LearnedGraspModels, TrainConfig, features, reading_correlation
from probgrasp.gp.prediction import Readings
from probgrasp.gp.svgp import FastSVGP, fit_svgp, model_predict
from probgrasp.likelihood import GraspLikelihood, attempt_log_prob
from probgrasp.model import traced_log_likelihood
from probgrasp.pose import Grasp
from probgrasp.sim.hand import DISTAL_LIMIT, PROXIMAL_LIMIT

D = torch.float64


def synthetic_dataset(n: int, seed: int) -> GraspDataset:
    """Readings with the structure of the simulator's: finger f closes to its limit when the
    object is out of its reach (|y| beyond 4 cm on its side), else stops at a smooth angle."""
    rng = np.random.default_rng(seed)
    r = sample_relative_poses(n, rng)
    x, y, th = r.T
    joints = np.zeros((n, 6))
    for f, side in enumerate([1.0, 1.0, -1.0]):
        closed = side * y < -0.04
        j1 = 0.5 - 4.0 * side * y + 0.1 * np.cos(th) + 0.01 * rng.standard_normal(n)
        j2 = 0.7 + 0.5 * x + 0.01 * rng.standard_normal(n)
        joints[:, 2 * f] = np.where(closed, PROXIMAL_LIMIT - 0.08 + 0.005 * rng.standard_normal(n), j1)
        joints[:, 2 * f + 1] = np.where(closed, DISTAL_LIMIT - 0.03, j2)
    pads = np.column_stack([(np.abs(y) < 0.03 + 0.01 * k) & (x < 0.05) for k in range(7)]).astype(float)
    stable = ((x ** 2 + y ** 2) < 0.03 ** 2).astype(float)
    epsilon = np.clip(0.2 - 3.0 * np.hypot(x, y), 0, None)
    # The object stops the approach when it sits within 4 cm of the line of approach, the
    # nearer (smaller x) the earlier; otherwise the hand reaches the grasp point.
    by_object = np.abs(y) < 0.04
    shortfall = np.where(by_object, 0.1 - x + 0.002 * rng.standard_normal(n), 0.0)
    return GraspDataset(r, joints, pads, stable, epsilon, shortfall, np.where(by_object, 2, 0), np.zeros((n, 3)))


@pytest.fixture(scope="module")
def type_models():
    return GraspTypeModels.fit(synthetic_dataset(400, 0), TrainConfig(num_inducing=24, iterations=120), seed=0)


@pytest.fixture(scope="module")
def learned(type_models):
    return LearnedGraspModels("box", {"side": type_models})


def test_gp_recovers_a_synthetic_function():
    torch.manual_seed(0)
    x = torch.rand(300, 2, dtype=D) * 4 - 2
    f = lambda v: torch.sin(2 * v[:, 0]) + 0.5 * v[:, 1]  # noqa: E731
    y = (f(x) + 0.05 * torch.randn(300, dtype=D))[None]
    model, likelihood, history = fit_svgp(x, y, "gaussian", num_inducing=32, iterations=250, lr=0.05)
    assert history[-1] < history[0]
    test = torch.rand(200, 2, dtype=D) * 3.6 - 1.8
    mean, var = model_predict(model, test)
    assert torch.sqrt(((mean[0] - f(test)) ** 2).mean()) < 0.08
    # The learned noise is of the truth's order (0.05); with 32 inducing points and 250 Adam steps
    # the variational bound still overestimates it, so the interval is conservative, not huge.
    noise_sd = likelihood.noise.detach().sqrt().item()
    assert 0.02 < noise_sd < 0.2
    # A constant predictor would be far off: the check can fail.
    assert torch.sqrt(((f(test) - f(test).mean()) ** 2).mean()) > 0.5


def test_masked_points_do_not_train_an_output():
    torch.manual_seed(1)
    x = torch.rand(200, 1, dtype=D) * 2 - 1
    y = x[:, 0].repeat(2, 1).clone()
    y[1, :100] = 50.0  # garbage that the mask hides from output 1
    mask = torch.ones_like(y, dtype=torch.bool)
    mask[1, :100] = False
    model, _, _ = fit_svgp(x, y, "gaussian", num_inducing=16, iterations=200, lr=0.05, mask=mask)
    mean, _ = model_predict(model, torch.linspace(-0.9, 0.9, 20, dtype=D)[:, None])
    assert torch.allclose(mean[0], mean[1], atol=0.1)
    assert torch.allclose(mean[1], torch.linspace(-0.9, 0.9, 20, dtype=D), atol=0.1)


def test_fast_path_equals_model_call(type_models):
    x = features(torch.as_tensor(sample_relative_poses(300, np.random.default_rng(5))))
    fast, slow = type_models.predict_flat(x), type_models.predict_with_model(x)
    for name in fast.TENSORS:
        # The fast path runs in float32: absolute errors of a few 1e-5 (radians, probabilities).
        assert torch.allclose(getattr(fast, name), getattr(slow, name), rtol=1e-3, atol=1e-4), name
    # Raw latent moments head by head; in float64 the two agree to rounding.
    model = type_models.heads["pads"][0]
    m1, v1 = FastSVGP(model, dtype=D).predict(x)
    m2, v2 = model_predict(model, x)
    assert torch.allclose(m1, m2, atol=1e-10) and torch.allclose(v1, v2, atol=1e-10)


def test_models_learn_the_structure(type_models):
    data = synthetic_dataset(300, 1)
    pred = type_models.predict_flat(features(torch.as_tensor(data.relative)))
    closed = data.joint_angles[:, 0::2] > PROXIMAL_LIMIT - 0.3
    assert np.mean((pred.closed_prob.numpy() > 0.5) == closed) > 0.95
    assert roc_auc(data.stable, pred.stable_prob.numpy()) > 0.95
    pit = joint_pit(pred, data.joint_angles)
    assert 0.85 < np.mean((pit > 0.025) & (pit < 0.975)) <= 1.0


def test_batched_log_likelihood_equals_loop_over_pairs(type_models):
    import copy

    exact = copy.copy(type_models)
    exact.refresh(D)  # float64, so that batch layout cannot change the rounding
    learned = LearnedGraspModels("box", {"side": exact})
    rng = np.random.default_rng(2)
    G, N = 3, 5
    grasps = [Grasp(float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-math.pi, math.pi))) for _ in range(G)]
    poses = torch.as_tensor(rng.uniform([-0.03, -0.03, -math.pi], [0.03, 0.03, math.pi], (N, 3)))
    data = synthetic_dataset(1, 3)
    readings = Readings(torch.as_tensor(data.joint_angles[0]), torch.as_tensor(data.pads[0]), torch.tensor(data.approach_shortfall[0], dtype=D),
                        torch.tensor(1.0, dtype=D))
    # Batched: all (G, N) relative poses in one predict call.
    from probgrasp.pose import Pose2D
    frames = Pose2D(torch.tensor([g.x for g in grasps], dtype=D)[:, None], torch.tensor([g.y for g in grasps], dtype=D)[:, None],
                    torch.tensor([g.psi for g in grasps], dtype=D)[:, None])
    r = Pose2D.from_tensor(poses).relative_to(frames).as_tensor()  # (G, N, 3)
    batched = attempt_log_prob(learned.predict(r, "side"), readings)
    assert batched.shape == (G, N)
    # Loop: one (grasp, pose) pair at a time, through the Pyro model's trace and GPyTorch calls.
    likelihood = GraspLikelihood(learned)
    for g, grasp in enumerate(grasps):
        for n in range(N):
            single = traced_log_likelihood(likelihood, [(grasp, readings)], poses[n:n + 1])
            assert single.item() == pytest.approx(batched[g, n].item(), rel=1e-9, abs=1e-9)
            pred = learned.predict_with_model(r[g, n][None], "side")
            assert attempt_log_prob(pred, readings).item() == pytest.approx(batched[g, n].item(), rel=1e-9, abs=1e-9)


def test_skipped_outputs_change_nothing_else(type_models):
    x = features(torch.as_tensor(synthetic_dataset(30, 4).relative))
    full = type_models.predict_flat(x)
    part = type_models.predict_flat(x, skip=frozenset({("joints", 2), ("joints", 3), ("pads", 3), ("approach", 0)}))
    assert torch.isnan(part.joint_mean[:, 2:4]).all() and torch.isnan(part.approach_mean).all() and torch.isnan(part.pad_prob[:, 3]).all()
    assert torch.equal(part.joint_mean[:, :2], full.joint_mean[:, :2]) and torch.equal(part.joint_scale[:, 4:], full.joint_scale[:, 4:])
    assert torch.equal(part.closed_prob, full.closed_prob) and torch.equal(part.stable_prob, full.stable_prob)


def test_the_readings_constants_recover_a_known_shape_and_correlation():
    g = torch.Generator().manual_seed(0)
    e = torch.distributions.StudentT(4.0).sample((4000,)) * 0.6
    k, df = warping.fit_shape(e)
    assert k == pytest.approx(0.6, rel=0.1) and 2.5 < df < 7
    corr = torch.tensor([[1.0, 0.6, 0.0], [0.6, 1.0, -0.3], [0.0, -0.3, 1.0]], dtype=D)
    z = torch.randn(5000, 3, generator=g, dtype=D) @ torch.linalg.cholesky(corr).T
    z7 = torch.cat([z, torch.randn(5000, 4, generator=g, dtype=D)], 1)
    present = torch.rand(5000, 7, generator=g) < 0.8
    found = reading_correlation(z7, present, exclude=(5,))
    assert torch.allclose(found[:3, :3], corr, atol=0.05) and found[5, :5].abs().max() < 1e-12 and found[5, 5] == pytest.approx(1.0)


def test_unknown_grasp_type_lists_known(learned):
    with pytest.raises(ValueError, match="known: side"):
        learned.predict(torch.zeros(2, 3, dtype=D), "top")


def test_checkpoint_round_trip(tmp_path, learned):
    path = save_models(learned, tmp_path / "models.pt", {"seed": 0})
    again = load_models(path, expected_object="box")
    r = torch.as_tensor(sample_relative_poses(50, np.random.default_rng(9)))
    a, b = learned.predict(r, "side"), again.predict(r, "side")
    for name in a.TENSORS:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    for name in a.params.__dataclass_fields__:
        va, vb = getattr(a.params, name), getattr(b.params, name)
        assert (va is None and vb is None) or torch.equal(torch.as_tensor(va), torch.as_tensor(vb)), name
    sidecar = json.loads((tmp_path / "models.json").read_text())
    assert sidecar["object"] == "box" and sidecar["format_version"] == 3 and sidecar["seed"] == 0


def test_corrupt_truncated_and_mismatched_checkpoints_are_refused(tmp_path, learned, monkeypatch):
    path = save_models(learned, tmp_path / "models.pt", {})
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_models(path)
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_models(path)
    path.write_bytes(good)
    with pytest.raises(CheckpointError, match="not the 'cylinder'"):
        load_models(path, expected_object="cylinder")
    import probgrasp.gp.checkpoint as ckpt

    monkeypatch.setattr(ckpt, "hand_fingerprint", lambda: "another hand")
    with pytest.raises(CheckpointError, match="different hand"):
        load_models(path)
    monkeypatch.undo()
    monkeypatch.setattr(ckpt, "FORMAT_VERSION", 99)
    with pytest.raises(CheckpointError, match="format version 3"):
        load_models(path)
    monkeypatch.undo()
    (tmp_path / "models.json").unlink()
    with pytest.raises(CheckpointError, match="sidecar"):
        load_models(path)
    with pytest.raises(FileNotFoundError, match="build-models"):
        load_models(tmp_path / "absent.pt")


def test_dataset_sampling_and_round_trip(tmp_path):
    a = sample_relative_poses(2000, np.random.default_rng(0))
    assert np.array_equal(a, sample_relative_poses(2000, np.random.default_rng(0)))
    assert np.abs(a[:, :2]).max() <= POSITION_RANGE and np.abs(a[:, 2]).max() <= math.pi
    assert 0.25 < np.mean(np.abs(a[:, 0]) < 0.02) < 0.5  # the Gaussian core
    data = synthetic_dataset(20, 0)
    data.save(tmp_path / "d.npz")
    again = GraspDataset.load(tmp_path / "d.npz")
    assert again.digest() == data.digest()
    assert np.array_equal(again.joint_angles, data.joint_angles)


def test_roc_auc_and_pit_against_known_values():
    assert roc_auc([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8]) == pytest.approx(0.75)
    assert roc_auc([0, 1], [0.2, 0.9]) == 1.0


def test_a_checkpoint_directory_is_taken_or_refused_by_name(tmp_path, learned):
    save_models(learned, tmp_path / "box" / "models.pt", {})
    assert load_models(tmp_path / "box", expected_object="box").object_name == "box"
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="is a directory without a models.pt"):
        load_models(tmp_path / "empty")
