"""The results pages' sections: formatting helpers, one page renderer per section and its
figures, the study's in ``experiments._study_page`` (``experiments.results_pages`` reads the
files and writes the pages)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from probgrasp.coverage import BANDS  # the calibration's target for every x and y row

FIGURES = "figures"  # below the pages' directory
IDENTIFIED = 0.9  # P(true object) that counts as identified (experiments.identity.IDENTIFIED)


@dataclass(frozen=True)
class Section:
    page: str
    title: str
    about: str  # what the experiment measures, in a sentence or two
    recipe: tuple[str, ...]  # the commands that fill the section


@dataclass
class Result:
    name: str
    path: str  # relative to the repository, e.g. results/calibration/seed3.json
    kind: str
    provenance: dict
    data: dict


# --- formatting ---------------------------------------------------------------------------


def table(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + " --- |" * len(headers)]
    lines += ["| " + " | ".join("" if c is None else str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def num(value, digits: int = 3, signed: bool = False) -> str:
    """A number to ``digits`` decimals (``-`` for a missing or non-finite one)."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "-"
    return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"


def interval(ci, digits: int = 3, signed: bool = False) -> str:
    if not ci or len(ci) != 2:
        return "-"
    return f"[{num(ci[0], digits, signed)}, {num(ci[1], digits, signed)}]"


def ms(seconds) -> str:
    return "-" if seconds is None else f"{1000 * seconds:.0f} ms"


def secs(seconds) -> str:
    return "-" if seconds is None else f"{seconds:.2f} s"


def provenance_table(results: list[Result]) -> str:
    rows = [[f"`{r.path}`", f"`{r.provenance['command']}`", r.provenance["date"], r.provenance["machine"],
             r.provenance.get("commit") or "-"] for r in results]
    return ("Where these numbers come from (each file is an experiment's JSON, committed with "
            "`python -m experiments.results_pages add`):\n\n" + table(["file", "command", "date", "machine", "commit"], rows))


def figure(name: str, alt: str) -> str:
    return f"![{alt}]({FIGURES}/{name})\n"


class Figures:
    """Collects the figures a page draws: ``{file name: draw(path)}``, drawn by ``write``."""

    def __init__(self):
        self.draw: dict[str, object] = {}

    def add(self, name: str, draw) -> str:
        self.draw[name] = draw
        return name


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    pyplot().close(fig)


def not_yet_run(section: Section, key: str) -> str:
    steps = "\n".join(section.recipe)
    return (f"!!! warning \"Not yet run\"\n    No result file is committed under `results/{key}/` yet, so this page has no numbers. "
            f"The models are being rebuilt; earlier measurements, made on earlier models, are kept as history in the "
            f"[notes](../notes/index.md).\n\n"
            f"To fill it, run the experiment, commit its JSON, and regenerate the pages:\n\n"
            f"```bash\n{steps}\npython -m experiments.results_pages\n```\n")


# --- sections -----------------------------------------------------------------------------


