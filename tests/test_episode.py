"""Episodes, the sweep runner and the study's tiny preset, on the shipped box models."""

import json
import math
from pathlib import Path

import pytest

from probgrasp.episode import run_episode
from probgrasp.paths import shipped_models_dir
from probgrasp.priors import gaussian_prior, large_uncertainty
from probgrasp.runner import Trial, derive_seed, run_trials
from experiments.sequential_grasping import main as study_main
from experiments.sequential_grasping import wilson

MODELS = shipped_models_dir()

SMALL = dict(num_particles=150, planner_options={"num_grasps": 40, "num_samples": 4})


def without_timings(episode: dict) -> dict:
    return {**episode, "attempts": [{k: v for k, v in a.items() if k != "timings"} for a in episode["attempts"]]}


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    path = tmp_path_factory.mktemp("episode") / "episode.rrd"
    return run_episode(large_uncertainty(), "box", "informative", true_pose=(0.015, -0.01, 0.4), attempts=2, seed=3, recording=path, **SMALL), path


def test_episode_record_has_the_documented_fields(episode):
    ep, _ = episode
    data = ep.to_dict()
    for key in ("object", "method", "seed", "true_pose", "success", "attempts_used", "attempts"):
        assert key in data
    assert 1 <= data["attempts_used"] <= 2 and data["attempts_used"] == len(data["attempts"])
    assert data["success"] == any(a["stable"] for a in data["attempts"])
    if data["success"]:
        assert data["attempts"][-1]["stable"]  # an attempt that holds ends the episode
    for a in data["attempts"]:
        for key in ("grasp", "mode", "expected_stability", "expected_entropy", "realised_entropy", "stable", "epsilon", "belief", "pose_error",
                    "approach_shortfall", "approach_stop", "touched", "update", "pit", "hand_pit", "true_stability"):
            assert key in a
        assert a["approach_stop"] in ("object", "table", "reached") and isinstance(a["touched"], bool)
        assert set(a["update"]) == {"ess_before_resampling", "resampled", "recovered", "bridges"} and 1 <= a["update"]["ess_before_resampling"] <= 150
        assert a["pit"] is None and a["hand_pit"] is None  # only a calibration episode records them
        assert 0.0 <= a["realised_entropy"] <= math.log(150) + 1e-9
        assert a["mode"] in ("explore", "exploit")
        assert 0.0 <= a["expected_stability"] <= 1.0 and 0.0 <= a["true_stability"] <= 1.0
        assert set(a["pose_error"]) == {"position", "angle"} and 0 <= a["pose_error"]["angle"] <= math.pi
        # The pose error is that of the belief mean after the update.
        mean = a["belief"]["mean"]
        assert a["pose_error"]["position"] == pytest.approx(math.hypot(mean[0] - 0.015, mean[1] + 0.01), rel=1e-9)
    json.dumps(data)


def test_episode_is_reproducible(episode):
    ep, _ = episode
    again = run_episode(large_uncertainty(), "box", "informative", true_pose=(0.015, -0.01, 0.4), attempts=2, seed=3, **SMALL)
    assert without_timings(again.to_dict()) == without_timings(ep.to_dict())


def test_episode_recording_holds_the_belief(episode):
    from probgrasp.record import read_recording

    ep, path = episode
    data = read_recording(path)
    for entity in ("world/belief/particles", "world/object", "world/hand/palm", "world/hand/contacts", "plots/entropy", "plots/pose_error_position"):
        assert entity in data, (entity, sorted(data))
    assert data["timelines"]["attempt"] == list(range(ep.attempts_used + 1))  # the prior, then every attempt
    weights = [w for w in data["world/belief/particles"]["weight"] if w is not None]
    assert len(weights) == ep.attempts_used + 1 and all(len(w) == 150 and abs(sum(w) - 1) < 1e-9 for w in weights)
    sim_time = data["timelines"]["sim_time"]
    assert len(sim_time) > 10 and sim_time == sorted(sim_time)  # frames within the attempts
    assert "world/sim/object" in data and "world/sim/hand/palm/f3_dist" in data
    logged = [v for v in data["plots/pose_error_position"]["Scalars:scalars"] if v is not None][1:]
    assert [v[0] if isinstance(v, list) else v for v in logged] == pytest.approx([a.pose_error["position"] for a in ep.attempts])


