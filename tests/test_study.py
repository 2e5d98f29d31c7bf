"""The study's pairing and paired statistics, on made-up episodes (no simulation)."""

import argparse

import numpy as np
import pytest

from probgrasp.decisions import paired_bootstrap
from probgrasp.study import add_arguments, check_arguments, make_trials
from probgrasp.study_stats import (cells, comparisons, decide, episode_metrics, family_resamples, information, stability_reliability,
                                   told_from)


def args_for(*argv):
    return add_arguments(argparse.ArgumentParser()).parse_args(["--out", "/tmp/unused", *argv])


def test_make_trials_pairs_methods_on_the_same_pose_and_seed():
    trials = make_trials(args_for("--objects", "box,mug", "--uncertainty", "large,very_large", "--trials", "3",
                                  "--methods", "stability, informative@tau=0.3,lookahead"))
    assert len(trials) == 2 * 2 * 3 * 3 and {t.method for t in trials} == {"stability", "informative@tau=0.3", "lookahead"}
    problems = {}
    for t in trials:
        problems.setdefault((t.object, t.uncertainty, t.trial), set()).add((t.pose_seed, t.seed))
    assert all(len(v) == 1 for v in problems.values())  # every method meets the same pose and seed
    assert len({next(iter(v)) for v in problems.values()}) == len(problems)  # and the problems differ


def fake_episode(method, trial, first_success, attempts=3, pose=(0.0, 0.0, 0.0), seed=None, entropies=((1.0, 0.5),)):
    used = first_success or attempts
    records = [{"stable": k + 1 == first_success, "expected_entropy": entropies[k % len(entropies)][0],
                "realised_entropy": entropies[k % len(entropies)][1]} for k in range(used)]
    return {"object": "box", "method": method, "trial": {"uncertainty": "large", "trial": trial}, "true_pose": list(pose),
            "seed": trial if seed is None else seed, "attempts": records}


def test_episode_metrics_count_a_failure_as_attempts_plus_one():
    assert episode_metrics(fake_episode("m", 0, 2), 3) == [0.0, 1.0, 1.0, 2.0]
    assert episode_metrics(fake_episode("m", 0, None), 3) == [0.0, 0.0, 0.0, 4.0]


def test_told_from_is_the_mean_of_attempts_capped_where_the_pose_is_told():
    episodes = [fake_episode("m", i, first) for i, first in enumerate([1, 2, 3, None, 2])]
    attempts = np.array([min(first, 4) for first in [1, 2, 3, 4, 2]], dtype=float)  # a failure counts 4
    metrics = np.array([episode_metrics(e, 3) for e in episodes])
    success = list(metrics[:, :3].mean(0))  # a row's success_by_attempt
    for told in (1, 2, 3, 4):
        assert told_from(success, told) == pytest.approx(np.minimum(attempts, told).mean())
    assert told_from(success, 4) == pytest.approx(metrics[:, 3].mean())  # the row's own mean attempts
    with pytest.raises(ValueError, match="attempt must be in 1..4"):
        told_from(success, 5)


def test_stability_reliability_by_hand():
    episodes = [fake_episode("m", i, first) for i, first in enumerate([1, 2, None])]
    for e, expected, truth in zip(episodes, [(0.8,), (0.2, 0.6), (0.4, 0.5, 0.3)], [(0.9,), (0.1, 0.7), (0.3, 0.2, 0.1)]):
        for a, x, t in zip(e["attempts"], expected, truth):
            a.update(expected_stability=x, true_stability=t)
    got = stability_reliability(episodes, 3)
    assert [g["attempts"] for g in got] == [3, 2, 1]
    assert got[0]["expected"] == pytest.approx(1.4 / 3) and got[0]["at_truth"] == pytest.approx(1.3 / 3) and got[0]["held"] == pytest.approx(1 / 3)
    assert got[1] == pytest.approx({"attempt": 2, "attempts": 2, "expected": 0.55, "at_truth": 0.45, "held": 0.5})
    assert got[2]["held"] == 0.0
    del episodes[2]["attempts"][0]["true_stability"]  # recorded before the model at the true pose was
    assert stability_reliability(episodes, 3)[0]["at_truth"] is None