def accuracy_page(results: list[Result], figures: Figures) -> str:
    out = []
    rows = []
    for r in results:
        a = r.data
        rows.append([a.get("object", r.name), a.get("grasps"), num(a.get("shake_auc")), num(a.get("shake_accuracy")), num(a.get("shake_brier")),
                     num(a.get("joint_coverage95")), num(a.get("joint_rmse")), num(a.get("pad_accuracy")), num(a.get("approach_coverage95")),
                     num(a.get("nlpd"), 2), num(a.get("epsilon_r2"), 2)])
    out.append("Pooled over the grasp types (targets: shake AUC >= 0.90, joint 95% coverage 0.90-0.98):\n")
    out.append(table(["object", "held-out grasps", "shake AUC", "shake accuracy", "Brier", "joint 95% coverage", "joint RMSE (rad)",
                      "pad accuracy", "approach 95% coverage", "NLPD (nats)", "epsilon R2"], rows))
    per_type, structure = [], []
    for r in results:
        for grasp_type, t in r.data.get("per_type", {}).items():
            per_type.append([r.data.get("object", r.name), grasp_type, t.get("grasps"), num(t.get("shake_auc")), num(t.get("joint_coverage95")),
                             num(t.get("joint_rmse")), num(t.get("pad_accuracy")), num(t.get("approach_coverage95")), num(t.get("nlpd"), 2)])
            s = t.get("structure")
            if isinstance(s, dict):
                structure.append([r.data.get("object", r.name), grasp_type] + [num(s.get(k), 2) for k in STRUCTURE])
    if per_type:
        out.append("By grasp type:\n")
        out.append(table(["object", "grasp type", "grasps", "shake AUC", "joint 95% coverage", "joint RMSE (rad)", "pad accuracy",
                          "approach 95% coverage", "NLPD (nats)"], per_type))
    if structure:
        out.append("Held-out NLPD (nats per grasp, lower is better) of the sensor model as trained and with parts of its structure "
                   "removed, on the same grasps:\n")
        out.append(table(["object", "grasp type"] + [label for label in STRUCTURE.values()], structure))
    for r in results:
        curve = r.data.get("learning_curve")
        if isinstance(curve, dict) and curve.get("rows"):
            name = figures.add(f"accuracy-{r.name}-learning-curve.png", lambda path, c=curve, o=r.data.get("object", r.name): plot_learning_curve(c, o, path))
            out.append(f"Learning curve of the {r.data.get('object', r.name)}'s {curve.get('grasp_type', '')} grasps (models refitted on "
                       f"growing subsets of the training data, scored on the same held-out grasps):\n\n" + figure(name, "learning curve"))
    return "\n".join(out)


STRUCTURE = {"as_trained": "as trained", "within_finger": "coupling within a finger only", "no_tie": "fingers 1, 2 not tied",
             "no_joint_correlation": "no joint correlation", "independent": "independent readings"}


