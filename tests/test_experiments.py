"""Every experiment module end to end with tiny arguments, and the calibration summaries by hand."""

import json

import numpy as np
import pytest
import torch

from experiments import belief_accuracy, benchmark_belief, benchmark_planning, calibration, model_accuracy
from probgrasp.coverage import band_summary, coverage_by_approach, coverage_rows, wilson
from simulators import SIMULATOR, needs_pybullet


@needs_pybullet  # the shipped models against the simulator they were learned in
def test_model_accuracy_tiny(tmp_path):
    report = model_accuracy.main(["--object", "box", "--grasps", "20", "--seed", "3", "--out", str(tmp_path), "--workers", "1",
                                  "--curve-type", ""])
    saved = json.loads((tmp_path / "accuracy.json").read_text())
    for key in ("object", "grasps", "seed", "shake_auc", "shake_accuracy", "shake_brier", "epsilon_r2", "epsilon_rmse", "joint_rmse",
                "joint_coverage95", "pad_accuracy", "nlpd"):
        assert key in saved
    assert saved["grasps"] == 20 and report["object"] == "box"
    structure = saved["per_type"]["side"]["structure"]
    assert set(structure) >= {"as_trained", "independent_readings", "no_tie", "independent"}


@needs_pybullet  # the shipped models against the simulator they were learned in
def test_belief_accuracy_tiny(tmp_path):
    belief_accuracy.main(["--out", str(tmp_path), "--cases", "gaussian", "--particles", "200", "--attempts", "1", "--repeats", "1",
                          "--mcmc-steps", "3", "--bridging"])
    rows = json.loads((tmp_path / "belief_accuracy.json").read_text())["rows"]
    assert [(r["belief"], r["bridging"], r["num_particles"], r["attempts"]) for r in rows] == [
        ("SMC+MH", False, 200, 1), ("IS only", False, 200, 1), ("SMC+MH, bridged", True, 200, 1)]
    for r in rows:
        assert r["case"] == "gaussian" and 0.0 <= r["tv_distance"] <= 1.0 and r["mean_error_mm"] >= 0.0


@needs_pybullet  # the shipped models against the simulator they were learned in
def test_benchmarks_tiny(tmp_path):
    b = benchmark_belief.main(["--out", str(tmp_path / "belief"), "--particles", "60", "--repeats", "1", "--objects", "box,mug",
                               "--baseline", "."])  # this checkout against itself: both sides run the same code
    assert set(b["current"]) == {"box", "mug"} and b["current"]["box"]["median_s"] > 0
    assert b["ratio"]["box"] == b["current"]["box"]["median_s"] / b["baseline"]["box"]["median_s"]
    assert b["relative_to_box"]["box"] == 1.0
    p = benchmark_planning.main(["--particles", "80", "--grasps", "10", "--samples", "2", "--repeats", "1", "--trials", "2",
                                 "--next-grasps", "2,10", "--readings", "2,4", "--out", str(tmp_path / "planning")])
    for key in ("stability_s", "informative_s", "lookahead_s", "batched_s", "per_grasp_loop_s", "loop_speedup"):
        assert p[key] > 0
    assert p["loop_agrees"] and p["loop_max_entropy_difference"] < 1e-4  # one candidate at a time: the same entropies
    assert 0.0 <= p["subsample_accuracy"]["agreement"] <= 1.0 and p["subsample_accuracy"]["regret_nats"] >= 0.0
    assert p["next_grasps_effect"]["10"] == {"agrees": True, "regret": 0.0}  # every candidate: the reference itself
    assert set(p["readings_effect"]) == {"2", "4"}
    assert all(0.0 <= r["agreement"] <= 1.0 and r["regret_nats"] >= 0.0 and r["trials"] == 2 for r in p["readings_effect"].values())


