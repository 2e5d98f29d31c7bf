"""The paper's study: success by attempt for every planner, object and uncertainty level.

    probgrasp study --objects box,cylinder,mug --uncertainty small,large,very_large \\
        --methods stability,informative,informative@tau=0.3,lookahead --trials 10 --attempts 4 \\
        --seed 0 --out logs/study [--workers 2] [--backend local|ray] [--address ADDR] [--preset tiny] \\
        [--models-dir DIR] [--bootstrap 2000] [--world pybullet|mujoco|replay:DIR] [--save-attempts DIR]

(``python -m experiments.sequential_grasping`` takes the same options.)

``--methods`` takes method specs (``probgrasp.planning.parse_method``): a planner name, or a
name with options, ``NAME@OPTION=VALUE[@OPTION=VALUE...]``; each spec is a method of its own,
labelled by its text, so ``informative@tau=0.3,informative@tau=0.9`` sweeps the threshold.

``--world`` says where the grasps are made (``probgrasp.sim.worlds``; ``pybullet`` by default).
``--save-attempts DIR`` writes each trial's attempts to ``DIR/<Trial.attempts_file>``
(``OBJECT_UNCERTAINTY_METHOD_TRIAL.jsonl``), and ``--world replay:DIR`` with the same settings
replays them, each trial its own file: the recorded run's episodes again.

Every (object, uncertainty, trial) has one true pose drawn from the prior and one episode seed,
shared by all methods (``make_trials``): the methods are compared on the same problems. Writes
``OUT/results.json``:

* ``rows``, one per (object, uncertainty, method): ``success_by_attempt`` (cumulative fraction
  of episodes that succeeded by attempt k), ``success_ci`` (95% Wilson intervals),
  ``mean_attempts`` (attempts to the first success, a failure counted as ``attempts + 1``) with
  its normal 95% interval ``mean_attempts_ci95``,
  ``mean_attempts_used`` (attempts made, a failure counted as ``attempts``),
  ``entropy_by_attempt`` and ``pose_error_by_attempt`` (means over episodes, an episode that
  ended early keeps its last value; the entropy is the particles' k-NN differential entropy,
  because the paper's discrete entropy of the weights is log N again after every resampling),
  ``explore_fraction``, and ``stability_reliability`` per attempt (the belief's expected
  stability of the grasps chosen, the stability model's at the true pose, and how many held);
* ``comparisons``, one per (object, uncertainty, method, baseline, metric) for every method
  against ``stability`` (when it ran): ``metric`` is ``success_by_attempt_<k>`` (k = 1..attempts)
  or ``mean_attempts``, ``difference`` the method's mean minus the baseline's over the paired
  trials, ``ci95`` its 95% paired bootstrap interval (trial indices resampled with replacement,
  ``--bootstrap`` times, seeded by ``--seed``) and ``p_value`` its two-sided sign-flip p-value,
  both uncorrected;
* ``decisions``: the family the results page states, every planner's (not an oracle's)
  mean-attempts comparison, Holm-corrected: ``p_holm``, the Bonferroni interval
  ``ci_corrected``, the ``ratio`` of mean attempts to the baseline's and the ``decision``
  ("explores pays", "explores costs", "not decided"; ``probgrasp.decisions``);
* ``cells``, one per (object, uncertainty): the baseline's first-attempt success, its gap to
  every oracle method (``known_pose``, told the true pose) with its interval, the ``room`` that
  information can win at all (its gap to ``known_pose@from_attempt=2``) and the best planner;
* ``information``, one per (object, uncertainty, method): the planner's expected posterior
  entropy of each attempt against the realised one (``expected_mean``, ``realised_mean``,
  ``correlation`` over attempts; discrete entropies of the weights, in nats), and for planners
  that revalue their choice, the choosing readings' value too (``chosen_mean``);
* ``versions``: the commit, the package's code (its tree hash) and every object's models checksum.

Also ``OUT/episodes.json`` (every episode), ``OUT/results.md`` (the rows' and the comparisons'
tables), ``OUT/success.png``, ``OUT/entropy.png``, ``OUT/comparisons.png`` (the differences
with their intervals) and recordings of the first ``--record-trials`` trials under
``OUT/recordings/``.

``--merge A/results.json B/results.json --out OUT`` writes the same outputs (no recordings) for
a study run in stages, each stage a run of other cells (objects and levels) with the same
settings (the world among them), the same committed code of the package and the same models (a
merge of anything else is refused):
``config.merged_from`` keeps each stage's time.
"""

from __future__ import annotations

import argparse
import copy
import os
import time
from pathlib import Path

import numpy as np

from probgrasp import checks
from probgrasp.coverage import wilson
from probgrasp.decisions import ALPHA, bootstrap_means, decision, holm, paired_bootstrap, percentile_interval, sign_flip_pvalues
from probgrasp.io import check_output_dir, write_json
from probgrasp.paths import ENV_VAR, user_models_dir
from probgrasp.runner import Trial, apply_preset, check_sweep_world, derive_seed, in_world, run_trials, sweep_output, unfinished
from probgrasp.sim.installed import DEFAULT_WORLD