def plot_learning_curve(curve: dict, obj: str, path: Path) -> None:
    plt = pyplot()
    rows = curve["rows"]
    keys = [k for k in ("shake_auc", "joint_coverage95", "pad_accuracy") if k in rows[0]]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for k in keys:
        ax.plot([r["train_size"] for r in rows], [r[k] for r in rows], marker="o", label=k.replace("_", " "))
    ax.set_xscale("log")
    ax.set_xlabel("training grasps")
    ax.set_title(f"{obj}, {curve.get('grasp_type', '')} grasps", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def belief_page(results: list[Result], figures: Figures) -> str:
    out = []
    for r in results:
        rows = r.data.get("rows", [])
        out.append(f"## {r.name}\n")
        out.append(table(["case", "attempts", "particles", "belief", "mean error (mm)", "mean error (deg)", "TV distance", "ms per update"],
                         [[x.get("case"), x.get("attempts"), x.get("num_particles"), x.get("belief"), num(x.get("mean_error_mm"), 2),
                           num(x.get("mean_error_deg"), 2), num(x.get("tv_distance")), num(1000 * x["update_s"], 0) if "update_s" in x else "-"]
                          for x in rows]))
        if rows:
            name = figures.add(f"belief-{r.name}-tv.png", lambda path, rows=rows: plot_belief(rows, path))
            out.append("Total variation to the grid posterior by particle count (dotted: 0.1):\n\n" + figure(name, "TV against particles"))
    return "\n".join(out)


def plot_belief(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.4), squeeze=False)
    for ax, case in zip(axes[0], cases):
        for label in dict.fromkeys(r.get("belief") for r in rows):
            for t in sorted({r["attempts"] for r in rows}):
                sel = sorted((r for r in rows if r["case"] == case and r.get("belief") == label and r["attempts"] == t), key=lambda r: r["num_particles"])
                if sel:
                    ax.plot([r["num_particles"] for r in sel], [r["tv_distance"] for r in sel], marker="o", label=f"{label}, {t} attempt(s)")
        ax.axhline(0.1, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel("particles")
        ax.set_ylabel("TV to the grid")
        ax.set_title(case, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6)
    save_figure(fig, path)


def calibration_config(d: dict) -> str:
    """A calibration run's sizes: from ``experiments.calibration``'s config, or a recipe's report."""
    if "config" in d:
        c = d["config"]
        return (f"{c.get('poses')} true poses per object and level, {', '.join(c.get('uncertainty') or [])} uncertainty, methods "
                f"`{c.get('methods')}`, {c.get('attempts')} attempts (every one made), {c.get('particles')} particles, {c.get('grasps')} "
                f"candidates, seed {c.get('seed')}.")
    return (f"The recipe's report on its report seed {d.get('seed')} (`probgrasp build-models` or `probgrasp train`): {d.get('episodes')} episodes per cell, "
            f"{', '.join(d.get('uncertainty') or [])} uncertainty, planners `{', '.join(d.get('planners') or [])}`.")


def xy_band_counts(rows: list[dict]) -> dict:
    """Per level, ``(in band, of)`` over the x and y rows."""
    xy = [r for r in rows if r.get("axis") != "theta"]
    return {level: (sum(lo <= r[f"coverage{level}"] <= hi for r in xy), len(xy)) for level, (lo, hi) in BANDS.items()}


def calibration_page(results: list[Result], figures: Figures) -> str:
    out = []
    for r in results:
        d = r.data
        rows = d.get("rows", [])
        out.append(f"## {r.name}\n")
        out.append(calibration_config(d) + " Coverage of the central 90% and 50% intervals, with 95% Wilson intervals:\n")
        out.append(table(["object", "uncertainty", "method", "attempt", "axis", "n", "90% interval holds truth", "95% CI",
                          "50% interval holds truth", "95% CI"],
                         [[x["object"], x["uncertainty"], x.get("method", "-"), x["attempt"], x["axis"], x["n"], num(x["coverage90"]),
                           interval(x.get("coverage90_ci")), num(x["coverage50"]), interval(x.get("coverage50_ci"))] for x in rows]))
        for level, b in sorted(d.get("bands", {}).items(), key=lambda kv: -int(kv[0])):
            lo, hi = BANDS[int(level)]
            out.append(f"{level}% intervals, x and y: {b['in_band']} of {b['rows']} rows in {lo:.0%}-{hi:.0%}, {b['ci_excludes_nominal']} whose "
                       f"95% CI excludes {level}%; a calibrated belief at these sizes: {b['calibrated_expected_in_band']:.1f} in band expected, "
                       f"all in band with probability {b['calibrated_all_in_band']:.2f}.\n")
        split = d.get("by_approach") or []
        if len({x["approach"] for x in split}) > 1:  # one approach only: the table above already says it
            out.append("The x and y coverage split by the approach of the attempt just made (an update's sharpness can differ by the "
                       "kind of grasp it read, and planners differ in which they choose):\n")
            out.append(table(["object", "uncertainty", "method", "attempt", "approach", "axis", "n", "90% interval holds truth", "95% CI",
                              "50% interval holds truth"],
                             [[x["object"], x["uncertainty"], x["method"], x["attempt"], x["approach"], x["axis"], x["n"], num(x["coverage90"]),
                               interval(x["coverage90_ci"]), num(x["coverage50"])] for x in split]))
        if rows:
            name = figures.add(f"calibration-{r.name}-coverage.png", lambda path, rows=rows: plot_coverage(rows, path))
            out.append("Coverage by attempt (grey: the target bands; bars: 95% Wilson intervals):\n\n" + figure(name, "coverage by attempt"))
            name = figures.add(f"calibration-{r.name}-ranks.png", lambda path, rows=rows: plot_ranks(rows, path))
            out.append("Rank histograms: where the truth fell in the belief, in tenths of its CDF (dashed: uniform). How to read them: "
                       "[calibration](../concepts/calibration.md).\n\n" + figure(name, "rank histograms"))
    return "\n".join(out)


def plot_coverage(rows: list[dict], path: Path) -> None:
    """One row of panels per object and uncertainty level; per method, its 90% and 50% coverage by
    attempt side by side (each level on one y scale, so panels compare)."""
    plt = pyplot()
    cells = list(dict.fromkeys((r["object"], r["uncertainty"]) for r in rows))
    methods = list(dict.fromkeys(r.get("method", "") for r in rows))
    columns = [(method, level) for method in methods for level in (90, 50)]
    fig, axes = plt.subplots(len(cells), len(columns), figsize=(3.2 * len(columns), 2.6 * len(cells)), squeeze=False)
    limits = {level: (min(min(r[f"coverage{level}_ci"][0] if r.get(f"coverage{level}_ci") else r[f"coverage{level}"] for r in rows), BANDS[level][0]) - 0.03,
                      max(max(r[f"coverage{level}_ci"][1] if r.get(f"coverage{level}_ci") else r[f"coverage{level}"] for r in rows), BANDS[level][1]) + 0.03)
              for level in (90, 50)}
    for i, (obj, unc) in enumerate(cells):
        for j, (method, level) in enumerate(columns):
            ax = axes[i, j]
            mine = [r for r in rows if (r["object"], r["uncertainty"], r.get("method", "")) == (obj, unc, method)]
            if not mine:
                ax.axis("off")
                continue
            ax.axhspan(*BANDS[level], color="0.85", zorder=0)
            axes_here = list(dict.fromkeys(r["axis"] for r in mine))
            for k, axis in enumerate(axes_here):
                sel = sorted((r for r in mine if r["axis"] == axis), key=lambda r: r["attempt"])
                t = [r["attempt"] + 0.08 * (k - (len(axes_here) - 1) / 2) for r in sel]
                c = [r[f"coverage{level}"] for r in sel]
                ci = [r.get(f"coverage{level}_ci") or [v, v] for r, v in zip(sel, c)]
                ax.errorbar(t, c, yerr=[[v - e[0] for v, e in zip(c, ci)], [e[1] - v for v, e in zip(c, ci)]], marker="o", capsize=3, label=axis)
            ax.set_xticks(sorted({r["attempt"] for r in mine}))
            ax.set_ylim(*limits[level])
            ax.set_xlabel("attempt", fontsize=8)
            ax.set_ylabel(f"{level}% interval holds truth", fontsize=8)
            ax.set_title(f"{obj}, {unc}, {method}", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    save_figure(fig, path)


def plot_ranks(rows: list[dict], path: Path) -> None:
    import numpy as np

    plt = pyplot()
    panels = list(dict.fromkeys((r["object"], r["uncertainty"], r.get("method", ""), r["axis"]) for r in rows))
    attempts = sorted({r["attempt"] for r in rows})
    fig, axes = plt.subplots(len(panels), len(attempts), figsize=(2.4 * len(attempts), 1.7 * len(panels)), squeeze=False)
    for i, key in enumerate(panels):
        for j, t in enumerate(attempts):
            ax = axes[i, j]
            r = next((r for r in rows if (r["object"], r["uncertainty"], r.get("method", ""), r["axis"]) == key and r["attempt"] == t), None)
            if r is None or not r.get("histogram"):
                ax.axis("off")
                continue
            h = np.array(r["histogram"], dtype=float) / max(1, r["n"])
            ax.bar(np.arange(len(h)) / len(h) + 0.5 / len(h), h, width=0.9 / len(h))
            ax.axhline(1 / len(h), color="k", lw=0.8, ls="--")
            ax.set_ylim(0, max(0.3, 1.1 * h.max()))
            ax.set_title(f"{key[0]} {key[2]} {key[3]}, after {t}", fontsize=7)
            ax.tick_params(labelsize=6)
    save_figure(fig, path)


def identity_page(results: list[Result], figures: Figures) -> str:
    out = []
    for r in results:
        d = r.data
        c = d.get("config", {})
        rows = d.get("rows", [])
        attempts = max((len(x["success_by_attempt"]) for x in rows), default=0)
        objects = c.get("objects")
        objects = ", ".join(objects) if isinstance(objects, list) else objects
        out.append(f"## {r.name}\n")
        out.append(f"Uniform prior over {objects}, {c.get('uncertainty')} pose uncertainty; {c.get('trials')} trials per true object, "
                   f"{c.get('attempts')} attempts, {c.get('particles')} particles, {c.get('grasps')} candidates, {c.get('samples')} readings per "
                   f"candidate, seed {c.get('seed')}. `known:NAME` is planner NAME told the object. Identified: P(true object) >= "
                   f"{IDENTIFIED} after attempt 2 (or at the end of an episode that ended sooner), with its 95% Wilson interval:\n")
        reference = any("reference_p_true" in x for x in rows)
        out.append(table(["true object", "method", "trials"] + [f"success by {k}" for k in range(1, attempts + 1)]
                         + [f"P(true) after {k}" for k in range(1, attempts + 1)] + ["identified", "95% CI"]
                         + (["reference P(true)", "reference identified"] if reference else []),
                         [[x["object"], x["method"], x["trials"]] + [num(v, 2) for v in x["success_by_attempt"]] + [num(v, 2) for v in x["p_true_by_attempt"]]
                          + [num(x.get("identified_fraction"), 2), interval(x.get("identified_ci"), 2)]
                          + ([num(x.get("reference_p_true"), 2), num(x.get("reference_identified_fraction"), 2)] if reference else []) for x in rows]))
        if rows:
            name = figures.add(f"identity-{r.name}-identified.png", lambda path, rows=rows: plot_identified(rows, path))
            out.append(figure(name, "identified fraction"))
        bins = d.get("reliability", [])
        if bins:
            out.append("Reliability of the identity over every attempt of the methods that do not know the object: the most probable "
                       "object's stated probability against how often it was the object there:\n")
            out.append(table(["stated P of the most probable object", "attempts", "mean stated", "was the object there", "95% CI"],
                             [[f"{b['bin'][0]:g}-{b['bin'][1]:g}", b["attempts"], num(b["stated"]), num(b["actual"]), interval(b.get("actual_ci"), 2)]
                              for b in bins]))
            name = figures.add(f"identity-{r.name}-reliability.png", lambda path, bins=bins: plot_reliability(bins, path))
            out.append("Reliability diagram (on the diagonal when the stated probabilities are right):\n\n" + figure(name, "reliability diagram"))
    return "\n".join(out)


def plot_identified(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    objects = list(dict.fromkeys(r["object"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, ax = plt.subplots(figsize=(1.2 + 1.4 * len(objects), 3.4))
    width = 0.8 / max(1, len(methods))
    for j, method in enumerate(methods):
        for i, obj in enumerate(objects):
            r = next((r for r in rows if r["object"] == obj and r["method"] == method), None)
            if r is None or r.get("identified_fraction") is None:
                continue
            x = i - 0.4 + width * (j + 0.5)
            lo, hi = r.get("identified_ci") or (r["identified_fraction"],) * 2
            ax.bar(x, r["identified_fraction"], width=width * 0.9, color=f"C{j}", label=method if i == 0 else None)
            ax.errorbar(x, r["identified_fraction"], yerr=[[r["identified_fraction"] - lo], [hi - r["identified_fraction"]]], color="k", capsize=2)
    ax.set_xticks(range(len(objects)), objects)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(f"P(true) >= {IDENTIFIED} after 2 attempts")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def plot_reliability(bins: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(3.8, 3.6))
    ax.plot([0, 1], [0, 1], color="k", lw=0.8, ls="--")
    stated, actual = [b["stated"] for b in bins], [b["actual"] for b in bins]
    ci = [b.get("actual_ci") or [b["actual"]] * 2 for b in bins]
    ax.errorbar(stated, actual, yerr=[[a - c[0] for a, c in zip(actual, ci)], [c[1] - a for a, c in zip(actual, ci)]], fmt="o", capsize=3)
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("stated probability")
    ax.set_ylabel("fraction right")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def benchmarks_page(results: list[Result], figures: Figures) -> str:
    out = []
    for r in results:
        d = r.data
        out.append(f"## {r.name}\n")
        if r.kind == "benchmark_sim":
            out.append(f"{d.get('attempts')} grasp attempts of the {d.get('object')}, the same in every configuration (start-up included; "
                       f"start-up: a pool on one attempt per process):\n")
            out.append(table(["processes", "attempts per second", "speed-up", "start-up (s)"],
                             [[x.get("workers"), num(x.get("attempts_per_s"), 1), num(x.get("speedup"), 2), num(x.get("startup_seconds"), 1)]
                              for x in d.get("runs", [])]))
        elif r.kind == "benchmark_belief":
            cur, base = d.get("current", {}), d.get("baseline", {})
            out.append(f"One belief update with rejuvenation (forced) at {d.get('particles')} particles after two attempts, median of "
                       f"{d.get('repeats')} repeats, one torch thread; this commit ({d.get('commit')}) against the baseline commit "
                       f"({d.get('baseline_commit', '-')}) timed in the same run:\n")
            out.append(table(["object", "this commit", "baseline", "ratio", "relative to the box"],
                             [[o, ms(cur[o].get("median_s")), ms(base.get(o, {}).get("median_s")), num(d.get("ratio", {}).get(o), 2),
                               num(d.get("relative_to_box", {}).get(o), 2)] for o in cur]))
            if cur:
                name = figures.add(f"benchmarks-{r.name}.png", lambda path, cur=cur, base=base: plot_bars(
                    {o: {"this commit": cur[o].get("median_s"), "baseline": base.get(o, {}).get("median_s")} for o in cur}, "seconds per update", path))
                out.append(figure(name, "belief update times"))
        elif r.kind == "benchmark_planning":
            out.append(f"One decision on a belief of the {d.get('object')} after two attempts, {d.get('particles')} particles, {d.get('grasps')} "
                       f"candidates, {d.get('samples')} readings per candidate, one torch thread, best of repeats:\n")
            out.append(table(["stability", "informative", "lookahead", "expected entropies, batched", "one candidate at a time", "speed-up",
                              "same choice"],
                             [[ms(d.get("stability_s")), secs(d.get("informative_s")), secs(d.get("lookahead_s")), secs(d.get("batched_s")),
                               secs(d.get("per_grasp_loop_s")), num(d.get("loop_speedup"), 1), d.get("loop_agrees")]]))
            sub = d.get("subsample_accuracy")
            if sub:
                out.append(f"The planners' named approximation, the expected entropy on {sub['subsample']} of the particles: over {sub['trials']} "
                           f"beliefs it chose the full computation's grasp in {num(sub['agreement'], 2)} of them (regret {num(sub['regret_nats'], 3)} "
                           f"nats); the full computation with another seed agreed with itself in {num(sub['full_other_seed_agreement'], 2)} "
                           f"(regret {num(sub['full_other_seed_regret_nats'], 3)} nats).\n")
            effect = d.get("next_grasps_effect")
            if effect:
                out.append("The lookahead's second-step budget against every candidate as a next grasp:\n")
                out.append(table(["next grasps", "same choice", "regret"], [[m, e["agrees"], num(e["regret"], 4)] for m, e in effect.items()]))
            times = {"stability": d.get("stability_s"), "informative": d.get("informative_s"), "lookahead": d.get("lookahead_s")}
            if any(v is not None for v in times.values()):
                name = figures.add(f"benchmarks-{r.name}.png", lambda path, times=times: plot_bars({f"{d.get('particles')} particles": times},
                                                                                                    "seconds per decision", path))
                out.append(figure(name, "decision times"))
    return "\n".join(out)


def plot_bars(groups: dict, ylabel: str, path: Path) -> None:
    plt = pyplot()
    names = list(dict.fromkeys(k for values in groups.values() for k, v in values.items() if v is not None))
    fig, ax = plt.subplots(figsize=(1.5 + 1.6 * len(groups), 3.4))
    width = 0.8 / max(1, len(names))
    for j, key in enumerate(names):
        for i, values in enumerate(groups.values()):
            if values.get(key) is not None:
                ax.bar(i - 0.4 + width * (j + 0.5), values[key], width=width * 0.9, color=f"C{j}", label=key if i == 0 else None)
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


RENDER = {"accuracy": accuracy_page, "belief": belief_page, "calibration": calibration_page, "identity": identity_page,
          "benchmarks": benchmarks_page}  # and the study page, experiments._study_page