def test_calibration_tiny(tmp_path):
    report = calibration.main(["--preset", "tiny", "--methods", "stability,informative", "--out", str(tmp_path), "--quiet"])
    saved = json.loads((tmp_path / "calibration.json").read_text())
    assert {(r["method"], r["attempt"], r["axis"]) for r in saved["rows"]} == {
        (m, t, a) for m in ("stability", "informative") for t in (1, 2) for a in ("x", "y", "theta")}
    for r in saved["rows"]:
        assert r["n"] == 2 and 0.0 <= r["coverage90"] <= 1.0 and sum(r["histogram"]) == 2
    episodes = saved["episodes"]
    assert len(episodes) == 4 and all(len(e["attempts"]) == 2 for e in episodes)  # every attempt made, held or not
    # Every method meets the same true poses.
    by_method = {m: sorted(tuple(e["true_pose"]) for e in episodes if e["method"] == m) for m in ("stability", "informative")}
    assert by_method["stability"] == by_method["informative"]
    # The rows are the episodes' PITs, counted again by hand.
    row = next(r for r in saved["rows"] if (r["method"], r["attempt"], r["axis"]) == ("stability", 1, "x"))
    u = [e["attempts"][0]["pit"]["x"] for e in episodes if e["method"] == "stability"]
    assert row["coverage90"] == np.mean([0.05 <= v <= 0.95 for v in u]) and row["pit"] == u
    assert report["bands"] == saved["bands"] and (tmp_path / "rank_histograms.png").stat().st_size > 0


def test_coverage_rows_and_bands_by_hand():
    def episode(method, *pits):
        return {"object": "box", "method": method, "trial": {"uncertainty": "large"}, "attempts": [{"pit": {"x": p, "y": 0.5}} for p in pits]}

    episodes = [episode("stability", 0.5, 0.97), episode("stability", 0.3, 0.6), episode("stability", 0.02, 0.5), episode("stability", 0.8, 0.2)]
    rows = {(r["attempt"], r["axis"]): r for r in coverage_rows(episodes)}
    assert rows[(1, "x")]["coverage90"] == 0.75 and rows[(1, "x")]["coverage50"] == 0.5
    assert rows[(2, "x")]["coverage90"] == 0.75 and rows[(2, "x")]["coverage50"] == 0.5 and rows[(2, "y")]["coverage50"] == 1.0
    assert rows[(1, "x")]["coverage90_ci"] == list(wilson(3, 4))
    bands = band_summary(list(rows.values()))
    assert bands["90"]["rows"] == 4 and bands["90"]["in_band"] == 0  # x at 0.75 and y at 1.0: both outside 85-95%
    assert bands["50"]["in_band"] == 2
    assert {(m["attempt"], m["axis"]) for m in bands["50"]["missed"]} == {(1, "y"), (2, "y")}
    # A calibrated belief of 400 runs per row lands in both bands most of the time.
    big = [{"axis": "x", "n": 400, "coverage90": 0.9, "coverage90_ci": [0.87, 0.93], "coverage50": 0.5, "coverage50_ci": [0.45, 0.55]}]
    b = band_summary(big)
    assert b["90"]["calibrated_all_in_band"] > 0.99 and 0.9 < b["50"]["calibrated_all_in_band"] < 0.99


def test_coverage_by_approach_splits_each_attempt_by_its_grasp():
    def episode(*attempts):
        return {"object": "box", "method": "informative", "trial": {"uncertainty": "large"},
                "attempts": [{"grasp": {"approach": approach}, "pit": {"x": p, "y": 0.5}} for approach, p in attempts]}

    episodes = [episode(("top", 0.5), ("side", 0.97)), episode(("top", 0.99), ("top", 0.6)), episode(("side", 0.02), ("top", 0.5))]
    rows = {(r["attempt"], r["approach"], r["axis"]): r for r in coverage_by_approach(episodes)}
    assert set(rows) == {(t, a, axis) for t in (1, 2) for a in ("side", "top") for axis in ("x", "y")}
    assert rows[(1, "top", "x")]["n"] == 2 and rows[(1, "top", "x")]["coverage90"] == 0.5 and rows[(1, "top", "x")]["coverage50"] == 0.5
    assert rows[(1, "side", "x")]["coverage90"] == 0.0 and rows[(2, "side", "x")]["coverage90"] == 0.0
    assert rows[(2, "top", "x")]["n"] == 2 and rows[(2, "top", "x")]["coverage90"] == 1.0 and rows[(2, "top", "x")]["coverage90_ci"] == list(wilson(2, 2))
    assert all(rows[(t, a, "y")]["coverage50"] == 1.0 for t in (1, 2) for a in ("side", "top"))