# The fair variant of the paper's explore rule that the sweep runs beside it: candidates that
# probe, the shake outcome among the readings, a floor of half the best expected stability, the
# chosen grasp valued on independent readings, and readings enough for a stable choice
# (``experiments.benchmark_planning``, ``readings_effect``).
FAIR_INFORMATIVE = "informative@probe=1@shake=1@floor=0.5@revalue=1@num_samples=32"
SWEEP_METHODS = ",".join(["stability", "informative", FAIR_INFORMATIVE, "lookahead", "known_pose", "known_pose@from_attempt=2"])
PRESETS = {
    "tiny": dict(objects="box", uncertainty="large", methods="stability,informative", trials=2, attempts=2, particles=150,
                 grasps=40, samples=4, record_trials=1),
    # The paper-sized part of the regime sweep: the shipped objects at the paper's three levels.
    "paper": dict(objects="box,cylinder,mug", uncertainty="small,large,very_large", methods=SWEEP_METHODS, trials=100, attempts=5,
                  record_trials=0),
}


def by_attempt(episodes: list[dict], attempts: int, value) -> list[float]:
    """Mean over episodes of ``value(attempt_record)`` after each attempt; an episode that ended
    early keeps its last value."""
    table = np.empty((len(episodes), attempts))
    for i, ep in enumerate(episodes):
        values = [value(a) for a in ep["attempts"]]
        table[i] = values + [values[-1]] * (attempts - len(values))
    return table.mean(0).tolist()


BASELINE = "stability"


def names(text: str) -> list[str]:
    """A comma-separated option's entries, stripped."""
    return [item.strip() for item in text.split(",")]


def attempts_to_success(episode: dict, attempts: int) -> int:
    """The attempt (1-based) that first held, or ``attempts + 1`` if none did."""
    return next((k + 1 for k, a in enumerate(episode["attempts"]) if a["stable"]), attempts + 1)


def told_from(success_by_attempt: list[float], attempt: int) -> float:
    """Mean attempts to success of a planner that makes a method's attempts before ``attempt``
    and is then told the pose, so that its attempt ``attempt`` holds (as ``known_pose``'s do):
    ``1 + sum_{k < attempt} (1 - success_by_attempt[k - 1])``, the method's mean attempts with
    every episode capped at ``attempt``. ``success_by_attempt`` is a row's cumulative success
    (length T); ``attempt`` in 1..T+1 (T+1 gives the row's own mean attempts)."""
    if not 1 <= attempt <= len(success_by_attempt) + 1:
        raise ValueError(f"attempt must be in 1..{len(success_by_attempt) + 1}, got {attempt}")
    return 1.0 + sum(1.0 - s for s in success_by_attempt[:attempt - 1])


def episode_metrics(episode: dict, attempts: int) -> list[float]:
    """``[success by attempt 1, ..., success by attempt T, attempts to success]`` of one episode
    (``metric_names``)."""
    first = attempts_to_success(episode, attempts)
    return [float(first <= k) for k in range(1, attempts + 1)] + [float(first)]


def metric_names(attempts: int) -> list[str]:
    return [f"success_by_attempt_{k}" for k in range(1, attempts + 1)] + ["mean_attempts"]


def cell_episodes(episodes: list[dict], obj: str, unc: str, method: str) -> list[dict]:
    """The episodes of ``method`` in cell ``(obj, unc)``, in trial order."""
    return sorted((e for e in episodes if e["object"] == obj and e["trial"]["uncertainty"] == unc and e["method"] == method),
                  key=lambda e: e["trial"]["trial"])


def study_cells(objects: list[str], levels: list[str], present: set | None = None) -> list[tuple[str, str]]:
    """The (object, level) cells of a study in its order, only the ``present`` ones (default: all)."""
    return [(obj, unc) for obj in objects for unc in levels if present is None or (obj, unc) in present]


def paired_differences(episodes: list[dict], obj: str, unc: str, method: str, baseline: str, attempts: int) -> tuple[list[int], np.ndarray]:
    """The trials ``method`` and ``baseline`` both ran in cell ``(obj, unc)`` and the paired
    differences ``(n, m)`` of their ``metric_names``, method minus baseline. A trial whose two
    episodes do not share the true pose and seed raises ``RuntimeError`` (they would not be paired)."""
    mine, base = ({e["trial"]["trial"]: e for e in cell_episodes(episodes, obj, unc, m)} for m in (method, baseline))
    trials = sorted(set(mine) & set(base))
    for t in trials:
        a, b = mine[t], base[t]
        if a["true_pose"] != b["true_pose"] or a["seed"] != b["seed"]:
            raise RuntimeError(f"{obj}, {unc}, trial {t}: {method} and {baseline} episodes do not share the true pose and seed")
    diff = np.array([np.subtract(episode_metrics(mine[t], attempts), episode_metrics(base[t], attempts)) for t in trials])
    return trials, diff.reshape(len(trials), attempts + 1)


