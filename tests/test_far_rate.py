"""A second learning rate for attempts whose likelihood peaks far from the hand's centre
(``SensorParams.temperature_far``, ``probgrasp.model.attempt_rate``)."""

import shutil

import pytest
import torch

from probgrasp import model as gm
from probgrasp import sensing
from probgrasp.gp.checkpoint import CheckpointError, checkpoint_path, load_models, resave_models
from probgrasp.gp.prediction import Readings
from probgrasp.gp import tempering
from probgrasp.gp.tempering import estimate_far_temperature, sandwich_temperature, score_and_curvature, site_log_liks
from probgrasp.gp.training import fit_temperature, held_out_peaks, split
from probgrasp.gp.dataset import GraspDataset
from probgrasp.pose import Grasp, Pose2D

GRASP = Grasp(0.0, 0.0, 0.3)
NEAR = torch.tensor([0.004, 0.003, 0.2], dtype=torch.float64)  # relative poses the readings come from
FAR = torch.tensor([0.045, 0.02, 0.2], dtype=torch.float64)


@pytest.fixture(scope="module")
def box():
    return load_models("box")


def set_far(models, far, knee):
    for type_models in models.types.values():
        for key, value in (("temperature_far", far), ("temperature_knee", knee)):
            if value is None:
                type_models.constants.pop(key, None)
            else:
                type_models.constants[key] = torch.tensor(value, dtype=torch.float64)
        type_models.refresh()


def touching_readings(models, r: torch.Tensor) -> Readings:
    pred = models.predict(r[None], "side", gm.LIKELIHOOD_HEADS)
    for seed in range(50):
        z = sensing.sample(pred, sensing.standard_noise((), pred.params, torch.Generator().manual_seed(seed))).map(lambda t: t[0])
        if bool(z.pads.any()):
            return z
    raise AssertionError("no touching readings drawn")


def test_each_touch_counts_with_the_rate_of_its_peak(box):
    """Beyond the knee the log-likelihood is the untempered one times the far rate, inside it
    times the type's rate; a miss keeps the type's rate however far it lies."""
    particles = GRASP.pose.compose(Pose2D.from_tensor(torch.randn(25, 3, dtype=torch.float64,
                                                                  generator=torch.Generator().manual_seed(2)) * 0.02)).as_tensor()
    first, second = touching_readings(box, NEAR), touching_readings(box, FAR)
    peaks = [float(gm.readings_peak(box, "side", z)[:2].norm()) for z in (first, second)]
    assert abs(peaks[0] - peaks[1]) > 1e-3
    near, far = (first, second) if peaks[0] < peaks[1] else (second, first)
    knee = sum(peaks) / 2  # between the two readings' peaks
    miss = Readings(far.joint_angles, torch.zeros_like(far.pads), far.approach, torch.zeros_like(far.stable))
    base = float(sensing.learning_rate(box.types["side"].params))
    untempered = {name: gm.log_likelihood(box, GRASP, z, particles) / base for name, z in (("near", near), ("far", far), ("miss", miss))}
    try:
        set_far(box, 0.3, knee)
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, far, particles), 0.3 * untempered["far"])
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, near, particles), base * untempered["near"])
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, miss, particles), base * untempered["miss"])
        assert gm.attempt_rate(box, "side", None, box.types["side"].params) == base  # unobserved: the type's rate
    finally:
        set_far(box, None, None)


def test_a_far_touch_counts_with_the_rate_of_its_outcome(box):
    """With one far rate per outcome (``(2,)``, ``STRETCH_OUTCOMES``) a far touch whose shake
    test failed counts with the first, one that held with the second."""
    particles = GRASP.pose.compose(Pose2D.from_tensor(torch.randn(25, 3, dtype=torch.float64,
                                                                  generator=torch.Generator().manual_seed(3)) * 0.02)).as_tensor()
    z = touching_readings(box, FAR)
    failed, held = (Readings(z.joint_angles, z.pads, z.approach, torch.tensor(v, dtype=z.stable.dtype)) for v in (0.0, 1.0))
    base = float(sensing.learning_rate(box.types["side"].params))
    untempered = {name: gm.log_likelihood(box, GRASP, r, particles) / base for name, r in (("failed", failed), ("held", held))}
    try:
        set_far(box, [0.3, 0.7], 1e-9)  # every touch is far
        assert float(gm.attempt_rate(box, "side", failed, box.types["side"].params)) == pytest.approx(0.3)
        assert float(gm.attempt_rate(box, "side", held, box.types["side"].params)) == pytest.approx(0.7)
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, failed, particles), 0.3 * untempered["failed"])
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, held, particles), 0.7 * untempered["held"])
    finally:
        set_far(box, None, None)


