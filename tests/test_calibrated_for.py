"""What models are calibrated for: the near rate above 1 where the sandwich says so
(``train_models --unclamp-near``), and the belief the rates were calibrated under (the sidecar's
``belief``, ``LearnedGraspModels.bridged``), which a default ``BeliefConfig`` follows."""

import json
import shutil

import pytest
import torch

from experiments import train_models
from probgrasp.gp.checkpoint import CheckpointError, checkpoint_path, load_models
from probgrasp.gp.dataset import GraspDataset
from probgrasp.gp.tempering import sandwich_interval, sandwich_temperature
from probgrasp.gp.training import fit_temperature, refit_constants, split
from probgrasp.identity import ObjectModels


def test_the_sandwich_sharpens_only_when_unclamped():
    """Scores that vary half as much as the curvature says: ``w = p / tr(H^-1 J) = 4``."""
    grad = torch.randn(4000, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 0.5
    hess = -torch.eye(2, dtype=torch.float64).expand(4000, 2, 2)
    w = sandwich_temperature(grad, hess, max_rate=float("inf"))
    assert w["temperature"] == w["unclamped"] == pytest.approx(4.0, rel=0.1)
    assert sandwich_temperature(grad, hess)["temperature"] == 1.0
    lo, hi = sandwich_interval(grad, hess)
    assert lo < w["unclamped"] < hi and hi - lo < 0.5  # the bootstrap's spread of w from 4000 grasps
    lo_few, hi_few = sandwich_interval(grad[:200], hess[:200])
    assert hi_few - lo_few > 2 * (hi - lo)  # and from 200, wider


def test_an_unclamped_near_rate_is_the_sandwich_and_the_far_rate_stays():
    """The cylinder's side touches within 2 cm: their sandwich exceeds 1 (its shipped rate);
    unclamped the models carry it, clamped they carry 1; the far rate is the same either way."""
    models = load_models("cylinder")
    data = GraspDataset.load(checkpoint_path("cylinder").parent / models.metadata["data"]["side"]["file"])
    held = split(data, int(models.metadata.get("seed", 0)))[1].subset(slice(0, 150))
    side = models.types["side"]
    clamped = fit_temperature(side, held, far_knee=0.02)
    assert clamped["unclamped"] > 1.0 and clamped["temperature"] == 1.0 and float(side.params.temperature) == 1.0
    unclamped = fit_temperature(side, held, far_knee=0.02, unclamped_near=True)
    assert unclamped["temperature"] == pytest.approx(clamped["unclamped"])
    assert float(side.params.temperature) == pytest.approx(clamped["unclamped"])
    assert unclamped["temperature_far"] == pytest.approx(clamped["temperature_far"]) and clamped["temperature_far"] < 1.0


def test_the_shipped_models_say_which_belief_they_were_calibrated_for():
    box, cylinder, mug = (load_models(name) for name in ("box", "cylinder", "mug"))
    assert (box.bridged, cylinder.bridged, mug.bridged) == (False, True, False)
    assert ObjectModels([cylinder]).bridged and not ObjectModels([box, cylinder]).bridged
    side = cylinder.metadata["tempering"]["side"]["unclamped"]
    assert float(cylinder.types["side"].params.temperature) == pytest.approx(side) and side > 1.0
    assert float(cylinder.types["top"].params.temperature) == 1.0


def test_a_refit_records_the_belief_and_a_bad_entry_is_refused(tmp_path):
    """``--bridged`` writes the sidecar's ``belief`` and its command; a refit without it drops
    them; a sidecar whose ``belief`` is not ``{"bridging": bool}`` is refused on loading."""
    shutil.copytree(checkpoint_path("box").parent, tmp_path / "box")
    path = tmp_path / "box" / "models.pt"
    refit_constants(path, progress=False, bridged=True)
    loaded = load_models(path, expected_object="box")
    assert loaded.bridged and loaded.metadata["constants_command"].endswith("--refit-constants --bridged")
    refit_constants(path, progress=False)
    assert not load_models(path, expected_object="box").bridged and "belief" not in json.loads(path.with_suffix(".json").read_text())
    for bad in ({"bridging": "yes"}, {"bridging": True, "particles": 9}, [True]):
        sidecar = json.loads(path.with_suffix(".json").read_text())
        path.with_suffix(".json").write_text(json.dumps({**sidecar, "belief": bad}))
        with pytest.raises(CheckpointError, match="'belief' must be"):
            load_models(path, expected_object="box")


def test_unclamp_near_names_known_grasp_types(capsys):
    with pytest.raises(SystemExit):
        train_models.main(["--object", "box", "--refit-constants", "--unclamp-near", "front"])
    assert "front not among the grasp types" in capsys.readouterr().err