def comparisons(episodes: list[dict], objects: list[str], levels: list[str], methods: list[str], attempts: int,
                num_resamples: int, seed: int, present: set | None = None) -> list[dict]:
    """Every method against ``BASELINE`` on the same trials (none when the baseline did not run):
    paired differences of ``metric_names`` with paired bootstrap 95% intervals and sign-flip
    p-values (``probgrasp.decisions``), uncorrected; ``decide`` corrects a family of them. Only
    the ``present`` (object, level) cells (default: all)."""
    if BASELINE not in methods:
        return []
    out = []
    for obj, unc in study_cells(objects, levels, present):
        for method in methods:
            if method == BASELINE:
                continue
            trials, diff = paired_differences(episodes, obj, unc, method, BASELINE, attempts)
            ci = paired_bootstrap(diff, num_resamples, derive_seed(seed, "bootstrap", obj, unc, method))
            p = sign_flip_pvalues(diff, num_resamples, derive_seed(seed, "sign-flip", obj, unc, method))
            for j, metric in enumerate(metric_names(attempts)):
                out.append({"object": obj, "uncertainty": unc, "method": method, "baseline": BASELINE, "metric": metric,
                            "trials": len(trials), "difference": float(diff[:, j].mean()), "ci95": [float(ci[j, 0]), float(ci[j, 1])],
                            "p_value": float(p[j])})
    return out


def is_oracle(method: str) -> bool:
    from probgrasp.planning.planners import PLANNERS, parse_method

    return PLANNERS[parse_method(method)[0]].oracle


def oracle_from(method: str) -> int | None:
    """The attempt an oracle method knows the pose from (``known_pose``'s ``from_attempt``), or None."""
    from probgrasp.planning.planners import PLANNERS, parse_method

    name, options = parse_method(method)
    return options.get("from_attempt", PLANNERS[name].from_attempt) if PLANNERS[name].oracle else None


# Resamples per tail of a decision's corrected interval and p-value: a family of m comparisons
# needs p-values resolved well below ALPHA / m, and intervals at level 1 - ALPHA / m whose tails
# hold more than a few resamples.
TAIL_RESAMPLES = 20


def family_resamples(num_resamples: int, family_size: int) -> int:
    """Resamples for a family of ``family_size`` decisions: ``num_resamples``, or more where the
    corrected tails (``ALPHA / (2 m)``) would hold fewer than ``TAIL_RESAMPLES`` of them."""
    return max(num_resamples, int(np.ceil(TAIL_RESAMPLES * 2 * max(1, family_size) / ALPHA)))


def decide(compared: list[dict], num_resamples: int, seed: int, episodes: list[dict], attempts: int) -> list[dict]:
    """The study's decisions: the family of every planner's (not an oracle's) mean-attempts
    comparison against ``BASELINE``, each with its sign-flip p-value and Holm-adjusted p-value
    ``p_holm``, its Bonferroni interval ``ci_corrected`` (level ``1 - ALPHA / m``), both on
    ``family_resamples`` resamples (``resamples``), its ``ratio`` of mean attempts to the
    baseline's and its ``decision`` (``probgrasp.decisions.decision``). These are the
    comparisons the results page states."""
    family = [c for c in compared if c["metric"] == "mean_attempts" and not is_oracle(c["method"])]
    resamples = family_resamples(num_resamples, len(family))
    level = 1 - ALPHA / max(1, len(family))
    rows = []
    for c in family:
        obj, unc, method = c["object"], c["uncertainty"], c["method"]
        _, diff = paired_differences(episodes, obj, unc, method, BASELINE, attempts)
        attempts_diff = diff[:, -1:]
        p = float(sign_flip_pvalues(attempts_diff, resamples, derive_seed(seed, "sign-flip", obj, unc, method))[0])
        lo, hi = percentile_interval(bootstrap_means(attempts_diff, resamples, derive_seed(seed, "bootstrap", obj, unc, method)), level)[0]
        base = float(np.mean([attempts_to_success(e, attempts) for e in cell_episodes(episodes, obj, unc, BASELINE)]))
        rows.append({"object": obj, "uncertainty": unc, "method": method, "baseline": BASELINE, "trials": c["trials"],
                     "difference": c["difference"], "ratio": (base + c["difference"]) / base, "p_value": p,
                     "ci_corrected": [float(lo), float(hi)], "level": level, "resamples": resamples})
    for row, p_holm in zip(rows, holm([r["p_value"] for r in rows])):
        row["p_holm"] = float(p_holm)
        row["decision"] = decision(row["difference"], row["p_holm"])
    return rows


ROOM = 0.2  # attempts: a cell whose baseline is this far above the second-attempt oracle leaves room
TARGET_RATIO = 0.85  # a planner that needs at most this fraction of the baseline's attempts wins