def test_a_calibration_episode_makes_every_attempt_and_records_the_cdf_at_the_truth():
    """``stop_on_success=False`` goes on after a grasp that held; ``calibration=True`` records the
    belief's CDF at the truth after each update and changes nothing else."""
    args = dict(true_pose=(0.0, 0.0, 0.0), attempts=2, seed=1, **SMALL)
    study = run_episode(large_uncertainty(), "box", "stability", **args)
    assert study.attempts_used == 1 and study.attempts[0].stable  # this pose's first grasp holds: a study stops there
    every = run_episode(large_uncertainty(), "box", "stability", stop_on_success=False, **args)
    measured = run_episode(large_uncertainty(), "box", "stability", stop_on_success=False, calibration=True, **args)
    assert every.attempts_used == measured.attempts_used == 2
    assert without_timings(every.to_dict())["attempts"][0] == without_timings(study.to_dict())["attempts"][0]
    plain = {k: v for k, v in without_timings(measured.to_dict()).items() if k != "attempts"}
    assert plain == {k: v for k, v in without_timings(every.to_dict()).items() if k != "attempts"}
    for a, b in zip(without_timings(measured.to_dict())["attempts"], without_timings(every.to_dict())["attempts"]):
        assert {k: v for k, v in a.items() if k not in ("pit", "hand_pit")} == {k: v for k, v in b.items() if k not in ("pit", "hand_pit")}
    for a in measured.attempts:
        assert set(a.pit) == {"x", "y", "theta"} and set(a.hand_pit) == {"x", "y"}  # the box has a heading (symmetry 2)
        assert all(0.0 <= v <= 1.0 for v in [*a.pit.values(), *a.hand_pit.values()])
    # The sweep runner passes both on to the episode.
    trial = Trial("box", "large", "stability", 0, 1, derive_seed(1, "pose"), 2, 150, 40, 4, stop_on_success=False, calibration=True)
    (run,) = run_trials([trial], workers=1, progress=False)
    assert len(run["attempts"]) == 2 and all(a["pit"] is not None and a["hand_pit"] is not None for a in run["attempts"])


def test_no_update_keeps_the_prior_and_physical_mode_runs():
    ep = run_episode(large_uncertainty(), "box", "no_update", true_pose=(0.03, 0.02, 1.0), attempts=2, seed=4, motion="physical", **SMALL)
    entropies = [a["belief"]["entropy"] for a in ep.to_dict()["attempts"]]
    assert all(h == pytest.approx(math.log(150)) for h in entropies)


@pytest.mark.parametrize("kwargs, match", [(dict(method="greedy"), "known: informative"), (dict(motion="teleport"), "known: static"),
                                           (dict(attempts=0), "positive")])
def test_bad_episode_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_episode(large_uncertainty(), "box", **{"method": "random", **kwargs, **SMALL})


def test_wilson_interval():
    lo, hi = wilson(7, 10)
    assert lo < 0.7 < hi and lo == pytest.approx(0.3968, abs=1e-3) and hi == pytest.approx(0.8922, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)


def test_an_option_given_wins_over_the_preset_and_the_oracle_runs_in_a_study(tmp_path):
    report = study_main(["--preset", "tiny", "--methods", "stability,known_pose", "--trials", "1", "--out", str(tmp_path),
                         "--workers", "1", "--quiet", "--record-trials", "0"])
    assert [(r["method"], r["trials"]) for r in report["rows"]] == [("stability", 1), ("known_pose", 1)]
    assert report["config"]["particles"] == 150  # the preset's, where the command line left the default


