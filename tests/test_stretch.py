"""The likelihood stretched along the hand frame's axes about its peak (``probgrasp.stretch``)."""

import math

import pytest
import torch

from probgrasp import model as gm
from probgrasp import sensing, stretch
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.gp.checkpoint import CheckpointError, load_models
from probgrasp.gp.prediction import Readings
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import large_uncertainty

GRASP = Grasp(0.0, 0.0, 0.3)
TRUTH = torch.tensor([0.01, 0.012, 0.2], dtype=torch.float64)  # relative pose the readings come from


def set_stretch(models, value):
    for type_models in models.types.values():
        if value is None:
            type_models.constants.pop("stretch", None)
        else:
            type_models.constants["stretch"] = torch.tensor(value, dtype=torch.float64)
        type_models.refresh()


@pytest.fixture(scope="module")
def box():
    return load_models("box")


def readings_at(models, r: torch.Tensor, seed: int) -> Readings:
    pred = models.predict(r[None], "side", gm.LIKELIHOOD_HEADS)
    return sensing.sample(pred, sensing.standard_noise((), pred.params, torch.Generator().manual_seed(seed))).map(lambda t: t[0])


def world_poses(relative: torch.Tensor) -> torch.Tensor:
    """World poses ``(M, 3)`` whose pose relative to ``GRASP`` is ``relative (M, 3)``."""
    return GRASP.pose.compose(Pose2D.from_tensor(relative)).as_tensor()


def test_find_peak_finds_a_known_maximum():
    centre = torch.tensor([0.031, -0.047, 2.5], dtype=torch.float64)

    def log_lik(r):  # sharp along y, periodic in the heading with a half turn
        d = r - centre
        return -0.5 * ((d[:, 0] / 0.004) ** 2 + (d[:, 1] / 0.001) ** 2) + 50 * torch.cos(2 * d[:, 2])

    peak = stretch.find_peak(log_lik, symmetry=2)
    assert abs(float(peak[0] - centre[0])) < 2e-4 and abs(float(peak[1] - centre[1])) < 5e-5
    assert abs(float(torch.remainder(peak[2] - centre[2] + math.pi / 2, math.pi) - math.pi / 2)) < 0.02  # modulo the half turn
    assert -math.pi / 2 < float(peak[2]) <= math.pi / 2
    assert torch.equal(peak, stretch.find_peak(log_lik, symmetry=2))  # deterministic


def test_stretch_about_widens_each_axis_by_its_factor():
    peak = torch.tensor([0.01, 0.02, 0.1], dtype=torch.float64)
    r = torch.tensor([[0.03, 0.0, 0.1 + math.pi - 0.2], [0.01, 0.02, 0.1]], dtype=torch.float64)
    out = stretch.stretch_about(r, peak, torch.tensor([2.0, 4.0, 2.0], dtype=torch.float64), symmetry=1)
    torch.testing.assert_close(out[0, :2], torch.tensor([0.02, 0.015], dtype=torch.float64))
    assert abs(float(out[0, 2]) - (0.1 + (math.pi - 0.2) / 2)) < 1e-12
    torch.testing.assert_close(out[1], peak)  # the peak stays
    # the heading difference is taken modulo the symmetry: a box's half turn is no difference
    out = stretch.stretch_about(peak[None] + torch.tensor([[0.0, 0.0, math.pi]], dtype=torch.float64), peak,
                                torch.full((3,), 2.0, dtype=torch.float64), symmetry=2)
    torch.testing.assert_close(out[0], peak)


def test_model_reads_the_likelihood_at_the_stretched_poses(box):
    z = readings_at(box, TRUTH, seed=3)
    assert bool(z.pads.any())
    offsets = torch.linspace(-0.01, 0.01, 9, dtype=torch.float64)
    try:
        set_stretch(box, None)
        key_peak = stretch.find_peak(lambda q: sensing.log_prob(box.predict(q, "side", gm.LIKELIHOOD_HEADS), z), box.symmetry)
        along_y = key_peak + offsets[:, None] * torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        plain = gm.log_likelihood(box, GRASP, z, world_poses(along_y))
        set_stretch(box, [1.0, 1.0, 1.0])
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, z, world_poses(along_y)), plain)
        set_stretch(box, [1.0, 2.0, 1.0])
        twice_as_far = key_peak + 2 * offsets[:, None] * torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        # the likelihood 2 d from the peak along y is the unstretched one's at d
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, z, world_poses(twice_as_far)), plain)
    finally:
        set_stretch(box, None)


