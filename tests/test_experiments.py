"""Every experiment module end to end with tiny arguments (the README's commands, shrunk)."""

import json

import pytest

from experiments import belief_accuracy, benchmark_belief, benchmark_planning, model_accuracy, train_models


def test_train_models_tiny(tmp_path):
    path = train_models.main(["--object", "box", "--grasps", "40", "--types", "side", "--iterations", "20", "--num-inducing", "8",
                              "--out", str(tmp_path / "models.pt"), "--quiet", "--workers", "1"])
    sidecar = json.loads((tmp_path / "models.json").read_text())
    assert path.exists() and (tmp_path / "data_side.npz").exists()
    assert sidecar["data"]["side"]["size"] == 40 and sidecar["hyperparameters"]["num_inducing"] == 8
    assert set(sidecar["held_out_metrics"]["side"]) >= {"shake_auc", "joint_coverage95", "pad_accuracy"}
    from probgrasp.gp.checkpoint import load_models

    assert load_models(path, expected_object="box").grasp_types == ("side",)


def test_model_accuracy_tiny(tmp_path):
    report = model_accuracy.main(["--object", "box", "--grasps", "20", "--seed", "3", "--out", str(tmp_path), "--workers", "1",
                                  "--curve-sizes", "30,60"])
    saved = json.loads((tmp_path / "accuracy.json").read_text())
    for key in ("object", "grasps", "seed", "shake_auc", "shake_accuracy", "shake_brier", "epsilon_r2", "epsilon_rmse", "joint_rmse",
                "joint_coverage95", "pad_accuracy"):
        assert key in saved
    assert saved["grasps"] == 20 and report["object"] == "box"
    assert [r["train_size"] for r in saved["learning_curve"]["rows"]] == [30, 60]
    assert (tmp_path / "learning_curve.png").stat().st_size > 0


def test_belief_accuracy_tiny(tmp_path):
    belief_accuracy.main(["--out", str(tmp_path), "--cases", "gaussian", "--particles", "200", "--attempts", "1", "--repeats", "1",
                          "--mcmc-steps", "3", "--bridging"])
    rows = json.loads((tmp_path / "belief_accuracy.json").read_text())["rows"]
    assert [(r["belief"], r["bridging"], r["num_particles"], r["attempts"]) for r in rows] == [
        ("SMC+MH", False, 200, 1), ("IS only", False, 200, 1), ("SMC+MH, bridged", True, 200, 1)]
    assert [r["mcmc_steps"] for r in rows] == [3, 0, 3]
    for r in rows:
        assert r["case"] == "gaussian" and 0.0 <= r["tv_distance"] <= 1.0 and r["mean_error_mm"] >= 0.0
    assert (tmp_path / "belief_accuracy.png").stat().st_size > 0


def test_benchmarks_tiny(tmp_path):
    b = benchmark_belief.main(["--out", str(tmp_path / "benchmark_belief"), "--particles", "100", "--repeats", "1"])
    assert b["runs"][0]["update_with_rejuvenation_s"] > 0 and b["stretched"] and b["peak_search_s"] > 0
    assert b["runs"][0]["stretch_ratio"] == b["runs"][0]["update_with_rejuvenation_s"] / b["runs"][0]["unstretched_update_s"]
    bridged = b["bridged"]["runs"][0]
    assert b["bridged"]["models_bridged"] and bridged["bridges"] > 1  # the cylinder's default belief takes its first touch in powers
    assert bridged["bridged_ratio"] == bridged["bridged_update_s"] / bridged["unbridged_update_s"]
    p = benchmark_planning.main(["--particles", "100", "--grasps", "12", "--samples", "2", "--out", str(tmp_path), "--subsample", "40",
                                 "--subsample-trials", "2", "--lookahead-trials", "2", "--next-grasps", "2,12"])
    for key in ("expected_stability_s", "informative_step_s", "per_grasp_loop_s", "ratio", "chosen_grasp", "peak_memory_mb"):
        assert key in p
    assert p["decisions_agree"]  # batched and unbatched computations choose the same grasp
    accuracy = p["subsample_accuracy"]
    assert accuracy["trials"] == 2 and 0.0 <= accuracy["same_choice_fraction"] <= 1.0 and accuracy["mean_regret_nats"] >= 0.0
    assert p["lookahead_step_s"] > 0 and p["lookahead_mode"] in ("explore", "exploit")
    small, every = p["next_grasps_effect"]["by_size"]
    assert small["next_grasps"] == 2 and small["mean_regret"] >= 0.0
    assert every["same_choice_fraction"] == 1.0 and every["max_regret"] == 0.0  # all 12 candidates: the reference itself