def test_paired_bootstrap_equals_a_loop_and_is_seeded():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(30, 2))
    ci = paired_bootstrap(d, 500, seed=7)
    index = np.random.default_rng(7).integers(0, 30, size=(500, 30))
    means = np.array([[d[row, j].mean() for j in range(2)] for row in index])
    assert np.allclose(ci, np.percentile(means, [2.5, 97.5], axis=0).T)
    assert np.array_equal(ci, paired_bootstrap(d, 500, seed=7)) and not np.array_equal(ci, paired_bootstrap(d, 500, seed=8))
    assert np.allclose(paired_bootstrap(np.full((10, 1), 0.5), 100, seed=0), 0.5)  # no spread, no width
    assert (ci[:, 0] < d.mean(0)).all() and (d.mean(0) < ci[:, 1]).all()


def test_comparisons_are_paired_differences_by_hand():
    # stability holds at attempt 1 on trials 0, 1 and fails trial 2; lookahead holds at 2, 1, 3.
    episodes = [fake_episode("stability", t, f) for t, f in enumerate([1, 1, None])]
    episodes += [fake_episode("lookahead", t, f) for t, f in enumerate([2, 1, 3])]
    out = comparisons(episodes, ["box"], ["large"], ["stability", "lookahead"], 3, 1000, seed=0)
    by_metric = {c["metric"]: c for c in out}
    assert list(by_metric) == ["success_by_attempt_1", "success_by_attempt_2", "success_by_attempt_3", "mean_attempts"]
    assert by_metric["success_by_attempt_1"]["difference"] == pytest.approx(-1 / 3)
    assert by_metric["success_by_attempt_2"]["difference"] == pytest.approx(0.0)
    assert by_metric["success_by_attempt_3"]["difference"] == pytest.approx(1 / 3)
    assert by_metric["mean_attempts"]["difference"] == pytest.approx((2 + 1 + 3) / 3 - (1 + 1 + 4) / 3)
    for c in out:
        assert {"object", "uncertainty", "method", "baseline", "metric", "difference", "ci95"} <= set(c)
        assert (c["method"], c["baseline"], c["object"], c["uncertainty"]) == ("lookahead", "stability", "box", "large")
        assert c["ci95"][0] <= c["difference"] <= c["ci95"][1]
    assert by_metric["success_by_attempt_2"]["ci95"] == [0.0, 0.0]  # equal on every trial
    assert comparisons(episodes, ["box"], ["large"], ["lookahead"], 3, 100, seed=0) == []  # no baseline run
    episodes[3]["true_pose"] = [0.01, 0.0, 0.0]
    with pytest.raises(RuntimeError, match="do not share the true pose"):
        comparisons(episodes, ["box"], ["large"], ["stability", "lookahead"], 3, 100, seed=0)


def test_information_means_and_correlation():
    episodes = [fake_episode("m", 0, None, entropies=((1.0, 0.8), (2.0, 1.9), (3.0, 2.5)))]
    info = information(episodes)
    assert info["attempts"] == 3 and info["expected_mean"] == pytest.approx(2.0) and info["realised_mean"] == pytest.approx(5.2 / 3)
    assert info["correlation"] == pytest.approx(np.corrcoef([1, 2, 3], [0.8, 1.9, 2.5])[0, 1])
    assert information([fake_episode("m", 0, 1)])["correlation"] is None  # one attempt


@pytest.mark.parametrize("methods, message", [("stability,informative@tau=-1", "tau must be a finite number"),
                                              ("stability,lookahead@next_grasps=0", "next_grasps must be an int >= 1"),
                                              ("informative@gamma=2", "'gamma=2' is not OPTION=VALUE")])
def test_bad_method_specs_are_argument_errors(methods, message, capsys):
    parser = add_arguments(argparse.ArgumentParser())
    with pytest.raises(SystemExit):
        check_arguments(parser, parser.parse_args(["--out", "/tmp/unused", "--objects", "box", "--methods", methods]))
    err = capsys.readouterr().err
    assert "argument --methods: " in err and message in err