def test_a_peak_is_searched_once_per_readings_until_forgotten(box):
    z, other = readings_at(box, TRUTH, seed=3), readings_at(box, TRUTH, seed=4)
    particles = world_poses(torch.zeros(5, 3, dtype=torch.float64))
    try:
        set_stretch(box, [1.0, 2.0, 1.0])
        gm.forget_peaks(box)
        for readings in (z, z, other):
            gm.log_likelihood(box, GRASP, readings, particles)
        assert len(gm._PEAKS[box]) == 2  # the same readings again reuse their peak
        gm.forget_peaks(box)
        assert box not in gm._PEAKS
    finally:
        set_stretch(box, None)


def test_a_miss_is_not_stretched(box):
    far = torch.tensor([0.11, 0.11, 0.0], dtype=torch.float64)
    z = readings_at(box, far, seed=0)
    z = Readings(z.joint_angles, torch.zeros_like(z.pads), z.approach, torch.zeros_like(z.stable))
    particles = world_poses(torch.randn(20, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(4)) * 0.03)
    try:
        set_stretch(box, None)
        plain = gm.log_likelihood(box, GRASP, z, particles)
        set_stretch(box, [1.0, 3.0, 1.0])
        torch.testing.assert_close(gm.log_likelihood(box, GRASP, z, particles), plain)
    finally:
        set_stretch(box, None)


def test_stretched_belief_is_wider_along_the_stretched_axis(box):
    """The update, the MCMC moves and the replay score one function: a stretched y widens the
    posterior's spread across the approach after a grasp that touched."""
    z = readings_at(box, TRUTH, seed=5)
    spreads = {}
    try:
        for value in (None, [1.0, 2.0, 1.0]):
            set_stretch(box, value)
            belief = ParticleBelief.from_prior(large_uncertainty(), 600, seed=0, models=box, config=BeliefConfig())
            belief.update(GRASP, z)
            cov = belief.covariance()
            c, s = math.cos(GRASP.psi), math.sin(GRASP.psi)
            lateral = torch.tensor([-s, c], dtype=torch.float64)
            spreads[value is None] = float(lateral @ cov[:2, :2] @ lateral) ** 0.5
    finally:
        set_stretch(box, None)
    assert spreads[False] > 1.5 * spreads[True]


def test_checkpoint_refuses_a_bad_stretch(tmp_path, box):
    from probgrasp.gp.checkpoint import checkpoint_path, save_models

    models = load_models("box")
    models.types["side"].constants["stretch"] = torch.tensor([1.0, -2.0, 1.0], dtype=torch.float64)
    path = tmp_path / "box" / "models.pt"
    path.parent.mkdir()
    import shutil

    for f in checkpoint_path("box").parent.glob("data_*.npz"):
        shutil.copy(f, path.parent / f.name)
    save_models(models, path, {k: v for k, v in models.metadata.items()
                               if k not in ("kind", "format_version", "object", "grasp_types", "checkpoint_file", "checkpoint_sha256",
                                            "object_fingerprint", "hand_fingerprint")})
    with pytest.raises(CheckpointError, match="stretch"):
        load_models(path, expected_object="box")


def test_a_stretch_per_outcome_reads_each_touch_with_its_row(tmp_path, box):
    """A ``(2, 3)`` stretch: a touch whose shake test failed is read with the first row, one that
    held with the second, each as the ``(3,)`` stretch of that row would read it; it survives a
    checkpoint round trip."""
    z = readings_at(box, TRUTH, seed=3)
    assert bool(z.pads.any())
    outcomes = {held: Readings(z.joint_angles, z.pads, z.approach, torch.full_like(z.stable, float(held))) for held in (False, True)}
    particles = world_poses(TRUTH + torch.randn(30, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.01)
    rows = {False: [1.0, 1.0, 1.0], True: [1.0, 2.5, 1.0]}
    try:
        expected = {}
        for held, row in rows.items():
            set_stretch(box, row)
            expected[held] = gm.log_likelihood(box, GRASP, outcomes[held], particles)
        set_stretch(box, [rows[False], rows[True]])
        for held in rows:
            torch.testing.assert_close(gm.log_likelihood(box, GRASP, outcomes[held], particles), expected[held])
        set_stretch(box, None)
        assert not torch.allclose(gm.log_likelihood(box, GRASP, outcomes[True], particles), expected[True])  # the held row does stretch

        from experiments.stretch_by_coverage import set_stretch as set_fitted
        from probgrasp.gp.checkpoint import resave_models

        import shutil

        from probgrasp.gp.checkpoint import checkpoint_path

        (tmp_path / "box").mkdir()
        for f in checkpoint_path("box").parent.glob("data_*.npz"):
            shutil.copy(f, tmp_path / "box" / f.name)
        models = load_models("box")
        set_fitted(models, {t: {"failed": rows[False], "held": rows[True]} for t in models.types})
        loaded = load_models(resave_models(models, tmp_path / "box" / "models.pt", dict(models.metadata)), expected_object="box")
        assert loaded.stretch("side").tolist() == [rows[False], rows[True]]
    finally:
        set_stretch(box, None)