def test_calibration_tiny(tmp_path, monkeypatch):
    from experiments import calibration

    report = calibration.main(["--preset", "tiny", "--out", str(tmp_path), "--quiet"])
    saved = json.loads((tmp_path / "calibration.json").read_text())
    rows = saved["rows"]
    assert {(r["attempt"], r["axis"]) for r in rows} == {(t, a) for t in (1, 2) for a in ("x", "y", "theta")}
    for r in rows:
        assert r["n"] == 3 and 0.0 <= r["coverage90"] <= 1.0 and r["coverage90_ci"][0] <= r["coverage90"] <= r["coverage90_ci"][1]
        assert all(0.0 <= u <= 1.0 for u in r["pit"]) and sum(r["histogram"]) == 3
    assert len(report["runs"]) == 3 and (tmp_path / "rank_histograms.png").stat().st_size > 0
    assert {"torch", "gpytorch", "linear_operator", "pybullet", "numpy", "scipy"} <= set(saved["config"]["versions"])  # what its numerics rest on
    assert "| box | large | 1 | x | 3 |" in (tmp_path / "calibration.md").read_text()
    bands = saved["bands"]
    for level, (lo, hi) in ((90, (0.85, 0.95)), (50, (0.45, 0.55))):  # the x and y rows of both attempts, counted
        xy = [r for r in rows if r["axis"] != "theta"]
        assert bands[str(level)]["rows"] == 4 and bands[str(level)]["in_band"] == sum(lo <= r[f"coverage{level}"] <= hi for r in xy)
    assert "a calibrated belief at these sizes" in (tmp_path / "calibration.md").read_text()
    assert sum(r["n"] for r in saved["by_outcome"] if r["attempt"] == 1 and r["axis"] == "x") == 3  # every run, by what it sensed
    assert "| box | large | 1 |" in (tmp_path / "calibration.md").read_text().split("Given what the attempt sensed")[1]
    assert sum(r["n"] for r in saved["hand_frame"] if r["attempt"] == 2 and r["axis"] == "y") == 3  # every run along its own grasp
    assert "| box | large | 2 |" in (tmp_path / "calibration.md").read_text().split("Along the attempt's grasp axes")[1]
    # Each touched attempt's likelihood peak against its true relative pose.
    from experiments import peak_at_truth

    peaks = peak_at_truth.main(["--runs", str(tmp_path / "calibration.json"), "--poses", "1", "--workers", "1", "--out", str(tmp_path / "peaks"), "--quiet"])
    touched = [a for a in saved["runs"][0]["attempts_log"] if a["touched"]]
    assert touched  # the tiny run touches the box, so the peaks below are checked
    assert len(peaks["peaks"]) == len(touched) and sum(r["n"] for r in peaks["rows"]) == len(touched)
    import torch

    from probgrasp import sensing
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.model import LIKELIHOOD_HEADS, predict_for_likelihood

    box = load_models("box")
    for found, attempt in zip(peaks["peaks"], touched):
        assert found["error"][:2] == pytest.approx([found["peak"][i] - found["r_true"][i] for i in range(2)])
        assert max(abs(v) for v in found["peak"][:2]) <= 0.12  # inside the searched range
        grasp, readings = calibration.recorded_attempt(attempt)
        at = torch.tensor([found["peak"], found["r_true"]], dtype=torch.float64)
        at_peak, at_truth = sensing.log_prob(predict_for_likelihood(box, at, found["type"], LIKELIHOOD_HEADS), readings).tolist()
        assert at_peak >= at_truth  # the search found a maximum at least as high as the truth's
    # The runs record what a posterior can be recomputed from; calibration_by_is does it.
    from experiments import calibration_by_is

    by_is = calibration_by_is.main(["--runs", str(tmp_path / "calibration.json"), "--particles", "400", "--out", str(tmp_path / "is")])
    assert {r["axis"] for r in by_is["rows"]} == {"x", "y", "theta"}
    for r in by_is["rows"]:
        assert all(r[v]["n"] == 3 and 0.0 <= r[v]["coverage90"] <= 1.0 for v in ("belief",) + calibration_by_is.VARIANTS)
    rates = next(iter(by_is["rates"]["box"].values()))
    assert set(rates["per_site"]) == {"approach", "fingers", "stable"} and 0.0 < rates["shipped"] <= 1.0
    from experiments import rate_from_episodes

    rated = rate_from_episodes.main(["--runs", str(tmp_path / "calibration.json"), "--min-grasps", "1", "--out", str(tmp_path / "rate")])
    attempts = [a["grasp"]["approach"] for r in saved["runs"] for a in r["attempts_log"]]
    for row in rated["rows"]:  # every attempt of its type counted; a rate wherever there was one
        assert row["grasps"] == attempts.count(row["approach"])
        assert ("temperature" in row) == (row["grasps"] >= 1) and 0.0 < row.get("temperature", 1.0) <= 1.0
        if row["grasps"]:  # the bins split the type's attempts
            assert sum(b["grasps"] for b in row["by_distance"]) == row["grasps"]
    # one bin over every distance: its whole-attempt J/H is the type's, and the sites sum to it
    monkeypatch.setattr(rate_from_episodes, "DISTANCE_EDGES_M", (0.0, float("inf")))
    one_bin = rate_from_episodes.main(["--runs", str(tmp_path / "calibration.json"), "--min-grasps", "1", "--out", str(tmp_path / "rate1")])
    for row in one_bin["rows"]:
        if row["grasps"]:
            (b,) = row["by_distance"]
            assert b["to_m"] is None and b["grasps"] == row["grasps"]
            assert b["j_over_h"]["all"] == pytest.approx(row["j_over_h"], rel=1e-9)
            assert b["nlpd"] == pytest.approx(row["nlpd"], rel=1e-12)  # one bin holds every attempt
    box_runs = [r for r in saved["runs"] if r["object"] == "box"]
    side = [row for row in one_bin["rows"] if row["approach"] == "side" and row["grasps"]]
    assert side  # the tiny run grasps the box from the side; the NLPD is the untempered density of each attempt at its true relative pose
    import torch

    from experiments.calibration import recorded_attempt
    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.pose import Pose2D

    models, lps = load_models("box"), []
    for r in box_runs:
        truth = Pose2D.from_tensor(torch.tensor(r["truth"], dtype=torch.float64))
        for grasp, z in map(recorded_attempt, r["attempts_log"]):
            if grasp.approach == "side":
                rel = grasp.relative(truth).as_tensor()[None]
                lps.append(float(sensing.log_prob(gm.predict_for_likelihood(models, rel, "side", gm.LIKELIHOOD_HEADS), z)[0]))
    # batched float32 fast path against one pose at a time: float32 sums of terms of tens of nats
    # that cancel to -15 differ by up to about 1e-5 relative (6e-6 measured), a missing term by far more
    assert side[0]["nlpd"] == pytest.approx(-sum(lps) / len(lps), rel=2e-5)
    with pytest.raises(SystemExit):  # a models directory without the object's checkpoint is refused
        rate_from_episodes.main(["--runs", str(tmp_path / "calibration.json"), "--models-dir", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r3")])
    # Every recorded attempt's readings at its true relative pose, counted once per type.
    from experiments import readings_at_truth

    at_truth = readings_at_truth.main(["--runs", str(tmp_path / "calibration.json"), "--out", str(tmp_path / "at_truth"), "--quiet"])
    approach_rows = {row["type"]: row for row in at_truth["objects"]["box"] if row["reading"] == "approach"}
    assert {t: row["n"] for t, row in approach_rows.items()} == {t: attempts.count(t) for t in set(attempts)}
    assert all(sum(b["n"] for b in row["by_heading"]) == row["n"] == sum(b["n"] for b in row["by_distance"]) for row in approach_rows.values())
    # Replayed through the models the runs used, every attempt's PIT is the run's own, exactly.
    from experiments import calibration_replay

    replay = calibration_replay.main(["--runs", str(tmp_path / "calibration.json"), "--skip", "1", "--workers", "1",
                                      "--out", str(tmp_path / "replay"), "--quiet"])
    assert [r["trial"] for r in replay["runs"]] == [1, 2]
    for run, recorded in zip(replay["runs"], saved["runs"][1:]):
        assert [a["pit"] for a in run["attempts_log"]] == [a["pit"] for a in recorded["attempts_log"]]
        assert all(a["recorded_pit"] == a["pit"] for a in run["attempts_log"])
    assert {r["n"] for r in replay["rows"]} == {2} and replay["bands"][90]["rows"] == 4
    (tmp_path / "empty").mkdir()  # a models directory without the object's checkpoint is refused, not passed over
    with pytest.raises(SystemExit):
        calibration_replay.main(["--runs", str(tmp_path / "calibration.json"), "--models-dir", str(tmp_path / "empty"), "--out", str(tmp_path / "r2")])
    every = calibration_by_is.main(["--runs", str(tmp_path / "calibration.json"), "--particles", "400", "--out", str(tmp_path / "is2"),
                                    "--every-attempt", "--objects", "box"])["every_attempt"]
    assert {(r["attempt"], r["axis"]) for r in every} == {(t, a) for t in (1, 2) for a in ("x", "y", "theta")}
    first = {r["axis"]: r for r in by_is["rows"]}
    for r in every:  # the same clouds and likelihood as the first attempt's "shipped" variant
        assert r["shipped"]["n"] == 3 and 0 < r["min_ess"] <= r["median_ess"] <= 400
        if r["attempt"] == 1:
            assert r["shipped"]["coverage90"] == first[r["axis"]]["shipped"]["coverage90"]
    # The rate chosen by coverage: its shipped row reweights the same clouds by the same tempered
    # likelihood as calibration_by_is, so its coverages are those; the choice is the grid's best.
    from experiments import rate_by_coverage

    fitted = rate_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--particles", "400", "--fit-runs", "3",
                                    "--out", str(tmp_path / "rbc"), "--write-models", str(tmp_path / "rated"), "--quiet"])["objects"]["box"]
    assert fitted["runs"] == 3
    for row in fitted["coverage_shipped"]:
        (ref,) = [r for r in every if (r["attempt"], r["axis"]) == (row["attempt"], row["axis"])]
        assert (row["coverage90"], row["coverage50"]) == (ref["shipped"]["coverage90"], ref["shipped"]["coverage50"])
        assert row["median_ess"] == pytest.approx(ref["median_ess"], rel=1e-6)
    assert fitted["loss_chosen"] == min(g["loss"] for g in fitted["grid"])
    from probgrasp import sensing
    from probgrasp.gp.checkpoint import load_models

    rated = load_models(tmp_path / "rated" / "box" / "models.pt", expected_object="box")
    for approach, rate in fitted["chosen"].items():
        assert float(sensing.learning_rate(rated.types[approach].params)) == pytest.approx(rate)
        assert rated.metadata["tempering"][approach]["coverage_fit"]["fit_runs"] == 3
    with pytest.raises(SystemExit):  # a models directory without the object's checkpoint is refused before any fit
        rate_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--models-dir", str(tmp_path / "empty"), "--out", str(tmp_path / "rbc2")])
    assert not (tmp_path / "rbc2" / "rate_by_coverage.json").exists()
    # The stretch chosen by coverage: its iterate 0 is the belief with the shipped models' stretch
    # removed, replayed on the recorded runs; the choice is the iterate of least loss, and loads back.
    from experiments import stretch_by_coverage
    from experiments.calibration import summarise

    stretched = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1",
                                          "--out", str(tmp_path / "sbc"), "--write-models", str(tmp_path / "stretched"), "--quiet"])["objects"]["box"]
    unstretched = load_models("box")
    stretch_by_coverage.set_stretch(unstretched, {t: [1.0, 1.0, 1.0] for t in unstretched.types})
    unstretched_rows = {(r["attempt"], r["axis"]): r for r in summarise([calibration_replay.replay_run(r, unstretched) for r in box_runs[:3]], 2)}
    first = stretched["iterates"][0]
    assert first["stretch"] == [1.0, 1.0, 1.0]
    for t in range(2):
        for a, axis in enumerate(("x", "y", "theta")):
            assert first["coverage"]["coverage90"][t][a] == unstretched_rows[(t + 1, axis)]["coverage90"]
    assert stretched["loss_chosen"] == min(h["loss"] for h in stretched["iterates"])
    loaded = load_models(tmp_path / "stretched" / "box" / "models.pt", expected_object="box")
    for type_models in loaded.types.values():
        got = type_models.params.stretch
        assert (got is None and stretched["chosen"] == [1.0, 1.0, 1.0]) or got.tolist() == pytest.approx(stretched["chosen"])
    assert "stretch_by_coverage" in loaded.metadata["stretch_command"]
    # Stepping x and y only: the same first step on those axes, the heading held.
    xy = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1",
                                   "--step-axes", "x,y", "--out", str(tmp_path / "sbxy"), "--quiet"])["objects"]["box"]
    assert stretched["iterates"][1]["stretch"][2] != 1.0  # so that holding it is seen
    assert xy["iterates"][1]["stretch"] == stretched["iterates"][1]["stretch"][:2] + [1.0]
    # In the hand frame: the same world-frame coverage and loss at iterate 0, a step read from the
    # hand-frame table (each attempt's x and y along its own grasp), and so another first step.
    hand = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1",
                                     "--frame", "hand", "--out", str(tmp_path / "sbh"), "--quiet"])["objects"]["box"]
    assert hand["iterates"][0]["coverage"] == first["coverage"] and hand["iterates"][0]["loss"] == first["loss"]
    replayed = stretch_by_coverage.in_hand_frame([calibration_replay.replay_run(r, unstretched) for r in box_runs[:3]])
    assert hand["iterates"][0]["coverage_hand"] == stretch_by_coverage.coverage_table(replayed, ("x", "y", "theta"))
    assert hand["iterates"][1]["stretch"] == pytest.approx(stretch_by_coverage.step_factors(hand["iterates"][0]["coverage_hand"]))
    assert hand["iterates"][0]["coverage_hand"] != first["coverage"]  # so that reading the other table is seen
    # Per type: three runs are fewer than MIN_GROUP, so no type is stepped and every iterate is the first.
    per_type = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1", "--per-type",
                                         "--out", str(tmp_path / "sbt"), "--quiet"])["objects"]["box"]
    assert per_type["chosen_by_type"] == {t: [1.0, 1.0, 1.0] for t in unstretched.types}
    assert per_type["iterates"][1]["coverage"] == per_type["iterates"][0]["coverage"] == first["coverage"]
    # Stepping the top grasps only: every type starts from the shipped stretch (so iterate 0 is the
    # recorded runs' own belief), and the side grasps' is held.
    top_only = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1",
                                         "--step-types", "top", "--out", str(tmp_path / "sbt2"), "--quiet"])["objects"]["box"]
    shipped = load_models("box")
    assert top_only["chosen_by_type"] == {t: shipped.stretch(t).tolist() for t in shipped.types}
    recorded_rows = {(r["attempt"], r["axis"]): r for r in summarise(box_runs[:3], 2)}
    assert [[recorded_rows[(t + 1, axis)]["coverage90"] for axis in ("x", "y", "theta")] for t in range(2)] == top_only["iterates"][0]["coverage"]["coverage90"]
    # With every group large enough to steer, the side grasps (the tiny runs' only ones) are stepped
    # when named, and held when only the top grasps are.
    monkeypatch.setattr(stretch_by_coverage, "MIN_GROUP", 1)
    for named, side_held in (("side", False), ("top", True)):
        fit = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1",
                                        "--step-types", named, "--out", str(tmp_path / f"sbt_{named}"), "--quiet"])["objects"]["box"]
        stepped = fit["iterates"][1]["stretch_by_type"]
        assert stepped["top"] == shipped.stretch("top").tolist()
        assert (stepped["side"] == shipped.stretch("side").tolist()) == side_held
    # By outcome: each type's touches that held and those whose shake test failed step their own
    # row, from the unstretched replay's coverage of that group; a group with no runs is not stepped.
    fit = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1", "--by-outcome",
                                    "--out", str(tmp_path / "sbo"), "--write-models", str(tmp_path / "by_outcome"), "--quiet"])["objects"]["box"]
    first, stepped = fit["iterates"][0], fit["iterates"][1]["stretch_by_type"]
    assert first["stretch_by_type"] == {t: {"failed": [1.0, 1.0, 1.0], "held": [1.0, 1.0, 1.0]} for t in shipped.types}
    moved = 0
    for o in ("failed", "held"):
        group = first["coverage_by_type"]["side"][o]
        counts = group.pop("runs")
        expected = stretch_by_coverage.step_factors(group, counts) if any(counts) else [1.0, 1.0, 1.0]
        assert stepped["side"][o] == pytest.approx(expected)
        moved += any(counts)
    assert moved  # at least one group steered, so that the rows are seen to step apart
    written = load_models(tmp_path / "by_outcome" / "box" / "models.pt", expected_object="box").stretch("side")
    assert written is None or tuple(written.shape) == (2, 3)
    assert "--by-outcome" in load_models(tmp_path / "by_outcome" / "box" / "models.pt", expected_object="box").metadata["stretch_command"]
    # Bridged: every replay of the fit is a bridged belief's, iterate 0 that of the unstretched
    # models, and the command says so.
    calls, replay = [], calibration_replay.replay_run
    monkeypatch.setattr(calibration_replay, "replay_run", lambda run, models, bridging=False: calls.append(bridging) or replay(run, models, bridging))
    bridged = stretch_by_coverage.main(["--runs", str(tmp_path / "calibration.json"), "--fit-runs", "3", "--iterations", "1", "--bridging",
                                        "--out", str(tmp_path / "sbb"), "--write-models", str(tmp_path / "bridged"), "--quiet"])["objects"]["box"]
    assert len(calls) == 6 and all(calls)
    rows = {(r["attempt"], r["axis"]): r for r in summarise([replay(r, unstretched, True) for r in box_runs[:3]], 2)}
    assert bridged["iterates"][0]["coverage"]["coverage50"] == [[rows[(t + 1, axis)]["coverage50"] for axis in ("x", "y", "theta")] for t in range(2)]
    written = load_models(tmp_path / "bridged" / "box" / "models.pt", expected_object="box")
    assert "--bridging" in written.metadata["stretch_command"] and written.bridged  # a belief with the default config bridges with them
    assert not load_models(tmp_path / "by_outcome" / "box" / "models.pt", expected_object="box").bridged


