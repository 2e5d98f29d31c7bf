"""What a study's episodes say: success and attempts by method, the paired comparisons against
``stability``, the Holm-corrected decisions, the per-cell oracle bounds and room, expected
against realised information and the belief's prediction of its own success
(``probgrasp.study`` runs the episodes and writes these)."""

from __future__ import annotations

import numpy as np

from probgrasp.coverage import wilson
from probgrasp.decisions import ALPHA, bootstrap_means, decision, holm, paired_bootstrap, percentile_interval, sign_flip_pvalues
from probgrasp.runner import derive_seed


def by_attempt(episodes: list[dict], attempts: int, value) -> list[float]:
    """Mean over episodes of ``value(attempt_record)`` after each attempt; an episode that ended
    early keeps its last value."""
    table = np.empty((len(episodes), attempts))
    for i, ep in enumerate(episodes):
        values = [value(a) for a in ep["attempts"]]
        table[i] = values + [values[-1]] * (attempts - len(values))
    return table.mean(0).tolist()


BASELINE = "stability"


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
