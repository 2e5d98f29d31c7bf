"""The study's results page: its runs' versions and stages, where information can pay (the
oracle bounds, the room, why no planner wins), the decisions, success by attempt, expected
against realised information and the belief's prediction of its own success, with figures."""

from __future__ import annotations

import math
from pathlib import Path

from experiments._pages import Figures, Result, figure, interval, num, pyplot, save_figure, secs, table
from probgrasp.study_stats import BASELINE, ROOM, TARGET_RATIO, told_from


def study_config(config: dict) -> str:
    return (f"{config.get('trials')} trials per row, {config.get('attempts')} attempts, {config.get('particles')} particles, "
            f"{config.get('grasps')} candidates, {config.get('samples')} readings per candidate, `{config.get('motion', 'static')}` motion, "
            f"seed {config.get('seed')}" + (" (merged, each object from its own run)" if config.get("merged_from") else "") + ".")


def study_versions(d: dict) -> str:
    v = d.get("versions") or {}
    if not v:
        return ""
    models = ", ".join(f"{o} `{sha[:12]}`" for o, sha in v.get("models", {}).items())
    return f"Every row from one model version: the package's code `{str(v.get('code'))[:12]}` and the models {models}.\n"


def study_stages(d: dict) -> str:
    stages = (d.get("config") or {}).get("merged_from")
    if not isinstance(stages, list):
        totals = d.get("stage_totals_s") or {}
        return (f"One run: {secs(d.get('elapsed_s'))} with {(d.get('config') or {}).get('workers')} workers (summed over workers: planning "
                f"{secs(totals.get('plan_s'))}, simulation {secs(totals.get('execute_s'))}, belief updates {secs(totals.get('update_s'))}).\n")
    rows = [[f"`{st['results']}`", st["objects"], st["uncertainty"], secs(st.get("elapsed_s")), st.get("workers"),
             secs((st.get("stage_totals_s") or {}).get("plan_s")), secs((st.get("stage_totals_s") or {}).get("execute_s")),
             secs((st.get("stage_totals_s") or {}).get("update_s"))] for st in stages]
    total = sum(st.get("elapsed_s") or 0 for st in stages)
    return (f"Run in {len(stages)} stages, {secs(total)} in all (the planning, simulation and belief-update seconds are summed over the "
            "workers):\n\n" + table(["stage", "objects", "levels", "wall time", "workers", "planning", "simulation", "updates"], rows))


def has_room(cell: dict) -> str:
    return "-" if cell.get("room") is None else "yes" if cell.get("has_room") else "no"


def verdict(cell: dict, rows: list[dict]) -> tuple[str, str]:
    """``(kind, text)``: whether a planner in ``cell`` met the target, or why none could.

    ``kind`` is ``"met"``; ``"no oracle"`` (the run had no second-attempt oracle); ``"no room"``;
    ``"bounded"`` (the second-attempt oracle itself needs more than ``TARGET_RATIO`` of the
    baseline's attempts); ``"noise"`` (the room is smaller than what a win needs: the target's
    ``1 - TARGET_RATIO`` of the baseline's attempts, and the corrected interval's half-width at
    these trials, estimated from the best planner's); ``"second attempt"`` (the room is the second
    attempt's: the baseline told the pose from attempt 3, ``told_from`` its row in ``rows``, needs
    more than ``TARGET_RATIO`` of its attempts, so a win must come by attempt 2, where the
    baseline's grasps are the most stable under the prior and under the belief its first attempt
    left); or ``"untaken"`` (room a planner could take, and none does)."""
    best = cell.get("best")
    if best is None:
        return "no oracle", "-"
    said = f"`{best['method']}` needs {num(best['ratio'], 2)} of stability's attempts (corrected interval {interval(best['ci_corrected'], 2, True)})"
    if best.get("meets_target"):
        return "met", said
    if cell.get("room") is None:
        return "no oracle", f"no second-attempt oracle in this run; best {said}"
    if not cell.get("has_room"):
        return "no room", f"no room: stability is {num(cell['room'], 2)} {interval(cell.get('room_ci95'), 2)} attempts above the second-attempt oracle"
    if (cell.get("attainable_ratio") or 0) > TARGET_RATIO:
        return "bounded", f"the second-attempt oracle itself needs {num(cell['attainable_ratio'], 3)} of stability's attempts (> {TARGET_RATIO})"
    base = cell["baseline_mean_attempts"]
    target, half = (1 - TARGET_RATIO) * base, (best["ci_corrected"][1] - best["ci_corrected"][0]) / 2
    need = max(target, half)
    if cell["room"] < need:
        return "noise", (f"within the noise: a win needs {num(need, 2)} attempts (the larger of {1 - TARGET_RATIO:.2f} of stability's "
                         f"attempts, {num(target, 2)}, and the corrected half-width at {cell['trials']} trials, {num(half, 2)}), more "
                         f"than the room, {num(cell['room'], 2)}")
    row = next((x for x in rows if (x["object"], x["uncertainty"], x["method"]) == (cell["object"], cell["uncertainty"], BASELINE)), None)
    late = row and len(row["success_by_attempt"]) >= 2 and told_from(row["success_by_attempt"], 3) / base  # a one-attempt study has no second
    if late and late > TARGET_RATIO:
        return "second attempt", (f"the room is the second attempt's: told the pose from attempt 3, stability would need {num(late, 3)} "
                                  f"of its attempts (> {TARGET_RATIO}), so a win must come by attempt 2: a first grasp whose readings make "
                                  "the second hold more often than stability's second does, or a second grasp that holds more often "
                                  f"than the most stable one under the same belief; best {said}")
    return "untaken", (f"room a planner could take (a win needs {num(need, 2)} attempts, {100 * need / cell['room']:.0f}% of the room, "
                       f"{num(cell['room'], 2)}), and none does: best {said}")