def test_hand_pit_reads_the_posterior_along_the_grasps_axes():
    """Approaching along psi = 0 the hand's axes are the world's; along psi = 90 degrees the
    approach is the world's y and across it the world's -x, so the CDFs are y's and 1 - x's."""
    import math
    from types import SimpleNamespace

    import torch

    from experiments.calibration import hand_pit, pit

    g = torch.Generator().manual_seed(0)
    poses = torch.randn(500, 3, dtype=torch.float64, generator=g) * torch.tensor([0.02, 0.01, 0.3], dtype=torch.float64)
    belief = SimpleNamespace(poses=poses, weights=torch.full((500,), 1 / 500, dtype=torch.float64), symmetry=0)
    truth = [0.01, -0.004, 0.0]
    world = pit(belief, truth)
    assert hand_pit(belief, truth, 0.0) == pytest.approx(world)
    turned = hand_pit(belief, truth, math.pi / 2)
    assert turned["x"] == pytest.approx(world["y"]) and turned["y"] == pytest.approx(1 - world["x"])


def test_stretch_step_is_the_gaussian_interval_ratio():
    from experiments.stretch_by_coverage import step_factors

    nominal = {"coverage90": [[0.9, 0.9]], "coverage50": [[0.5, 0.5]]}
    assert step_factors(nominal) == pytest.approx([1.0, 1.0])
    # too narrow on the first axis (the truth inside the 90% interval 68% of the time: half-widths
    # of one standard deviation where 1.645 were needed), too wide on the second
    factors = step_factors({"coverage90": [[0.6827, 0.99]], "coverage50": [[0.3829, 0.8]]})
    assert factors[0] == pytest.approx(((1.645 / 1.0) * (0.6745 / 0.5)) ** 0.5, rel=1e-3) and factors[1] < 1