def cells(episodes: list[dict], objects: list[str], levels: list[str], methods: list[str], attempts: int, decided: list[dict],
          num_resamples: int, seed: int, present: set | None = None) -> list[dict]:
    """One summary per (object, uncertainty): the baseline's first-attempt success (Wilson 95%)
    and mean attempts; every oracle method's mean attempts and the baseline's gap to it (paired
    95% interval); with a second-attempt oracle (``from_attempt=2``), the ``room`` (the gap to
    it), ``attainable_ratio`` (its mean attempts over the baseline's, paired 95% interval: no
    planner that plans its first grasp from the prior does better) and whether the room is at
    least ``ROOM``; the paper's claim (``informative``'s decision) and the best planner's."""
    if BASELINE not in methods:
        return []
    out = []
    for obj, unc in study_cells(objects, levels, present):
        base = cell_episodes(episodes, obj, unc, BASELINE)
        first = sum(bool(e["attempts"][0]["stable"]) for e in base)
        base_attempts = np.array([attempts_to_success(e, attempts) for e in base], dtype=float)
        cell = {"object": obj, "uncertainty": unc, "trials": len(base), "baseline": BASELINE,
                "baseline_first_success": first / len(base), "baseline_first_success_ci": list(wilson(first, len(base))),
                "baseline_mean_attempts": float(base_attempts.mean()), "oracles": {}}
        for oracle in (m for m in methods if is_oracle(m)):
            _, diff = paired_differences(episodes, obj, unc, BASELINE, oracle, attempts)
            gap = diff[:, -1:]
            ci = paired_bootstrap(gap, num_resamples, derive_seed(seed, "oracle", obj, unc, oracle))[0]
            mean = float(base_attempts.mean() - gap.mean())
            cell["oracles"][oracle] = {"from_attempt": oracle_from(oracle), "mean_attempts": mean, "gap": float(gap.mean()),
                                       "gap_ci95": [float(ci[0]), float(ci[1])]}
            if oracle_from(oracle) == 2:
                oracle_attempts = base_attempts - gap[:, 0]
                index = np.random.default_rng(derive_seed(seed, "ratio", obj, unc)).integers(0, len(gap), size=(num_resamples, len(gap)))
                ratios = oracle_attempts[index].mean(1) / base_attempts[index].mean(1)
                cell.update(room=float(gap.mean()), room_ci95=[float(ci[0]), float(ci[1])], has_room=bool(gap.mean() >= ROOM),
                            attainable_ratio=float(oracle_attempts.mean() / base_attempts.mean()),
                            attainable_ratio_ci95=[float(r) for r in np.percentile(ratios, [2.5, 97.5])])
        mine = [d for d in decided if d["object"] == obj and d["uncertainty"] == unc]
        paper = next((d for d in mine if d["method"] == "informative"), None)
        cell["paper_claim"] = None if paper is None else {k: paper[k] for k in ("difference", "ratio", "p_holm", "ci_corrected", "decision")}
        if mine:
            best = min(mine, key=lambda d: d["difference"])
            cell["best"] = {k: best[k] for k in ("method", "difference", "ratio", "p_holm", "ci_corrected", "decision")}
            cell["best"]["meets_target"] = bool(best["ratio"] <= TARGET_RATIO and best["ci_corrected"][1] < 0)
        out.append(cell)
    return out


def information(episodes: list[dict]) -> dict:
    """Expected against realised posterior entropy over every attempt of ``episodes``: the
    number of attempts, the mean of each, and their Pearson correlation (``None`` with fewer
    than 2 attempts or a constant series); over the attempts a planner revalued (``revalue``),
    the choosing readings' value beside (``revalued``; None without any)."""
    pairs = np.array([(a["expected_entropy"], a["realised_entropy"]) for ep in episodes for a in ep["attempts"]], dtype=float).reshape(-1, 2)
    correlation = None
    if len(pairs) >= 2 and pairs.std(0).min() > 0:
        correlation = float(np.corrcoef(pairs.T)[0, 1])
    revalued = np.array([(a["chosen_entropy"], a["expected_entropy"], a["realised_entropy"]) for ep in episodes for a in ep["attempts"]
                         if a.get("chosen_entropy") is not None], dtype=float).reshape(-1, 3)
    chosen = None
    if len(revalued):
        # The choosing readings' value of the chosen grasps, the independent readings' and the realised entropy.
        chosen = {"attempts": len(revalued), "chosen_mean": float(revalued[:, 0].mean()), "expected_mean": float(revalued[:, 1].mean()),
                  "realised_mean": float(revalued[:, 2].mean())}
    return {"attempts": len(pairs), "expected_mean": float(pairs[:, 0].mean()) if len(pairs) else None,
            "realised_mean": float(pairs[:, 1].mean()) if len(pairs) else None, "correlation": correlation, "revalued": chosen}


def normal_interval(values) -> list[float]:
    """The normal 95% interval of the mean of ``values``, ``mean +- 1.96 sd / sqrt(n)``."""
    v = np.asarray(values, dtype=float)
    half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
    return [float(v.mean() - half), float(v.mean() + half)]