def test_decisions_and_cells_on_a_cell_where_one_planner_pays():
    # 40 trials: stability holds at attempt 2 (at 1 on every fourth), informative at 1 on all but
    # one, lookahead as stability; the second-attempt oracle holds at 1 where stability does, else at 2.
    n = 40
    firsts = {"stability": [1 if t % 4 == 0 else 2 for t in range(n)], "informative": [2 if t == 0 else 1 for t in range(n)],
              "lookahead": [1 if t % 4 == 0 else 2 for t in range(n)], "known_pose@from_attempt=2": [1 if t % 4 == 0 else 2 for t in range(n)],
              "known_pose": [1] * n}
    episodes = [fake_episode(m, t, f) for m, fs in firsts.items() for t, f in enumerate(fs)]
    methods = list(firsts)
    compared = comparisons(episodes, ["box"], ["large"], methods, 3, 2000, seed=0)
    decided = decide(compared, 2000, 0, episodes, 3)
    # The family is the planners' mean-attempts comparisons: not the oracles'.
    assert [d["method"] for d in decided] == ["informative", "lookahead"]
    by = {d["method"]: d for d in decided}
    base = np.mean(firsts["stability"])
    assert by["informative"]["difference"] == pytest.approx(np.mean(firsts["informative"]) - base)
    assert by["informative"]["ratio"] == pytest.approx(np.mean(firsts["informative"]) / base)
    assert by["informative"]["decision"] == "explores pays" and by["informative"]["p_holm"] < 0.05
    assert by["informative"]["ci_corrected"][1] < 0 and by["informative"]["level"] == pytest.approx(1 - 0.05 / 2)
    lo95, hi95 = next(c["ci95"] for c in compared if c["method"] == "informative" and c["metric"] == "mean_attempts")
    assert by["informative"]["ci_corrected"][0] <= lo95 and hi95 <= by["informative"]["ci_corrected"][1]  # wider: corrected
    assert by["lookahead"]["decision"] == "not decided" and by["lookahead"]["p_value"] == 1.0 and by["lookahead"]["p_holm"] == 1.0
    assert by["informative"]["resamples"] == 2000 == family_resamples(2000, 2)
    # A family of 60 needs its p-values resolved below 0.05 / 60 and 20 resamples in each corrected tail.
    assert family_resamples(2000, 60) == 48000 and 20 <= 48000 * 0.05 / (2 * 60)
    (cell,) = cells(episodes, ["box"], ["large"], methods, 3, decided, 2000, 0)
    assert cell["baseline_first_success"] == pytest.approx(0.25) and cell["baseline_mean_attempts"] == pytest.approx(base)
    assert cell["oracles"]["known_pose"]["mean_attempts"] == pytest.approx(1.0)
    assert cell["oracles"]["known_pose"]["gap"] == pytest.approx(base - 1.0)
    assert cell["room"] == pytest.approx(0.0) and not cell["has_room"] and cell["attainable_ratio"] == pytest.approx(1.0)
    assert cell["paper_claim"]["decision"] == "explores pays" and cell["best"]["method"] == "informative"
    assert cell["best"]["meets_target"]  # 1.025 / 1.75 attempts, corrected interval below 0


def test_the_paper_preset_is_the_sweeps_paper_sized_part():
    from probgrasp.planning import make_planner
    from probgrasp.study import FAIR_INFORMATIVE, PRESETS

    paper = PRESETS["paper"]
    assert (paper["objects"], paper["uncertainty"], paper["trials"], paper["attempts"]) == ("box,cylinder,mug", "small,large,very_large", 100, 5)
    methods = paper["methods"].split(",")
    assert len(methods) == 6 and {"stability", "informative", FAIR_INFORMATIVE, "known_pose", "known_pose@from_attempt=2"} <= set(methods)
    fair = make_planner(FAIR_INFORMATIVE)
    assert (fair.probe, fair.shake, fair.floor, fair.revalue, fair.num_samples, fair.tau) == (True, True, 0.5, True, 32, 0.6)
    assert [make_planner(m).oracle for m in methods].count(True) == 2
    # Options on the command line win over the preset's.
    args = args_for("--preset", "paper", "--objects", "soup_can", "--uncertainty", "extreme")
    from probgrasp.runner import apply_preset

    apply_preset(args, PRESETS, args_for())
    assert (args.objects, args.uncertainty, args.trials, args.methods) == ("soup_can", "extreme", 100, paper["methods"])