def test_per_type_stretch_step_reads_only_that_types_attempts():
    """--per-type: a type's coverage is that of the runs whose attempt was of that type; a group
    under MIN_GROUP runs weighs nothing, and a zero-weight attempt leaves the step to the others."""
    from experiments.stretch_by_coverage import MIN_GROUP, step_factors, type_coverage

    def attempt(approach, u):
        return {"grasp": {"approach": approach}, "pit": {"x": u, "y": 0.5}}

    n_top = MIN_GROUP + 1
    runs = [{"attempts_log": [attempt("side", 0.5), attempt("top" if i < n_top else "side", 0.99 if i % 2 else 0.5)]} for i in range(n_top + 4)]
    top, top_counts = type_coverage(runs, ("x", "y"), "top")
    side, side_counts = type_coverage(runs, ("x", "y"), "side")
    assert top_counts == [0, n_top] and side_counts == [n_top + 4, 0]  # 4 side grasps at attempt 2: too few
    assert top["coverage90"][1] == [pytest.approx(11 / 21), 1.0] and top["coverage90"][0] == [0.9, 0.9]  # empty: the nominal
    assert side["coverage90"][0] == [1.0, 1.0]
    assert step_factors(top, top_counts) == step_factors({level: rows[1:] for level, rows in top.items()})
    assert step_factors(top, top_counts)[0] > 1  # the top grasps' x too narrow: widened
    # By outcome: only the touches that ended so (a miss is neither); the held ones' x too narrow
    runs = [{"attempts_log": [{**attempt("side", 0.99 if i % 3 == 1 else 0.5), "touched": i % 3 != 0, "stable": i % 3 == 1}]}
            for i in range(3 * MIN_GROUP)]
    held, held_counts = type_coverage(runs, ("x", "y"), "side", "held")
    failed, failed_counts = type_coverage(runs, ("x", "y"), "side", "failed")
    assert held_counts == failed_counts == [MIN_GROUP]
    assert held["coverage90"][0] == [0.0, 1.0] and failed["coverage90"][0] == [1.0, 1.0]