def summarise(episodes: list[dict], attempts: int) -> dict:
    n = len(episodes)
    first_success = [next((k for k, a in enumerate(ep["attempts"]) if a["stable"]), None) for ep in episodes]
    counts = [sum(1 for f in first_success if f is not None and f <= k) for k in range(attempts)]
    modes = [a["mode"] for ep in episodes for a in ep["attempts"]]
    return {
        "trials": n,
        "success_by_attempt": [c / n for c in counts],
        "success_ci": [list(wilson(c, n)) for c in counts],
        # The differential entropy: the discrete one returns to log N after every resampling.
        "entropy_by_attempt": by_attempt(episodes, attempts, lambda a: a["belief"]["differential_entropy"]),
        "discrete_entropy_by_attempt": by_attempt(episodes, attempts, lambda a: a["belief"]["entropy"]),
        "pose_error_by_attempt": by_attempt(episodes, attempts, lambda a: a["pose_error"]["position"]),
        "angle_error_by_attempt": by_attempt(episodes, attempts, lambda a: a["pose_error"]["angle"]),
        "explore_fraction": sum(m == "explore" for m in modes) / max(1, len(modes)),
        "mean_attempts": float(np.mean([attempts_to_success(ep, attempts) for ep in episodes])),
        "mean_attempts_ci95": normal_interval([attempts_to_success(ep, attempts) for ep in episodes]),
        "mean_attempts_used": float(np.mean([ep["attempts_used"] for ep in episodes])),
        "stability_reliability": stability_reliability(episodes, attempts),
    }


def stability_reliability(episodes: list[dict], attempts: int) -> list[dict]:
    """Per attempt k = 1..``attempts`` (over the episodes that made it): ``attempts`` made,
    ``expected`` (the belief's mean expected stability of the grasps chosen), ``at_truth`` (the
    stability model's mean P(stable) of them at the true pose; None where an episode did not
    record it) and ``held`` (the fraction that held). The belief predicts its own success where
    ``expected`` matches ``held``; ``at_truth`` against ``held`` checks the stability model alone,
    so a gap between ``expected`` and ``at_truth`` is the belief's."""
    out = []
    for k in range(attempts):
        made = [ep["attempts"][k] for ep in episodes if len(ep["attempts"]) > k]
        if not made:
            break
        truth = [a.get("true_stability") for a in made]
        out.append({"attempt": k + 1, "attempts": len(made), "expected": float(np.mean([a["expected_stability"] for a in made])),
                    "at_truth": None if None in truth else float(np.mean(truth)), "held": float(np.mean([bool(a["stable"]) for a in made]))})
    return out


def make_trials(args) -> list[Trial]:
    """Every (object, uncertainty, trial, method); the true pose's seed and the episode's seed
    depend on (object, uncertainty, trial) only, so every method meets the same problems. Each
    is made in ``--world`` (a replay's directory: each trial's own file, ``runner.in_world``)."""
    trials = []
    for obj in names(args.objects):
        for unc in names(args.uncertainty):
            for trial in range(args.trials):
                pose_seed = derive_seed(args.seed, obj, unc, trial)
                for method in names(args.methods):
                    recording = None
                    if trial < args.record_trials:
                        recording = str(args.out / "recordings" / f"{obj}_{unc}_{method}_{trial}.rrd")
                    trials.append(Trial(obj, unc, method, trial, derive_seed(args.seed, obj, unc, trial, "episode"), pose_seed,
                                        args.attempts, args.particles, args.grasps, args.samples, args.motion, recording))
    return in_world(trials, args.world, args.save_attempts)