def study_cells(r: Result, figures: Figures) -> list[str]:
    d = r.data
    cells, decided = d.get("cells") or [], d.get("decisions") or []
    if not cells:
        return []
    out = ["### Where information can pay\n",
           "Per cell: `stability`'s first-attempt success (95% Wilson interval) and mean attempts; the oracle bounds, `known_pose` told "
           "the true pose from the first attempt and from the second (`known_pose@from_attempt=2`, the best a planner that must plan its "
           f"first grasp from the prior can do); the room (stability minus the second-attempt oracle, paired 95% interval; a cell has room "
           f"at {ROOM} attempts or more) and the attainable ratio (the second-attempt oracle's mean attempts over stability's):\n"]
    rows = []
    for c in cells:
        oracles = c.get("oracles", {})
        first = next((o for o in oracles.values() if o.get("from_attempt") == 1), None)
        second = next((o for o in oracles.values() if o.get("from_attempt") == 2), None)
        rows.append([c["object"], c["uncertainty"], f"{num(c['baseline_first_success'], 2)} {interval(c['baseline_first_success_ci'], 2)}",
                     num(c["baseline_mean_attempts"], 2), num(first and first["mean_attempts"], 2), num(second and second["mean_attempts"], 2),
                     f"{num(c.get('room'), 2)} {interval(c.get('room_ci95'), 2)}", has_room(c),
                     f"{num(c.get('attainable_ratio'), 2)} {interval(c.get('attainable_ratio_ci95'), 2)}"])
    out.append(table(["object", "level", "stability success at 1", "stability attempts", "oracle", "oracle from 2", "room", "room >= 0.2",
                      "attainable ratio"], rows))
    if any(c.get("room") is not None for c in cells):
        name = figures.add(f"study-{r.name}-room.png", lambda path, cells=cells: plot_room(cells, path))
        out.append(f"The room per cell with its paired 95% interval (the dashed line: {ROOM} attempts):\n\n" + figure(name, "room per cell"))
    name = figures.add(f"study-{r.name}-attempts.png", lambda path, rows=d.get("rows", []), cells=cells: plot_attempts(rows, cells, path))
    out.append("Mean attempts per method (95% normal intervals), with the oracles' lines:\n\n" + figure(name, "mean attempts per method and cell"))
    if decided:
        m = len(decided)
        out.append("### Decisions\n")
        out.append(f"Every planner against `stability`, in mean attempts: the family of all {m} comparisons this page states, decided "
                   f"by Holm's correction at 0.05 over sign-flip p-values; the corrected interval is Bonferroni's (level 1 - 0.05/{m}), "
                   "so one that excludes 0 is a Holm rejection too:\n")
        out.append(table(["object", "level", "method", "difference", "ratio", "corrected interval", "p", "Holm p", "decision"],
                         [[x["object"], x["uncertainty"], x["method"], num(x["difference"], 2, True), num(x["ratio"], 2),
                           interval(x["ci_corrected"], 2, True), f"{x['p_value']:.4f}", f"{x['p_holm']:.4f}", x["decision"]] for x in decided]))
        out.append("Per cell, the paper's claim (`informative`, the paper's rule) and whether any planner needs at most "
                   f"{TARGET_RATIO} of stability's attempts with its corrected interval below 0, or why none can: no room; the "
                   "second-attempt oracle itself above the target; the room within the noise (smaller than a win needs: "
                   f"{1 - TARGET_RATIO:.2f} of stability's attempts, and the corrected interval's half-width at these trials); or the "
                   "room the second attempt's (stability told the pose from attempt 3, its episodes capped there, would still need more "
                   f"than {TARGET_RATIO} of its attempts, so a win must come by attempt 2, where stability's first grasp is the most "
                   "stable under the prior and its second the most stable under the belief the first left):\n")
        out.append(table(["object", "level", "room", "paper's rule", "Holm p", "best planner, or why none"],
                         [[c["object"], c["uncertainty"], has_room(c),
                           (c.get("paper_claim") or {}).get("decision", "-"), f"{(c.get('paper_claim') or {}).get('p_holm', float('nan')):.4f}",
                           verdict(c, d.get("rows", []))[1]] for c in cells]))
    return out