def test_band_summary_is_binomial():
    """What a calibrated belief gives at a row's size: at 200 runs a 50% row lies in 45-55% with
    probability 0.8626 (binomial) and a 90% row in 85-95% with 0.9870; rows in band and intervals
    excluding the nominal level are counted, headings left out."""
    from experiments.calibration import band_summary

    def row(axis, c90, c50, n=200):
        return {"axis": axis, "n": n, "coverage90": c90, "coverage90_ci": [c90 - 0.04, c90 + 0.04],
                "coverage50": c50, "coverage50_ci": [c50 - 0.07, c50 + 0.07]}

    bands = band_summary([row("x", 0.90, 0.50), row("y", 0.97, 0.60), row("theta", 0.5, 0.1)])
    assert bands[90]["rows"] == 2 and bands[90]["in_band"] == 1 and bands[90]["ci_excludes_nominal"] == 1
    assert bands[50]["in_band"] == 1 and bands[50]["ci_excludes_nominal"] == 1
    assert bands[50]["calibrated_all_in_band"] == pytest.approx(0.8626 ** 2, abs=1e-3)
    assert bands[90]["calibrated_expected_in_band"] == pytest.approx(2 * 0.9870, abs=1e-3)


def test_coverage_given_the_outcome_counts_each_kind_of_attempt():
    """by_outcome splits each attempt's runs by what that attempt sensed; its rows count them."""
    from experiments.calibration import by_outcome, outcome_markdown

    def run(outcomes, pits):
        log = [{"stable": o == "held", "touched": o != "missed", "pit": {"x": u, "y": 1 - u}} for o, u in zip(outcomes, pits)]
        return {"object": "cylinder", "uncertainty": "large", "attempts_log": log}

    runs = [run(("held", "held"), (0.5, 0.5)), run(("touched", "held"), (0.02, 0.3)), run(("missed", "held"), (0.9, 0.99))]
    rows = {(r["attempt"], r["outcome"], r["axis"]): r for r in by_outcome(runs, 2)}
    assert set(rows) == {(1, k, a) for k in ("held", "touched", "missed") for a in "xy"} | {(2, "held", a) for a in "xy"}
    assert rows[(1, "touched", "x")]["n"] == 1 and rows[(1, "touched", "x")]["coverage90"] == 0.0  # 0.02 < 0.05
    assert rows[(1, "missed", "y")]["coverage90"] == 1.0 and rows[(1, "missed", "y")]["coverage50"] == 0.0  # 0.1
    second = rows[(2, "held", "x")]
    assert second["n"] == 3 and second["coverage90"] == pytest.approx(2 / 3) and second["coverage50"] == pytest.approx(2 / 3)
    assert "| cylinder | large | 2 | held | 3 | 0.67 / 0.67 | 0.67 / 0.67 |" in outcome_markdown(list(rows.values()))


def test_hand_frame_counts_the_truths_below_the_median_along_each_grasp():
    """hand_frame: per attempt and outcome, the hand-frame coverage and the share of truths below
    the belief's median with its interval; runs without hand_pit are left out."""
    from experiments.calibration import hand_frame, hand_frame_markdown

    def run(outcome, hand):
        log = [{"stable": outcome == "held", "touched": outcome != "missed", "pit": {"x": 0.5, "y": 0.5}, "hand_pit": {"x": 0.5, "y": hand}}]
        return {"object": "cylinder", "uncertainty": "large", "attempts_log": log}

    runs = [run("held", 0.1), run("held", 0.3), run("held", 0.6), run("held", 0.01), run("touched", 0.9)]
    runs.append({"object": "cylinder", "uncertainty": "large", "attempts_log": [{"stable": True, "touched": True, "pit": {"x": 0.1, "y": 0.1}}]})
    rows = {(r["outcome"], r["axis"]): r for r in hand_frame(runs, 1)}
    assert set(rows) == {(k, a) for k in ("held", "touched") for a in "xy"}
    held = rows["held", "y"]
    assert held["n"] == 4 and held["below_median"] == 0.75 and held["coverage90"] == 0.75 and held["coverage50"] == 0.5
    assert held["below_median_ci"][0] < 0.75 < held["below_median_ci"][1]
    assert rows["held", "x"]["below_median"] == 0.0 and rows["touched", "y"]["below_median"] == 0.0  # 0.5 is not below
    assert "| cylinder | large | 1 | held | 4 | 1.00 / 1.00 | 0.00 (" in hand_frame_markdown(list(rows.values()))


def test_peak_summary_per_axis_and_without_a_heading_where_there_is_none():
    """peak_at_truth's rows: median, mean, spread and share above the truth per hand axis (mm),
    the heading only for an object that has one."""
    from experiments.peak_at_truth import markdown, summary_rows

    def peak(obj, symmetry, ex, ey):
        return {"object": obj, "type": "side", "outcome": "held", "attempt": 3, "symmetry": symmetry, "error": [ex, ey, 0.01]}

    rows = summary_rows([peak("cylinder", 0, 0.001, 0.002), peak("cylinder", 0, -0.001, 0.001), peak("cylinder", 0, 0.0, 0.0006),
                         peak("box", 2, 0.0, 0.0)])
    box, cylinder = rows
    assert cylinder["n"] == 3 and "theta" not in cylinder and "theta" in box
    assert cylinder["y"]["median"] == pytest.approx(1.0) and cylinder["y"]["mean"] == pytest.approx(1.2) and cylinder["y"]["above"] == 1.0
    assert cylinder["x"]["above"] == pytest.approx(1 / 3) and cylinder["x"]["sd"] == pytest.approx((2 / 3) ** 0.5)
    assert "| cylinder | side | held | 3 | 3 | +0.00 / +0.00 / 0.82, 0.33 | +1.00 / +1.20 / 0.59, 1.00 |  |" in markdown(rows)