def plot(rows: list[dict], key: str, ylabel: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["object"], r["uncertainty"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    for ax, (obj, unc) in zip(axes[0], panels):
        for r in (r for r in rows if r["object"] == obj and r["uncertainty"] == unc):
            k = np.arange(1, len(r[key]) + 1)
            ax.plot(k, r[key], marker="o", label=r["method"])
            if key == "success_by_attempt":
                lo, hi = np.array(r["success_ci"]).T
                ax.fill_between(k, lo, hi, alpha=0.1)
        ax.set_title(f"{obj}, {unc} uncertainty")
        ax.set_xlabel("attempt")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_comparisons(comparisons: list[dict], path: Path) -> None:
    """Each method's difference from the baseline with its 95% interval, per metric, one panel
    per (object, uncertainty)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(c["object"], c["uncertainty"]) for c in comparisons})
    fig, axes = plt.subplots(1, max(1, len(panels)), figsize=(5.0 * max(1, len(panels)), 3.8), squeeze=False)
    for ax, (obj, unc) in zip(axes[0], panels):
        chosen = [c for c in comparisons if c["object"] == obj and c["uncertainty"] == unc]
        metrics = list(dict.fromkeys(c["metric"] for c in chosen))
        methods = list(dict.fromkeys(c["method"] for c in chosen))
        width = 0.8 / max(1, len(methods))
        for j, method in enumerate(methods):
            rows = [next(c for c in chosen if c["method"] == method and c["metric"] == m) for m in metrics]
            x = np.arange(len(metrics)) - 0.4 + width * (j + 0.5)
            d = np.array([r["difference"] for r in rows])
            lo, hi = np.array([r["ci95"] for r in rows]).T
            ax.errorbar(x, d, yerr=[d - lo, hi - d], fmt="o", capsize=3, label=method)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(np.arange(len(metrics)), [m.replace("success_by_attempt_", "success by ") for m in metrics], rotation=30, fontsize=7)
        ax.set_title(f"{obj}, {unc} uncertainty: minus {chosen[0]['baseline']}", fontsize=9)
        ax.set_ylabel("paired difference (95% CI)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def comparisons_markdown(comparisons: list[dict]) -> str:
    lines = ["| object | uncertainty | method | baseline | metric | trials | difference | 95% CI |", "|" + " --- |" * 8]
    for c in comparisons:
        lines.append(f"| {c['object']} | {c['uncertainty']} | {c['method']} | {c['baseline']} | {c['metric']} | {c['trials']} | "
                     f"{c['difference']:+.2f} | [{c['ci95'][0]:+.2f}, {c['ci95'][1]:+.2f}] |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict], attempts: int) -> str:
    head = "| object | uncertainty | method | trials | " + " | ".join(f"success by {k}" for k in range(1, attempts + 1)) + " | explore |"
    lines = [head, "|" + " --- |" * (5 + attempts)]
    for r in rows:
        cells = " | ".join(f"{v:.2f}" for v in r["success_by_attempt"])
        lines.append(f"| {r['object']} | {r['uncertainty']} | {r['method']} | {r['trials']} | {cells} | {r['explore_fraction']:.2f} |")
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The study's options (shared by ``probgrasp study`` and ``python -m experiments.sequential_grasping``)."""
    parser.add_argument("--objects", default="box,cylinder,mug", help="comma-separated object names")
    parser.add_argument("--uncertainty", default="small,large", help="comma-separated prior levels (small, large, very_large, extreme)")
    parser.add_argument("--methods", default="informative,stability,mean_pose,no_update,random,hybrid,lookahead",
                        help="comma-separated method specs: NAME or NAME@OPTION=VALUE[@OPTION=VALUE...], e.g. informative@tau=0.3")
    parser.add_argument("--trials", type=int, default=10, help="true poses per (object, uncertainty)")
    parser.add_argument("--attempts", type=int, default=4, help="attempts per episode")
    parser.add_argument("--seed", type=int, default=0, help="an int in [0, 2**32 - 1]")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="local", choices=["local", "ray"])
    parser.add_argument("--address", default=None, help="an existing Ray cluster (with --backend ray)")
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--grasps", type=int, default=100, help="candidate grasps per decision")
    parser.add_argument("--samples", type=int, default=8, help="simulated readings per candidate")
    parser.add_argument("--motion", default="static", choices=["static", "physical"])
    parser.add_argument("--world", default=DEFAULT_WORLD, metavar="SPEC",
                        help="where the grasps are made: pybullet, mujoco (pip install probgrasp[mujoco]) or replay:DIR, a "
                             "directory of attempts files, one per trial, as --save-attempts DIR writes them (default: pybullet "
                             "where installed, else mujoco)")
    parser.add_argument("--save-attempts", type=Path, default=None, metavar="DIR",
                        help="write every trial's attempts to DIR/OBJECT_UNCERTAINTY_METHOD_TRIAL.jsonl, for --world replay:DIR")
    parser.add_argument("--record-trials", type=int, default=1, help="record the first N trials of every row")
    parser.add_argument("--bootstrap", type=int, default=2000, help="paired bootstrap resamples of the comparisons' intervals")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None, help="a named preset's sizes, for the options left at their defaults")
    parser.add_argument("--models-dir", type=Path, default=None,
                        help=f"user models directory (default ${ENV_VAR}, then the shipped models)")
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="RESULTS_JSON",
                        help="write OUT from these runs' results.json instead of running (each object from the last run that has it)")
    parser.add_argument("--resume", action="store_true", help="continue the unfinished run in --out from its journal")
    parser.add_argument("--quiet", action="store_true")
    return parser


def stage_totals(episodes: list[dict]) -> dict:
    """Seconds spent planning, simulating and updating, summed over every attempt of every
    episode (so over all workers: compare with ``elapsed_s`` times the worker count)."""
    return {stage: float(sum(a["timings"][stage] for ep in episodes for a in ep["attempts"])) for stage in ("plan_s", "execute_s", "update_s")}


def run(args: argparse.Namespace) -> dict:
    """Run the study described by parsed ``args`` (``add_arguments``) and write its outputs."""
    apply_preset(args, PRESETS, add_arguments(argparse.ArgumentParser()).parse_args(["--out", str(args.out)]))
    if args.models_dir is not None:
        # The trials run in worker processes (spawned, or Ray's), which inherit the environment.
        os.environ[ENV_VAR] = str(user_models_dir(args.models_dir))

    started = time.perf_counter()
    with sweep_output(args.out, args.resume, args.save_attempts) as journal:
        episodes = run_trials(make_trials(args), workers=args.workers, backend=args.backend, address=args.address, progress=not args.quiet,
                              journal=journal)
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k not in ("func", "resume")}
        return write_results(args.out, config, episodes, time.perf_counter() - started, args.quiet)