def test_the_far_rate_is_the_sandwich_of_the_far_touches(box, monkeypatch):
    """``estimate_far_temperature`` splits held-out grasps at the knee by their peaks and takes
    each side's sandwich (by outcome: each outcome's far touches', or with too few of them the
    far touches' pooled); ``fit_temperature`` stores both rates and the knee, and refitting
    without a knee removes them."""
    meta = box.metadata
    data = GraspDataset.load(checkpoint_path("box").parent / meta["data"]["side"]["file"])
    held = split(data, int(meta.get("seed", 0)))[1].subset(slice(0, 120))
    type_models = box.types["side"]
    peaks = held_out_peaks(type_models, held)
    touched = torch.as_tensor(held.pads).bool().any(1)
    assert torch.isnan(peaks[~touched]).all() and not torch.isnan(peaks[touched]).any()
    distance = peaks[touched, :2].norm(dim=1)
    knee = float(distance.quantile(0.4))
    report = estimate_far_temperature(type_models, held, peaks, knee)
    log_lik = site_log_liks(type_models, held.readings(), type_models.symmetry)
    grad, hess = score_and_curvature(lambda r: log_lik(r)["all"], torch.as_tensor(held.relative, dtype=torch.float64), (0, 1, 2))
    far = touched & (peaks[:, :2].norm(dim=1) >= knee)
    assert report["far_grasps"] == int(far.sum()) > 0
    pooled = sandwich_temperature(grad[far], hess[far])["unclamped"]
    assert report["unclamped_far"] == pytest.approx(pooled)
    assert report["unclamped"] == pytest.approx(sandwich_temperature(grad[~far], hess[~far])["unclamped"])
    stable = torch.as_tensor(held.stable) > 0.5
    cells = [far & ~stable, far & stable]  # STRETCH_OUTCOMES: failed, held
    counts = [int(c.sum()) for c in cells]
    assert min(counts) >= 3
    monkeypatch.setattr(tempering, "MIN_FAR_GRASPS", min(counts))  # each outcome its own sandwich
    report = estimate_far_temperature(type_models, held, peaks, knee, by_outcome=True)
    assert report["unclamped_far_pooled"] == pytest.approx(pooled)
    assert report["unclamped_far"] == pytest.approx([sandwich_temperature(grad[c], hess[c])["unclamped"] for c in cells])
    monkeypatch.setattr(tempering, "MIN_FAR_GRASPS", max(counts) + 1)  # too few of each: the pooled rate for both
    report = estimate_far_temperature(type_models, held, peaks, knee, by_outcome=True)
    assert report["unclamped_far"] == pytest.approx([pooled, pooled])
    monkeypatch.undo()
    with pytest.raises(ValueError, match="far rate needs"):
        estimate_far_temperature(type_models, held, peaks, 1.0)

    models = load_models("box")
    fitted = fit_temperature(models.types["side"], held, far_knee=knee)
    params = models.types["side"].params
    assert float(params.temperature_far) == pytest.approx(fitted["temperature_far"])
    assert float(params.temperature_knee) == pytest.approx(knee)
    fitted = fit_temperature(models.types["side"], held, far_knee=knee, far_by_outcome=True)
    assert len(fitted["temperature_far"]) == 2
    assert models.types["side"].params.temperature_far.tolist() == pytest.approx(fitted["temperature_far"])
    fit_temperature(models.types["side"], held)
    assert models.types["side"].params.temperature_far is None and models.types["side"].params.temperature_knee is None


def test_a_checkpoint_keeps_the_far_rate_and_refuses_half_of_it(tmp_path):
    (tmp_path / "box").mkdir()
    for f in checkpoint_path("box").parent.glob("data_*.npz"):
        shutil.copy(f, tmp_path / "box" / f.name)
    models = load_models("box")
    set_far(models, 0.6, 0.02)
    loaded = load_models(resave_models(models, tmp_path / "box" / "models.pt", dict(models.metadata)), expected_object="box")
    assert float(loaded.types["side"].params.temperature_far) == pytest.approx(0.6)
    assert float(loaded.types["top"].params.temperature_knee) == pytest.approx(0.02)
    set_far(models, [0.4, 0.8], 0.02)
    loaded = load_models(resave_models(models, tmp_path / "box" / "models.pt", dict(models.metadata)), expected_object="box")
    assert loaded.types["side"].params.temperature_far.tolist() == pytest.approx([0.4, 0.8])
    set_far(models, [0.4, 0.8, 0.9], 0.02)
    resave_models(models, tmp_path / "box" / "models.pt", dict(models.metadata))
    with pytest.raises(CheckpointError, match="scalar or"):
        load_models(tmp_path / "box" / "models.pt", expected_object="box")
    set_far(models, 0.6, 0.02)
    models.types["side"].constants.pop("temperature_knee")
    resave_models(models, tmp_path / "box" / "models.pt", dict(models.metadata))
    with pytest.raises(CheckpointError, match="without the other"):
        load_models(tmp_path / "box" / "models.pt", expected_object="box")