def test_site_terms_tempered_by_the_shipped_rate_are_the_models_likelihood():
    """What calibration_by_is reweights by ("shipped"): the three sites' densities times the
    type's learning rate, equal to the Pyro model's tempered log-likelihood without a stretch
    (which the shipped mug has: it is the belief's, about each attempt's peak)."""
    import torch

    from experiments.stretch_by_coverage import set_stretch
    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.prediction import Readings
    from probgrasp.pose import Grasp, Pose2D

    models = load_models("mug")
    set_stretch(models, {t: [1.0, 1.0, 1.0] for t in models.types})
    grasp = Grasp(0.01, -0.005, 1.2)
    poses = 0.03 * torch.randn(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    z = Readings(torch.tensor([0.7, 0.3, 0.8, 0.2, 2.6, 0.9], dtype=torch.float64), torch.tensor([0.0, 1, 0, 1, 0, 0, 0], dtype=torch.float64),
                 torch.tensor(0.01, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64))
    pred = gm.predict_for_likelihood(models, grasp.relative(Pose2D.from_tensor(poses)).as_tensor(), grasp.approach, gm.LIKELIHOOD_HEADS)
    sites = sensing.site_log_probs(pred, z)
    assert tuple(sites) == sensing.SITES
    torch.testing.assert_close(sum(sites.values()), sensing.log_prob(pred, z), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(sum(sites.values()) * sensing.learning_rate(pred.params), gm.log_likelihood(models, grasp, z, poses),
                               rtol=1e-6, atol=1e-6)


def test_posterior_cdf_and_coverage_by_hand():
    import torch

    from experiments.calibration import posterior_cdf, wilson

    v = torch.tensor([0.1, 0.2, 0.3, 0.4])
    w = torch.tensor([0.1, 0.2, 0.3, 0.4])
    assert abs(posterior_cdf(v, w, 0.25) - 0.3) < 1e-6
    assert abs(posterior_cdf(v, w, 0.3) - (0.3 + 0.15)) < 1e-6  # a tie counts half
    lo, hi = wilson(90, 100)
    assert 0.82 < lo < 0.84 and 0.94 < hi < 0.95


def test_reading_calibration_tiny(tmp_path):
    from experiments import reading_calibration

    report = reading_calibration.main(["--object", "box", "--truths", "4", "--particles", "300", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "reading_calibration.json").read_text())
    assert set(saved["parts"]) == set(reading_calibration.PARTS) and report["truths"] == 4
    for row in saved["parts"].values():
        assert set(row["coverage90"]) == {"x", "y", "theta"} and all(0.0 <= v <= 1.0 for v in row["coverage90"].values())


def test_identity_tiny(tmp_path):
    from experiments import identity

    report = identity.main(["--preset", "tiny", "--out", str(tmp_path), "--quiet"])
    saved = json.loads((tmp_path / "identity.json").read_text())
    rows = saved["rows"]
    assert {(r["object"], r["method"]) for r in rows} == {(o, m) for o in ("box", "cylinder") for m in ("stability", "known:stability")}
    for r in rows:
        assert len(r["success_by_attempt"]) == 2 and len(r["p_true_by_attempt"]) == 2
        assert 0.0 <= r["identified_fraction"] <= 1.0 and all(0.0 <= p <= 1.0 + 1e-9 for p in r["p_true_by_attempt"])
        if r["method"].startswith("known:"):  # the baseline knows the object
            assert r["p_true_by_attempt"] == [1.0, 1.0] and r["identified_fraction"] == 1.0
    for run in saved["runs"]:
        for a in run["attempts_log"]:
            assert a["p_true"] == a["object_probs"][run["object"]]
        assert ("reference_p_true" in run) == (not run["method"].startswith("known:"))
    for r in rows:
        if not r["method"].startswith("known:"):
            assert 0.0 <= r["reference_p_true"] <= 1.0 and "reference P(true)" in (tmp_path / "identity.md").read_text()
    # The recorded grasps and readings are what the episode sensed: the reference from them again
    # is the run's own.
    from experiments.calibration import recorded_attempt
    from probgrasp.identity import ObjectModels
    from probgrasp.priors import get_prior, unknown_object

    run = next(r for r in saved["runs"] if "reference_p_true" in r)
    prior = unknown_object(run["objects"], pose=get_prior(run["uncertainty"]))
    again = identity.reference_object_probs(prior, ObjectModels.load(run["objects"]), [recorded_attempt(a) for a in run["attempts_log"][:2]],
                                            run["reference_particles"], run["seed"])
    assert again[run["object"]] == pytest.approx(run["reference_p_true"], rel=1e-9)
    # The evidence by site of the same draws: its object probabilities are the reference's; each
    # object's KL from the prior is that of importance weights, never negative.
    from experiments import identity_evidence

    evidence = identity_evidence.main(["--runs", str(tmp_path / "identity.json"), "--draws", str(run["reference_particles"]),
                                       "--rate-factors", "1,2", "--workers", "1", "--out", str(tmp_path / "evidence"), "--quiet"])
    (episode,) = [e for e in evidence["episodes"] if (e["object"], e["method"], e["trial"]) == (run["object"], run["method"], run["trial"])]
    last = episode["by_attempt"][min(2, len(run["attempts_log"])) - 1]
    assert last[run["object"]]["p"] == pytest.approx(run["reference_p_true"], rel=1e-6)
    assert all(v["kl"] >= -1e-9 and v["best"] >= v["log_z"] for ev in episode["by_attempt"] for v in ev.values())
    assert set(last[run["object"]]["at_truth"]) == {"readings", "approach", "stable"}
    assert last[run["object"]]["p_by_factor"][0] == pytest.approx(last[run["object"]]["p"], rel=1e-9)  # factor 1: the rate itself
    scan = {(r["object"], r["attempts"]): r for r in evidence["rate_scan"]}
    assert scan[("all", 1)]["episodes"] == len(evidence["episodes"]) and len(scan[("all", 2)]["log_score"]) == 2
    assert {r["object"] for r in evidence["rows"]} == {"box", "cylinder"} and (tmp_path / "evidence" / "identity_evidence.md").is_file()
    # The same readings scored with other models: the box unstretched in a models directory (the
    # cylinder from the shipped ones) changes the box's evidence after a touch, and only the box's.
    from experiments.stretch_by_coverage import set_stretch
    from probgrasp.gp.checkpoint import load_models, resave_models

    box = load_models("box")
    set_stretch(box, {t: [1.0, 1.0, 1.0] for t in box.types})
    resave_models(box, tmp_path / "unstretched" / "box" / "models.pt", dict(box.metadata))
    other = identity_evidence.main(["--runs", str(tmp_path / "identity.json"), "--draws", str(run["reference_particles"]), "--models-dir",
                                    str(tmp_path / "unstretched"), "--workers", "1", "--out", str(tmp_path / "evidence_other"), "--quiet"])
    pairs = [(a, b) for e, f in zip(evidence["episodes"], other["episodes"]) for a, b in zip(e["by_attempt"], f["by_attempt"])]
    assert all(a["cylinder"]["fit"] == pytest.approx(b["cylinder"]["fit"], rel=1e-9) for a, b in pairs)
    assert any(a["box"]["log_z"] != pytest.approx(b["box"]["log_z"], abs=1e-6) for a, b in pairs)
    assert report["config"]["methods"] == ["stability", "known:stability"]
    assert (tmp_path / "identity.png").stat().st_size > 0 and "P(true)" in (tmp_path / "identity.md").read_text()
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
    assert bins[(0.99, 1.0)]["attempts"] == 2 and bins[(0.99, 1.0)]["actual"] == 0.5  # 1 (and rounding above) in the last bin


def test_identity_refuses_bad_arguments(capsys):
    import pytest

    from experiments import identity

    for argv in (["--methods", "stability,known:nonsense"], ["--objects", "box,sphere"], ["--trials", "0"]):
        with pytest.raises(SystemExit):
            identity.main(argv + ["--out", "/tmp/never-written-identity"])
        assert "error" in capsys.readouterr().err


def test_readings_at_truth_pits_are_uniform_for_readings_the_models_drew():
    """readings_at_truth's PITs: readings drawn from the models' own predictive at poses near the
    centre give a uniform approach PIT (the free / stopped mixture: either part left out or
    mis-scaled moves the tails) and stopped joints' PITs centred at 0.5."""
    import torch

    from experiments.readings_at_truth import approach_pit, joint_pits
    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.gp.checkpoint import load_models

    models, n = load_models("box"), 4000
    generator = torch.Generator().manual_seed(0)
    r = torch.cat([0.03 * torch.randn(n, 2, generator=generator, dtype=torch.float64),
                   torch.rand(n, 1, generator=generator, dtype=torch.float64) * 2 * torch.pi - torch.pi], -1)
    with torch.no_grad():
        pred = models.predict(r, "side", heads=gm.LIKELIHOOD_HEADS)
        z = sensing.sample(pred, sensing.standard_noise((n,), pred.params, generator))
    u = approach_pit(pred, z.approach)
    assert abs(float(u.mean()) - 0.5) < 0.02 and abs(float((u < 0.05).float().mean()) - 0.05) < 0.015
    assert abs(float((u > 0.95).float().mean()) - 0.05) < 0.015
    joints, stopped = joint_pits(pred, z.joint_angles)
    assert stopped.sum() > n  # most fingers are stopped near the centre
    assert abs(float(joints[stopped].mean()) - 0.5) < 0.03


def test_calibration_merge_takes_each_object_from_the_last_file_that_has_it(tmp_path):
    """calibration --merge: the box from the later run, the cylinder from the earlier one, the rows
    recomputed from the runs so taken; runs that differ in a setting are refused."""
    from experiments import calibration

    config = {"uncertainty": "large", "poses": 2, "attempts": 1, "particles": 100, "grasps": 20, "method": "stability", "seed": 1, "ablate": ""}

    def run(obj, trial, u):
        return {"object": obj, "uncertainty": "large", "trial": trial,
                "attempts_log": [{"pit": {"x": u, "y": u}, "stable": True, "touched": True}]}

    for name, runs in (("all", [run("box", 0, 0.01), run("box", 1, 0.02), run("cylinder", 0, 0.5), run("cylinder", 1, 0.6)]),
                       ("box", [run("box", 0, 0.5), run("box", 1, 0.3)])):
        (tmp_path / name).mkdir()
        (tmp_path / name / "calibration.json").write_text(json.dumps({"config": {**config, "objects": name}, "runs": runs}))
    merged = calibration.main(["--merge", str(tmp_path / "all" / "calibration.json"), str(tmp_path / "box" / "calibration.json"),
                               "--out", str(tmp_path / "merged"), "--quiet"])
    assert [(r["object"], r["trial"]) for r in merged["runs"]] == [("box", 0), ("box", 1), ("cylinder", 0), ("cylinder", 1)]
    rows = {(r["object"], r["axis"]): r for r in json.loads((tmp_path / "merged" / "calibration.json").read_text())["rows"]}
    assert rows["box", "x"]["pit"] == [0.5, 0.3] and rows["box", "x"]["coverage90"] == 1.0  # the earlier run's box held 0 of 2
    assert rows["cylinder", "y"]["pit"] == [0.5, 0.6]
    assert merged["config"]["merged_from"] == {"box": str(tmp_path / "box" / "calibration.json"), "cylinder": str(tmp_path / "all" / "calibration.json")}
    assert merged["config"]["seed"] == 1 and merged["elapsed_s"] is None
    (tmp_path / "box" / "calibration.json").write_text(json.dumps({"config": {**config, "seed": 0}, "runs": []}))
    with pytest.raises(SystemExit):
        calibration.main(["--merge", str(tmp_path / "all" / "calibration.json"), str(tmp_path / "box" / "calibration.json"),
                          "--out", str(tmp_path / "refused"), "--quiet"])


def test_calibration_pool_counts_the_runs_of_every_seed_together(tmp_path):
    """calibration --pool: the rows from all runs of files that differ in their seed alone;
    files sharing a seed, differing in another setting or holding other objects are refused."""
    from experiments import calibration

    config = {"uncertainty": "large", "poses": 2, "attempts": 1, "particles": 100, "grasps": 20, "method": "stability", "ablate": ""}

    def run(obj, trial, u):
        return {"object": obj, "uncertainty": "large", "trial": trial,
                "attempts_log": [{"pit": {"x": u, "y": u}, "stable": True, "touched": True}]}

    def write(name, seed, runs, **changes):
        (tmp_path / name).mkdir(exist_ok=True)
        (tmp_path / name / "calibration.json").write_text(json.dumps({"config": {**config, "seed": seed, **changes}, "runs": runs}))
        return str(tmp_path / name / "calibration.json")

    one = write("one", 1, [run("box", 0, 0.01), run("box", 1, 0.5), run("mug", 0, 0.5), run("mug", 1, 0.6)])
    two = write("two", 2, [run("box", 0, 0.3), run("box", 1, 0.99), run("mug", 0, 0.4), run("mug", 1, 0.7)])
    pooled = calibration.main(["--pool", one, two, "--out", str(tmp_path / "pooled"), "--quiet"])
    rows = {(r["object"], r["axis"]): r for r in pooled["rows"]}
    assert rows["box", "x"]["pit"] == [0.01, 0.5, 0.3, 0.99] and rows["box", "x"]["coverage90"] == 0.5 and rows["box", "x"]["n"] == 4
    assert rows["mug", "y"]["coverage50"] == 1.0
    assert pooled["config"]["seed"] == [1, 2] and pooled["config"]["poses"] == 4 and pooled["config"]["pooled_from"] == [one, two]
    for bad in (write("same", 1, []), write("other", 3, [], particles=200), write("box_only", 3, [run("box", 0, 0.5)])):
        with pytest.raises(SystemExit):
            calibration.main(["--pool", one, bad, "--out", str(tmp_path / "refused"), "--quiet"])


def test_a_refit_on_stored_data_keeps_their_provenance(tmp_path):
    """train_object(reuse_data=True) on a directory whose sidecar says how its data were made
    (densify_data's data_command, else the command that trained it) writes it into the new sidecar."""
    import dataclasses

    from probgrasp.gp.checkpoint import checkpoint_path
    from probgrasp.gp.dataset import GraspDataset
    from probgrasp.gp.models import TrainConfig
    from probgrasp.gp.training import train_object

    for old, expected in (({"command": "train", "data_command": "train && densify"}, "train && densify"), ({"command": "train"}, "train")):
        target = tmp_path / str(len(old)) / "box"
        target.mkdir(parents=True)
        for approach in ("side", "top"):  # a small slice of the shipped data, so that the fit takes seconds
            data = GraspDataset.load(checkpoint_path("box").parent / f"data_{approach}.npz")
            GraspDataset(**{f.name: getattr(data, f.name)[:120] for f in dataclasses.fields(GraspDataset)}).save(target / f"data_{approach}.npz")
        (target / "models.json").write_text(json.dumps(old))
        train_object("box", target / "models.pt", reuse_data=True, progress=False, config=TrainConfig(num_inducing=8, iterations=5))
        assert json.loads((target / "models.json").read_text())["data_command"] == expected


def test_densify_data_appends_grasps_near_the_centre(tmp_path):
    """densify_data copies an object's models directory and appends simulated grasps within a
    few sigma of the centred grasp to each type's data, the original grasps unchanged."""
    import numpy as np

    from experiments import densify_data
    from probgrasp.gp.checkpoint import checkpoint_path
    from probgrasp.gp.dataset import GraspDataset

    target = densify_data.main(["--object", "box", "--extra", "2", "--sigma", "0.005", "--workers", "1", "--out", str(tmp_path), "--quiet"])
    assert (target / "models.pt").is_file()
    for approach in ("side", "top"):
        old = GraspDataset.load(checkpoint_path("box").parent / f"data_{approach}.npz")
        new = GraspDataset.load(target / f"data_{approach}.npz")
        assert len(new) == len(old) + 2
        np.testing.assert_array_equal(new.relative[:len(old)], old.relative)
        assert np.all(np.abs(new.relative[len(old):, :2]) < 0.005 * 6) and set(np.unique(new.pads)) <= {0.0, 1.0}
    # the data's provenance, which a refit on them (train_models --reuse-data) keeps
    from probgrasp.gp.training import data_command

    shipped = json.loads(checkpoint_path("box").with_suffix(".json").read_text())
    assert data_command(target / "models.json") == (f"{shipped['command']} && python -m experiments.densify_data --object box "
                                                     f"--extra 2 --sigma 0.005 --seed 0 --out {tmp_path}")
    with pytest.raises(SystemExit):
        densify_data.main(["--object", "box", "--sigma", "0", "--out", str(tmp_path / "never")])


def test_attempt_pairs_correlate_only_where_their_errors_are_shared():
    """readings_at_truth's pairs: two attempts of one run with the same PITs at nearly the same
    relative pose correlate 1; independent PITs far apart near 0; attempts of different runs are
    never paired; a heading apart by more than PAIR_MAX_HEADING leaves the pair out."""
    import numpy as np

    from experiments.readings_at_truth import JOINT_NAMES, PAIR_EDGES_M, PAIR_MAX_HEADING, pair_rows

    rng = np.random.default_rng(0)
    runs = 400
    first = np.column_stack([rng.uniform(-0.02, 0.02, (runs, 2)), rng.uniform(-1, 1, runs)])
    near = np.arange(runs) < runs // 2
    second = first + np.where(near[:, None], [0.001, 0.0, 0.05], [0.05, 0.0, 0.05])
    second[-1, 2] += 2 * PAIR_MAX_HEADING  # one pair too far apart in heading
    r = np.stack([first, second], 1).reshape(-1, 3)
    run_of = np.repeat(np.arange(runs), 2)
    u_first = rng.uniform(size=runs)
    u_second = np.where(near, u_first, rng.uniform(size=runs))
    u = np.stack([u_first, u_second], 1).reshape(-1)
    pits = {name: (u, np.ones(2 * runs, dtype=bool)) for name in ("approach",) + JOINT_NAMES}
    bins = pair_rows(pits, r, run_of, symmetry=1)
    assert sum(b["pairs"] for b in bins) == runs - 1  # one pair per run, the one apart in heading left out
    assert bins[0]["pairs"] == runs // 2 and bins[0]["approach"] == pytest.approx(1.0) and bins[0]["joints"] == pytest.approx(1.0)
    far = next(b for b in bins if b["from_m"] <= 0.05 < (b["to_m"] or np.inf))
    assert far["pairs"] == runs // 2 - 1 and abs(far["approach"]) < 0.2
    assert all(b["approach"] is None for b in bins if 0 < b["pairs"] < 10 or b["pairs"] == 0)
    assert len(bins) == len(PAIR_EDGES_M) - 1
    # without a heading (the cylinder) the heading apart does not matter
    assert sum(b["pairs"] for b in pair_rows(pits, r, run_of, symmetry=0)) == runs


def test_repeat_rows_split_later_attempts_by_whether_they_repeat_an_earlier_one():
    """readings_at_truth's repeats: a later attempt within REPEAT_M of an earlier one of its run is
    a near repeat; its run's recorded PIT counts there, the others' under "other"."""
    import numpy as np

    from experiments.readings_at_truth import REPEAT_M, repeat_rows

    runs = [{"attempts_log": [{"pit": {"x": 0.5, "y": 0.5}}, {"pit": {"x": pit, "y": 0.5}}]} for pit in (0.5, 0.99, 0.6)]
    r = np.array([[0.0, 0.0, 0.0], [REPEAT_M / 2, 0.0, 0.0],  # run 0: a near repeat
                  [0.0, 0.0, 0.0], [3 * REPEAT_M, 0.0, 0.0],  # run 1: far
                  [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # run 2: the same point, another heading
    index = np.array([[0, 0], [0, 1], [1, 0], [1, 1], [2, 0], [2, 1]])
    (row,) = repeat_rows(runs, r, index, symmetry=1)
    assert row["attempt"] == 2 and row["repeat"]["n"] == 1 and row["other"]["n"] == 2
    assert row["repeat"]["x50"] == 1.0 and row["other"]["x90"] == 0.5 and row["other"]["x50"] == 0.5
    (row,) = repeat_rows(runs, r, index, symmetry=0)  # without a heading run 2 repeats too
    assert row["repeat"]["n"] == 2