def code_and_models(objects: list[str]) -> dict:
    """What the study's numbers rest on: the git commit it ran from and the tree hash of the
    package's code at it (``code``; None outside a checkout), whether the package's files differ
    from it (``dirty``), and every object's models checksum."""
    import json
    import subprocess

    from probgrasp.gp.checkpoint import checkpoint_path, sidecar_path

    package = Path(__file__).resolve().parent
    git = lambda *a: subprocess.run(["git", *a], cwd=package, capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    commit = code = dirty = None
    try:
        commit, code = git("rev-parse", "HEAD"), git("rev-parse", f"HEAD:{package.name}")
        dirty = bool(git("status", "--porcelain", "--", "."))
    except (OSError, subprocess.CalledProcessError):
        pass
    models = {obj: json.loads(sidecar_path(checkpoint_path(obj)).read_text())["checkpoint_sha256"] for obj in objects}
    return {"commit": commit, "code": code, "dirty": dirty, "models": models}


def write_results(out: Path, config: dict, episodes: list[dict], elapsed_s: float | None, quiet: bool, versions: dict | None = None,
                  cells_present: set | None = None) -> dict:
    """Summarise ``episodes`` of the study ``config`` (its objects, levels, methods, attempts,
    bootstrap and seed) and write ``OUT/results.json``, ``episodes.json``, ``results.md`` and the
    plots; returns the report (``elapsed_s`` None for a merge of runs made in stages, whose
    ``cells_present`` are the (object, level) cells they ran; every cell otherwise)."""
    objects, levels, methods = names(config["objects"]), names(config["uncertainty"]), names(config["methods"])
    attempts = config["attempts"]
    present = cells_present if cells_present is not None else {(o, u) for o in objects for u in levels}
    rows, info = [], []
    for obj, unc in study_cells(objects, levels, present):
        for method in methods:
            chosen = cell_episodes(episodes, obj, unc, method)
            rows.append({"object": obj, "uncertainty": unc, "method": method, **summarise(chosen, attempts)})
            info.append({"object": obj, "uncertainty": unc, "method": method, **information(chosen)})
    compared = comparisons(episodes, objects, levels, methods, attempts, config["bootstrap"], config["seed"], present)
    decided = decide(compared, config["bootstrap"], config["seed"], episodes, attempts)
    report = {"config": config, "versions": versions if versions is not None else code_and_models(objects), "rows": rows,
              "comparisons": compared, "decisions": decided,
              "cells": cells(episodes, objects, levels, methods, attempts, decided, config["bootstrap"], config["seed"], present),
              "information": info, "elapsed_s": elapsed_s, "stage_totals_s": stage_totals(episodes)}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", report, indent=1)
    write_json(out / "episodes.json", episodes, indent=1)
    tables = markdown(rows, attempts) + (f"\nAgainst {BASELINE}, paired over trials:\n\n" + comparisons_markdown(compared) if compared else "")
    (out / "results.md").write_text(tables)
    plot(rows, "success_by_attempt", "success by attempt", out / "success.png")
    plot(rows, "entropy_by_attempt", "differential entropy (nats)", out / "entropy.png")
    if compared:
        plot_comparisons(compared, out / "comparisons.png")
    if not quiet:
        print(tables)
        totals = report["stage_totals_s"]
        took = "" if elapsed_s is None else f" in {elapsed_s:.0f} s"
        print(f"wrote {out / 'results.json'}{took} (summed over workers: planning {totals['plan_s']:.0f} s, "
              f"simulation {totals['execute_s']:.0f} s, belief updates {totals['update_s']:.0f} s)")
    return report


# Settings that runs must share to merge (a cell's episodes depend on these, its object and level only).
MERGE_KEYS = ("methods", "trials", "attempts", "seed", "particles", "grasps", "samples", "motion", "world", "bootstrap", "code")


def merge_inputs(paths: list[Path]) -> list[tuple[str, dict]]:
    """``(path, config)`` of each run to merge; ``ValueError`` for a path that is not a study's
    ``results.json`` beside its ``episodes.json``, a run from uncommitted code, runs that differ in
    ``MERGE_KEYS`` (the package's code among them) or share a cell (``merge`` checks the models)."""
    import json

    from probgrasp.io import check_mergeable

    configs, seen = [], {}
    for path in paths:
        if not path.is_file() or not (path.parent / "episodes.json").is_file():
            raise ValueError(f"{path} is not a study's results.json beside its episodes.json")
        report = json.loads(path.read_text())
        config = {"world": "pybullet", **report["config"], "versions": report.get("versions")}  # a run from before --world was in PyBullet
        if config["versions"] is None or config["versions"].get("dirty") is not False:
            raise ValueError(f"{path} was not run from committed code (its versions: {config['versions']})")
        config["code"] = config["versions"]["code"]
        for obj in names(config["objects"]):
            for unc in names(config["uncertainty"]):
                if (obj, unc) in seen:
                    raise ValueError(f"{path} and {seen[obj, unc]} both hold {obj} at {unc} uncertainty")
                seen[obj, unc] = str(path)
        configs.append((str(path), config))
    check_mergeable(configs, MERGE_KEYS)
    return configs


def merge(paths: list[Path], out: Path, quiet: bool) -> dict:
    """One study from runs made in stages (``merge_inputs`` checks them: the same settings, code
    and models, no cell twice): a trial's pose and seed derive from the seed, the object, the
    level and the trial index (``make_trials``), so the merge is the study of all their cells,
    and each stage's time and stage totals are kept. Recordings are not copied."""
    import json

    configs = merge_inputs(paths)
    episodes, stages_run = [], []
    for path, config in configs:
        episodes += json.loads((Path(path).parent / "episodes.json").read_text())
        report = json.loads(Path(path).read_text())
        stages_run.append({"results": path, "objects": config["objects"], "uncertainty": config["uncertainty"],
                           "elapsed_s": report.get("elapsed_s"), "workers": config.get("workers"), "stage_totals_s": report.get("stage_totals_s")})
    objects = list(dict.fromkeys(o for _, c in configs for o in names(c["objects"])))
    levels = list(dict.fromkeys(u for _, c in configs for u in names(c["uncertainty"])))
    models: dict = {}
    for path, c in configs:
        for obj, sha in c["versions"]["models"].items():
            if models.setdefault(obj, sha) != sha:
                raise ValueError(f"{path} used other {obj} models than an earlier run ({sha[:12]} against {models[obj][:12]})")
    config = {**configs[0][1], "objects": ",".join(objects), "uncertainty": ",".join(levels), "out": str(out), "merged_from": stages_run}
    versions = {"commits": list(dict.fromkeys(c["versions"]["commit"] for _, c in configs)), "code": config.pop("code"), "dirty": False,
                "models": models}
    config.pop("versions")
    present = {(e["object"], e["trial"]["uncertainty"]) for e in episodes}
    return write_results(out, config, episodes, None, quiet, versions=versions, cells_present=present)


def check_output(parser: argparse.ArgumentParser, out: Path) -> None:
    """``parser.error`` unless a run can write into ``out`` (``probgrasp.io.check_output_dir``)."""
    try:
        check_output_dir(out, "directory")
    except ValueError as e:
        parser.error(f"argument --out: {e}")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """What argparse cannot check alone, before any work: counts, the seed, the models directory
    (it must exist), the output paths (writable), the objects, methods and uncertainty levels, the
    world (a replay's directory must hold every trial's file) (``parser.error`` names the option
    and the value)."""
    for name in ("trials", "attempts", "particles", "grasps", "samples", "workers", "bootstrap"):
        if getattr(args, name) < 1:
            parser.error(f"argument --{name}: must be a positive integer, got {getattr(args, name)}")
    if args.record_trials < 0:
        parser.error(f"argument --record-trials: must be a non-negative integer, got {args.record_trials}")
    try:
        checks.seed(args.seed)
    except ValueError as e:
        parser.error(f"argument --seed: {e}")
    if args.models_dir is not None and not args.models_dir.is_dir():
        parser.error(f"argument --models-dir: no directory at {args.models_dir}")
    check_output(parser, args.out)
    if args.save_attempts is not None:
        try:
            check_output_dir(args.save_attempts, "directory")
        except ValueError as e:
            parser.error(f"argument --save-attempts: {e}")
    if unfinished(args.out) and not args.resume:
        parser.error(f"argument --out: {args.out} holds the journal of an unfinished run: add --resume to continue it, or choose "
                     f"another directory")
    from probgrasp.planning.planners import make_planner
    from probgrasp.priors import PRIORS
    from probgrasp.sim.objects import get_object

    for obj in names(args.objects):
        try:
            get_object(obj, models_dir=args.models_dir)
        except ValueError as e:
            parser.error(f"argument --objects: {e}")
    unknown = [v for v in names(args.uncertainty) if v not in PRIORS]
    if unknown:
        parser.error(f"argument --uncertainty: unknown {', '.join(unknown)}; known: {', '.join(PRIORS)}")
    for option in ("objects", "uncertainty", "methods"):
        given = names(getattr(args, option))
        if len(set(given)) < len(given):
            parser.error(f"argument --{option}: {getattr(args, option)!r} names an entry twice")
    for spec in names(args.methods):
        try:
            make_planner(spec)  # the spec's syntax, planner, options and their ranges
        except ValueError as e:
            parser.error(f"argument --methods: {e}")
    planned = copy.copy(args)  # the trials as the run will make them: with the preset's sizes
    apply_preset(planned, PRESETS, add_arguments(argparse.ArgumentParser()).parse_args(["--out", str(args.out)]))
    try:
        check_sweep_world(args.world, make_trials(planned))  # a replay: every trial's attempts file is there
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as e:
        parser.error(f"argument --world: {e}")


def main(argv=None) -> dict:
    parser = add_arguments(argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter))
    args = parser.parse_args(argv)
    if args.merge is not None:
        check_output(parser, args.out)
        try:
            return merge(args.merge, args.out, args.quiet)
        except ValueError as e:
            parser.error(f"argument --merge: {e}")
    check_arguments(parser, args)
    return run(args)


if __name__ == "__main__":
    main()