def study_page(results: list[Result], figures: Figures) -> str:
    out = []
    for r in results:
        d = r.data
        rows = d.get("rows", [])
        attempts = max((len(x["success_by_attempt"]) for x in rows), default=0)
        out.append(f"## {r.name}\n")
        out.append(study_versions(d) + study_stages(d))
        out += study_cells(r, figures)
        out.append("### Success by attempt\n")
        out.append(study_config(d.get("config", {})) + " Success by attempt (cumulative), mean attempts to the first success (a failure "
                   "counted as attempts + 1) and the share of attempts that explored:\n")
        out.append(table(["object", "uncertainty", "method", "trials"] + [f"success by {k}" for k in range(1, attempts + 1)] + ["mean attempts", "explore"],
                         [[x["object"], x["uncertainty"], x["method"], x["trials"]] + [num(v, 2) for v in x["success_by_attempt"]]
                          + [num(x.get("mean_attempts"), 2), num(x.get("explore_fraction"), 2)] for x in rows]))
        if rows:
            name = figures.add(f"study-{r.name}-success.png", lambda path, rows=rows: plot_success(rows, path))
            out.append("Success by attempt with 95% Wilson intervals:\n\n" + figure(name, "success by attempt"))
        mean = [c for c in d.get("comparisons", []) if c.get("metric") == "mean_attempts"]
        if mean and not d.get("decisions"):
            out.append(f"Against `{mean[0]['baseline']}`, paired over trials: the difference in mean attempts (negative: fewer) with its paired "
                       "bootstrap 95% interval; every metric's comparison is in the file's `comparisons`:\n")
            out.append(table(["object", "uncertainty", "method", "baseline", "trials", "difference", "95% CI"],
                             [[c["object"], c["uncertainty"], c["method"], c["baseline"], c["trials"], num(c["difference"], 2, True),
                               interval(c["ci95"], 2, True)] for c in mean]))
            name = figures.add(f"study-{r.name}-comparisons.png", lambda path, mean=mean: plot_comparisons(mean, path))
            out.append(figure(name, "differences in mean attempts"))
        info = [i for i in d.get("information", []) if i.get("attempts")]
        if info:
            out.append("### Expected against realised information\n")
            out.append("Expected against realised posterior entropy of the planners' attempts (nats; discrete entropies of the weights). "
                       "For a planner that revalues its choice, the choosing readings' value of the grasps it chose by information, "
                       "the independent readings' value of the same grasps and what they realised:\n")
            out.append(table(["object", "uncertainty", "method", "attempts", "expected", "realised", "correlation", "revalued attempts",
                              "choosing value", "independent value", "realised there"],
                             [[i["object"], i["uncertainty"], i["method"], i["attempts"], num(i.get("expected_mean"), 2), num(i.get("realised_mean"), 2),
                               num(i.get("correlation"), 2), (i.get("revalued") or {}).get("attempts", "-"),
                               num((i.get("revalued") or {}).get("chosen_mean"), 2), num((i.get("revalued") or {}).get("expected_mean"), 2),
                               num((i.get("revalued") or {}).get("realised_mean"), 2)] for i in info]))
            name = figures.add(f"study-{r.name}-information.png", lambda path, info=info: plot_information(info, path))
            out.append(figure(name, "expected against realised entropy"))
        out += study_reliability(r, figures)
    return "\n".join(out)