@pytest.mark.parametrize("world, message", [("replay:/tmp", "the identity study simulates its grasps: pybullet or mujoco"),
                                            ("gazebo", "the identity study simulates its grasps")])
def test_identity_refuses_a_world_it_cannot_simulate_in(tmp_path, capsys, world, message):
    from experiments import identity

    with pytest.raises(SystemExit) as exit_:
        identity.main(["--preset", "tiny", "--out", str(tmp_path / "out"), "--quiet", "--world", world])
    assert exit_.value.code == 2 and message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_identity_tiny(tmp_path):
    from experiments import identity

    report = identity.main(["--preset", "tiny", "--out", str(tmp_path), "--quiet"])
    saved = json.loads((tmp_path / "identity.json").read_text())
    assert saved["config"]["world"] == SIMULATOR
    rows = saved["rows"]
    assert {(r["object"], r["method"]) for r in rows} == {(o, m) for o in ("box", "cylinder") for m in ("stability", "known:stability")}
    for r in rows:
        assert len(r["success_by_attempt"]) == 2 and len(r["p_true_by_attempt"]) == 2
        if r["method"].startswith("known:"):  # the baseline knows the object
            assert r["p_true_by_attempt"] == [1.0, 1.0] and r["identified_fraction"] == 1.0
    for run in saved["runs"]:
        for a in run["attempts_log"]:
            assert a["p_true"] == a["object_probs"][run["object"]]
    # The reference from the recorded grasps and readings again is the run's own.
    from probgrasp.gp.prediction import Readings
    from probgrasp.identity import ObjectLikelihood
    from probgrasp.pose import Grasp
    from probgrasp.priors import get_prior, unknown_object

    run = next(r for r in saved["runs"] if "reference_p_true" in r)
    prior = unknown_object(run["objects"], pose=get_prior(run["uncertainty"]))
    sensed = [(Grasp.from_dict(a["grasp"]), Readings(*(torch.tensor(a["readings"][k], dtype=torch.float64) for k in identity.READING_FIELDS)))
              for a in run["attempts_log"][:2]]
    again = identity.reference_object_probs(prior, ObjectLikelihood.load(run["objects"]), sensed, run["reference_particles"], run["seed"])
    assert again[run["object"]] == pytest.approx(run["reference_p_true"], rel=1e-9)
    assert report["config"]["methods"] == ["stability", "known:stability"]
    unknown_attempts = sum(len(r["attempts_log"]) for r in saved["runs"] if not r["method"].startswith("known:"))
    assert sum(b["attempts"] for b in saved["reliability"]) == unknown_attempts


def test_identity_reliability_bins_the_most_probable_object():
    from experiments.identity import reliability

    def run(obj, method, *probs):
        return {"object": obj, "method": method, "attempts_log": [{"object_probs": dict(zip(("box", "mug"), p))} for p in probs]}

    runs = [run("box", "stability", (0.6, 0.4), (0.995, 0.005)), run("mug", "stability", (0.65, 0.35), (1.0 + 1e-12, 0.0)),
            run("box", "known:stability", (1.0, 0.0))]  # knows the object: left out
    bins = {tuple(b["bin"]): b for b in reliability(runs)}
    assert set(bins) == {(0.5, 0.7), (0.99, 1.0)}
    assert bins[(0.5, 0.7)]["attempts"] == 2 and bins[(0.5, 0.7)]["actual"] == 0.5 and abs(bins[(0.5, 0.7)]["stated"] - 0.625) < 1e-12
    assert bins[(0.99, 1.0)]["attempts"] == 2 and bins[(0.99, 1.0)]["actual"] == 0.5


def test_identity_refuses_bad_arguments(capsys):
    from experiments import identity

    for argv in (["--methods", "stability,known:nonsense"], ["--objects", "box,sphere"], ["--trials", "0"]):
        with pytest.raises(SystemExit):
            identity.main(argv + ["--out", "/tmp/never"])