def test_study_tiny_preset(tmp_path):
    report = study_main(["--preset", "tiny", "--out", str(tmp_path), "--workers", "2", "--quiet"])
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["rows"] == report["rows"] and len(saved["rows"]) == 2
    for row in saved["rows"]:
        for key in ("object", "uncertainty", "method", "trials", "success_by_attempt", "success_ci", "entropy_by_attempt",
                    "pose_error_by_attempt", "explore_fraction"):
            assert key in row
        s = row["success_by_attempt"]
        assert len(s) == 2 and s[0] <= s[1] and all(lo <= v <= hi for v, (lo, hi) in zip(s, row["success_ci"]))
    # stability and informative on the same two trials: one comparison per metric, paired.
    metrics = [c["metric"] for c in saved["comparisons"]]
    assert metrics == ["success_by_attempt_1", "success_by_attempt_2", "mean_attempts"]
    rows = {r["method"]: r for r in saved["rows"]}
    for c in saved["comparisons"]:
        assert (c["method"], c["baseline"], c["trials"]) == ("informative", "stability", 2)
        assert c["ci95"][0] <= c["difference"] <= c["ci95"][1]
    assert saved["comparisons"][2]["difference"] == pytest.approx(rows["informative"]["mean_attempts"] - rows["stability"]["mean_attempts"])
    assert saved["comparisons"][0]["difference"] == pytest.approx(rows["informative"]["success_by_attempt"][0] - rows["stability"]["success_by_attempt"][0])
    info = {i["method"]: i for i in saved["information"]}
    assert set(info) == {"stability", "informative"} and all(i["attempts"] >= 2 and i["realised_mean"] >= 0 for i in info.values())
    for name in ("success.png", "entropy.png", "comparisons.png", "results.md", "episodes.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert "Against stability" in (tmp_path / "results.md").read_text()
    assert list((tmp_path / "recordings").glob("*.rrd"))
    # The stage totals are the sums of the episodes' per-attempt timings.
    episodes = json.loads((tmp_path / "episodes.json").read_text())
    plan = sum(a["timings"]["plan_s"] for ep in episodes for a in ep["attempts"])
    assert saved["stage_totals_s"]["plan_s"] == pytest.approx(plan) and set(saved["stage_totals_s"]) == {"plan_s", "execute_s", "update_s"}
    assert 0 < saved["stage_totals_s"]["execute_s"] < 2 * saved["elapsed_s"]
    assert saved["versions"]["models"]["box"] == json.loads((MODELS / "box" / "models.json").read_text())["checkpoint_sha256"]
    check_merge_in_stages(tmp_path, saved, episodes)


def write_stage(directory: Path, saved: dict, episodes: list, level: str, **versions) -> Path:
    """A copy of the tiny study's run as a stage that ran ``level`` (its episodes relabelled),
    from the committed code ``abc`` unless ``versions`` say otherwise."""
    directory.mkdir()
    config = {**saved["config"], "uncertainty": level}
    stamp = {"commit": "c1", "code": "abc", "dirty": False, "models": dict(saved["versions"]["models"]), **versions}
    (directory / "results.json").write_text(json.dumps({**saved, "config": config, "versions": stamp}))
    (directory / "episodes.json").write_text(json.dumps([{**e, "trial": {**e["trial"], "uncertainty": level}} for e in episodes]))
    return directory / "results.json"


def check_merge_in_stages(tmp_path: Path, saved: dict, episodes: list) -> None:
    # A study run in two stages of other cells is the study of both: each cell's rows as its stage had them.
    large = write_stage(tmp_path / "large", saved, episodes, "large")
    small = write_stage(tmp_path / "small", saved, episodes, "small")
    if saved["config"]["world"] == "pybullet":  # a stage from before --world: its grasps were made in PyBullet
        report = json.loads(small.read_text())
        small.write_text(json.dumps({**report, "config": {k: v for k, v in report["config"].items() if k != "world"}}))
    merged = study_main(["--merge", str(large), str(small), "--out", str(tmp_path / "merged"), "--quiet"])
    assert [(r["uncertainty"], r["method"]) for r in merged["rows"]] == [("large", "stability"), ("large", "informative"),
                                                                         ("small", "stability"), ("small", "informative")]
    assert [{**r, "uncertainty": "large"} for r in merged["rows"][2:]] == merged["rows"][:2] == saved["rows"]
    assert merged["elapsed_s"] is None and [s["uncertainty"] for s in merged["config"]["merged_from"]] == ["large", "small"]
    assert merged["versions"]["code"] == "abc" and merged["versions"]["commits"] == ["c1"] and len(merged["cells"]) == 2
    # Refused: a cell in two stages, other code, other models, uncommitted code, other settings.
    refused = [write_stage(tmp_path / "again", saved, episodes, "large"),
               write_stage(tmp_path / "code", saved, episodes, "very_large", code="def"),
               write_stage(tmp_path / "models", saved, episodes, "very_large", models={"box": "0" * 64}),
               write_stage(tmp_path / "dirty", saved, episodes, "very_large", dirty=True)]
    seed = write_stage(tmp_path / "seed", saved, episodes, "very_large")
    seed.write_text(json.dumps({**json.loads(seed.read_text()), "config": {**saved["config"], "uncertainty": "very_large", "seed": 9}}))
    world = write_stage(tmp_path / "world", saved, episodes, "very_large")
    world.write_text(json.dumps({**json.loads(world.read_text()), "config": {**saved["config"], "uncertainty": "very_large", "world": "elsewhere"}}))
    for path in refused + [seed, world]:
        with pytest.raises(SystemExit):
            study_main(["--merge", str(large), str(path), "--out", str(tmp_path / f"refused_{path.parent.name}"), "--quiet"])
    from probgrasp.study import merge_inputs

    with pytest.raises(ValueError, match=r"world/results.json differs from .*large/results.json in world"):
        merge_inputs([large, world])


def tiny_trials():
    return [Trial("box", "large", m, 0, derive_seed(1, m), derive_seed(1, "pose"), 1, 120, 30, 4) for m in ("informative", "random")]


def test_ray_backend_matches_local():
    pytest.importorskip("ray", reason="the distributed extra is not installed")
    local = run_trials(tiny_trials(), workers=1, backend="local", progress=False)
    remote = run_trials(tiny_trials(), workers=2, backend="ray", progress=False)
    assert [without_timings(e) for e in remote] == [without_timings(e) for e in local]


@pytest.mark.parametrize("method", ["stability", "informative", "lookahead"])
def test_very_large_uncertainty_episodes_do_not_crash(method):
    """Any heading and 4 cm per axis: grasps the planners choose may touch the object on the way
    to the pre-grasp pose; each is a reading, never a crash."""
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.priors import very_large_uncertainty

    models = load_models("box")
    for seed in range(3):
        ep = run_episode(very_large_uncertainty(), "box", method, attempts=2, seed=seed, models=models, num_particles=80,
                         planner_options={"num_grasps": 20, "num_samples": 2})
        assert 1 <= ep.attempts_used <= 2 and all(math.isfinite(a.realised_entropy) for a in ep.attempts)


def test_episode_takes_a_method_spec():
    ep = run_episode(large_uncertainty(), "box", "informative@tau=0.0", true_pose=(0.0, 0.0, 0.0), attempts=1, seed=1, **SMALL)
    assert ep.method == "informative@tau=0.0" and ep.attempts[0].mode == "exploit"  # tau 0 never explores
    with pytest.raises(ValueError, match="given again"):
        run_episode(large_uncertainty(), "box", "informative@num_grasps=10", attempts=1, **SMALL)


def test_the_known_pose_oracle_is_told_where_the_object_is():
    truth = (0.03, -0.02, 0.7)
    ep = run_episode(large_uncertainty(), "box", "known_pose", true_pose=truth, attempts=1, seed=5, **SMALL)
    grasp = ep.attempts[0].grasp
    assert (grasp["x"], grasp["y"]) == pytest.approx(truth[:2], abs=1e-9)


def test_a_belief_that_knows_the_pose_expects_the_stability_at_the_true_pose():
    truth = (0.01, -0.005, 0.3)
    sure = gaussian_prior(truth, sigma_xy=1e-5, kappa=1e8)  # every particle within 0.1 mm and 1e-4 rad of the truth
    ep = run_episode(sure, "box", "stability", true_pose=truth, attempts=1, seed=2, **SMALL)
    a = ep.attempts[0]
    assert a.expected_stability == pytest.approx(a.true_stability, abs=5e-3)
    broad = run_episode(large_uncertainty(), "box", "stability", true_pose=truth, attempts=1, seed=2, **SMALL).attempts[0]
    assert abs(broad.expected_stability - broad.true_stability) > 5e-3  # the check can fail: a wide belief expects otherwise