RELIABILITY_ATTEMPTS = 3  # the page's columns: later attempts are few


def study_reliability(r: Result, figures: Figures) -> list[str]:
    """The belief's prediction of its own success, where the rows hold it (``stability_reliability``
    with the stability model at the true pose)."""
    rows = [x for x in r.data.get("rows", []) if any(a.get("at_truth") is not None for a in x.get("stability_reliability") or [])]
    if not rows:
        return []
    out = ["### The belief's prediction of its own success\n",
           "Per attempt, over the episodes that made it: the belief's expected stability of the grasps the method chose, the stability "
           "model's P(stable) of the same grasps at the true pose, and the fraction that held (attempts made in brackets; for an oracle, "
           "the belief's rating of the grasps it chose knowing the pose). Where the model at the true pose matches what held and the "
           "belief's expectation does not, the gap is the belief's: below what held, it under-rates its own grasps (as a belief "
           "wider than its errors does around a well-placed grasp); above, it over-rates them:\n"]
    k = min(RELIABILITY_ATTEMPTS, max(len(x["stability_reliability"]) for x in rows))
    cells = []
    for x in rows:
        by = {a["attempt"]: a for a in x["stability_reliability"]}
        cells.append([x["object"], x["uncertainty"], x["method"]]
                     + [f"{num(by[j]['expected'], 2)} / {num(by[j]['at_truth'], 2)} / {num(by[j]['held'], 2)} ({by[j]['attempts']})"
                        if j in by else "-" for j in range(1, k + 1)])
    out.append(table(["object", "uncertainty", "method"] + [f"attempt {j}: expected / at truth / held" for j in range(1, k + 1)], cells))
    name = figures.add(f"study-{r.name}-reliability.png", lambda path, rows=rows: plot_stability_reliability(rows, path))
    out.append(figure(name, "expected stability against what held"))
    return out


def plot_stability_reliability(rows: list[dict], path: Path) -> None:
    """What held against the belief's expected stability (filled) and the model's at the true pose
    (open), one point per row and attempt with at least 10 attempts made."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for (obj, unc), colour in zip(dict.fromkeys((x["object"], x["uncertainty"]) for x in rows), plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4):
        made = [a for x in rows if (x["object"], x["uncertainty"]) == (obj, unc) for a in x["stability_reliability"]
                if a["attempts"] >= 10 and a.get("at_truth") is not None]
        ax.scatter([a["expected"] for a in made], [a["held"] for a in made], s=16, color=colour, label=f"{obj}, {unc}: belief")
        ax.scatter([a["at_truth"] for a in made], [a["held"] for a in made], s=16, facecolors="none", edgecolors=colour,
                   label=f"{obj}, {unc}: at the true pose")
    ax.plot([0, 1], [0, 1], color="k", lw=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted P(stable), mean per row and attempt")
    ax.set_ylabel("fraction that held")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=5)
    save_figure(fig, path)


def plot_attempts(rows: list[dict], cells: list[dict], path: Path) -> None:
    plt = pyplot()
    panels = [(c["object"], c["uncertainty"]) for c in cells]
    columns = min(4, len(panels))
    lines = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(lines, columns, figsize=(3.6 * columns, 3.0 * lines), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, cell in zip(axes.flat, cells):
        mine = [r for r in rows if (r["object"], r["uncertainty"]) == (cell["object"], cell["uncertainty"]) and not r["method"].startswith("known_pose")]
        y = list(range(len(mine)))[::-1]
        means = [r["mean_attempts"] for r in mine]
        cis = [r.get("mean_attempts_ci95") or [m, m] for r, m in zip(mine, means)]
        ax.errorbar(means, y, xerr=[[m - c[0] for m, c in zip(means, cis)], [c[1] - m for m, c in zip(means, cis)]], fmt="o", capsize=3)
        for oracle, style in zip(cell.get("oracles", {}).values(), ("-", "--")):
            ax.axvline(oracle["mean_attempts"], color="k", ls=style, lw=0.9, label=f"oracle from {oracle['from_attempt']}")
        ax.set_yticks(y, [r["method"].replace("@", "\n@", 1) for r in mine], fontsize=5)
        ax.set_xlabel("mean attempts", fontsize=7)
        ax.set_title(f"{cell['object']}, {cell['uncertainty']}", fontsize=8)
        ax.grid(alpha=0.3)
    if axes.flat[0].get_legend_handles_labels()[0]:  # the oracles' lines, when the study ran them
        axes.flat[0].legend(fontsize=5)
    save_figure(fig, path)


def plot_room(cells: list[dict], path: Path) -> None:
    plt = pyplot()
    mine = [c for c in cells if c.get("room") is not None]
    fig, ax = plt.subplots(figsize=(5.5, 0.3 * len(mine) + 1.2))
    y = list(range(len(mine)))[::-1]
    room = [c["room"] for c in mine]
    ax.errorbar(room, y, xerr=[[v - c["room_ci95"][0] for v, c in zip(room, mine)], [c["room_ci95"][1] - v for v, c in zip(room, mine)]],
                fmt="o", capsize=3)
    ax.axvline(ROOM, color="k", ls="--", lw=0.8)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, [f"{c['object']}, {c['uncertainty']}" for c in mine], fontsize=7)
    ax.set_xlabel("stability minus the second-attempt oracle (mean attempts)")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_information(info: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.0))
    for method in dict.fromkeys(i["method"] for i in info):
        mine = [i for i in info if i["method"] == method and i.get("expected_mean") is not None]
        ax.scatter([i["expected_mean"] for i in mine], [i["realised_mean"] for i in mine], s=14, label=method)
        chosen = [i["revalued"] for i in mine if i.get("revalued")]
        if chosen:
            ax.scatter([c["chosen_mean"] for c in chosen], [c["realised_mean"] for c in chosen], s=14, marker="x",
                       label=f"{method.split('@')[0]}: choosing readings' value")
    lo, hi = ax.get_xlim()
    ax.plot([lo, hi], [lo, hi], color="k", lw=0.8)
    ax.set_xlabel("expected entropy (nats), mean per cell")
    ax.set_ylabel("realised entropy (nats)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=5)
    save_figure(fig, path)


def plot_success(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    panels = list(dict.fromkeys((r["object"], r["uncertainty"]) for r in rows))
    columns = min(3, len(panels))
    lines = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(lines, columns, figsize=(4.2 * columns, 3.2 * lines), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (obj, unc) in zip(axes.flat, panels):
        for r in (r for r in rows if (r["object"], r["uncertainty"]) == (obj, unc)):
            k = list(range(1, len(r["success_by_attempt"]) + 1))
            ax.plot(k, r["success_by_attempt"], marker="o", label=r["method"])
            if r.get("success_ci"):
                ax.fill_between(k, [c[0] for c in r["success_ci"]], [c[1] for c in r["success_ci"]], alpha=0.12)
        ax.set_ylim(0, 1.02)
        ax.set_xticks(k)
        ax.set_xlabel("attempt")
        ax.set_ylabel("success by attempt")
        ax.set_title(f"{obj}, {unc} uncertainty", fontsize=9)
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=6)
    save_figure(fig, path)


def plot_comparisons(comparisons: list[dict], path: Path) -> None:
    plt = pyplot()
    labels = [f"{c['object']}, {c['uncertainty']}: {c['method']}" for c in comparisons]
    fig, ax = plt.subplots(figsize=(6.5, 0.28 * len(labels) + 1.2))
    y = list(range(len(labels)))[::-1]
    d = [c["difference"] for c in comparisons]
    ax.errorbar(d, y, xerr=[[v - c["ci95"][0] for v, c in zip(d, comparisons)], [c["ci95"][1] - v for v, c in zip(d, comparisons)]],
                fmt="o", capsize=3)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_xlabel(f"mean attempts minus {comparisons[0]['baseline']}'s (95% CI)")
    ax.grid(alpha=0.3)
    save_figure(fig, path)
