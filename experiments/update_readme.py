"""Refresh the README's result tables from the JSON that the experiments wrote.

    python -m experiments.update_readme [--logs logs]

Each table sits between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` markers and is
rebuilt from ``logs/accuracy/<object>/accuracy.json``, ``logs/belief_accuracy``,
``logs/benchmark_*``, ``logs/study/results.md`` and ``logs/identity/identity.md``: the numbers are
never typed in.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from experiments.belief_accuracy import row_label
from experiments.calibration import BANDS
from experiments.rate_from_episodes import SITES_AND_ALL

README = Path(__file__).resolve().parents[1] / "README.md"


def rate_cell(tempering: dict) -> str:
    """A grasp type's learning rate from its sidecar's ``tempering`` entry: ``w``, or with a far
    rate (``SensorParams.temperature_far``) both and the knee."""
    w = f"{tempering.get('temperature', 1.0):.2f}"
    if "temperature_far" not in tempering:
        return w
    far = tempering["temperature_far"]
    far = f"{far:.2f}" if isinstance(far, float) else " / ".join(f"{r:.2f}" for r in far) + " (failed / held)"
    return f"{w}; {far} beyond {tempering['knee_m'] * 1e2:g} cm"


def accuracy_table(logs: Path) -> str:
    lines = ["| object | held-out grasps | shake AUC | shake accuracy | Brier | joint 95% coverage | joint RMSE (rad) | pad accuracy | "
             "approach 95% coverage | NLPD (nats) | epsilon R2 | training time (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    ablations = []
    for obj in ("box", "cylinder", "mug"):
        path = logs / "accuracy" / obj / "accuracy.json"
        if not path.exists():
            continue
        a = json.loads(path.read_text())
        sidecar = json.loads((Path(__file__).resolve().parents[1] / "models" / obj / "models.json").read_text())
        lines.append(f"| {obj} | {a['grasps']} | {a['shake_auc']:.3f} | {a['shake_accuracy']:.3f} | {a['shake_brier']:.3f} | "
                     f"{a['joint_coverage95']:.3f} | {a['joint_rmse']:.3f} | {a['pad_accuracy']:.3f} | {a['approach_coverage95']:.3f} | "
                     f"{a['nlpd']:.2f} | {a['epsilon_r2']:.2f} | {sidecar['training_time_s']:.0f} |")
        for grasp_type, t in a["per_type"].items():
            if "structure" in t:
                v = t["structure"]
                ablations.append(f"| {obj} | {grasp_type} | {'yes' if v['tied'] else 'no'} | {', '.join(f'{r:.2f}' for r in v['joint_rho'])} | "
                                 f"{v['as_trained']:.2f} | {v['within_finger']:.2f} | {v['no_tie']:.2f} | {v['no_joint_correlation']:.2f} | "
                                 f"{v['independent']:.2f} | {rate_cell(sidecar.get('tempering', {}).get(grasp_type, {}))} |")
    if ablations:
        lines += ["", "Held-out NLPD (nats per grasp, lower is better) of the sensor model's structure on the same fresh grasps: as "
                  "trained; with the residual coupling only within a finger and to the approach (no coupling across fingers); "
                  "with fingers 1 and 2 scored independently although tied; with the distal joint independent of the proximal "
                  "too (rho = 0); and with none of these. The last column is the likelihood's learning rate w that updates use "
                  "(`probgrasp.gp.tempering`, from the held-out split; where a second one is given, it is the rate of the touches "
                  "whose likelihood peaks beyond the knee, `SensorParams.temperature_far`):", "",
                  "| object | grasp type | fingers 1, 2 tied | distal-proximal correlation per finger | as trained | within finger | "
                  "no tie | no joint correlation | independent | w |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"] + ablations
    lines.append("")
    lines.append("Training time is the sidecar's: the GP fits (the shipped models were refitted on stored data, "
                 "`--reuse-data`), on 2 cores shared with other jobs.")
    box = logs / "accuracy" / "box" / "accuracy.json"
    if box.exists() and "multitask_comparison" in json.loads(box.read_text()):
        m = json.loads(box.read_text())["multitask_comparison"]
        lines.append("")
        lines.append(f"Independent against multitask (LMC, 3 latents) joint GPs, both Gaussian, box side grasps with every finger "
                     f"stopped ({m['train_points']} training, {m['test_points']} held-out grasps): RMSE "
                     f"{m['independent']['rmse']:.3f} vs {m['multitask_lmc']['rmse']:.3f} rad, NLPD {m['independent']['nlpd']:.2f} vs "
                     f"{m['multitask_lmc']['nlpd']:.2f}.")
    return "\n".join(lines)


def belief_table(logs: Path, name: str = "belief_accuracy") -> str:
    path = logs / name / "belief_accuracy.json"
    if not path.exists():
        return f"(run `python -m experiments.belief_accuracy --out logs/{name}`)"
    rows = json.loads(path.read_text())["rows"]
    lines = ["| case | attempts | particles | belief | mean error (mm) | mean error (deg) | TV distance | ms per update |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        if r["num_particles"] in (1000, 10000):
            lines.append(f"| {r['case']} | {r['attempts']} | {r['num_particles']} | {row_label(r)} | "
                         f"{r['mean_error_mm']:.2f} | {r['mean_error_deg']:.2f} | {r['tv_distance']:.3f} | {1000 * r['update_s']:.0f} |")
    return "\n".join(lines)


def benchmark_lines(logs: Path) -> str:
    out = []
    sim = logs / "benchmark_sim" / "benchmark_sim.json"
    if sim.exists():
        runs = json.loads(sim.read_text())["runs"]
        out.append("* simulation: " + ", ".join(f"{r['attempts_per_s']:.1f} attempts/s with {r['workers']} process{'es' * (r['workers'] > 1)}"
                                               for r in runs) + f" (speed-up {runs[-1]['speedup']:.2f})")
    belief = logs / "benchmark_belief" / "benchmark_belief.json"
    if belief.exists():
        report = json.loads(belief.read_text())
        out.append("* belief update with rejuvenation: " + ", ".join(f"{1000 * r['update_with_rejuvenation_s']:.0f} ms for {r['num_particles']} particles"
                                                                  for r in report["runs"])
                   + (f" (each on new readings, so with the search for their likelihood's peak, {1000 * report['peak_search_s']:.0f} ms alone; "
                      "without the stretch, same run: " + ", ".join(f"{1000 * r['unstretched_update_s']:.0f} ms ({r['stretch_ratio']:.2f} x)"
                                                                     for r in report["runs"]) + ")"
                      if report.get("stretched") else ""))
        if "bridged" in report:
            out.append(f"* bridged update (the {report['bridged']['object']}'s default, `BeliefConfig.bridging`), first attempt: "
                       + ", ".join(f"{1000 * r['bridged_update_s']:.0f} ms for {r['num_particles']} particles ({r['bridges']} powers)"
                                   for r in report["bridged"]["runs"])
                       + "; unbridged, same run: " + ", ".join(f"{1000 * r['unbridged_update_s']:.0f} ms ({r['bridged_ratio']:.2f} x)"
                                                             for r in report["bridged"]["runs"]))
    planning = logs / "benchmark_planning" / "benchmark_planning.json"
    if planning.exists():
        p = json.loads(planning.read_text())
        for r in p["rows"]:
            if "subsampled_particles" in r:
                a = r["subsample_accuracy"]
                out.append(f"* informative decision as the planners make it (entropy on a systematic subsample of {r['subsampled_particles']} "
                           f"particles), {r['particles']} particles x {r['grasps']} grasps x {r['samples']} readings: "
                           f"{r['informative_step_subsampled_s']:.2f} s; over {a['trials']} beliefs it chose the full computation's grasp "
                           f"{a['same_choice_fraction']:.0%} of the time, mean regret {a['mean_regret_nats']:.3f} nats of expected entropy "
                           f"(max {a['max_regret_nats']:.3f})"
                           + (f"; the full computation with other simulated readings: {a['reseeded_same_choice_fraction']:.0%}, "
                              f"{a['reseeded_mean_regret_nats']:.3f} (max {a['reseeded_max_regret_nats']:.3f})" if "reseeded_mean_regret_nats" in a else ""))
            text = (f"* informative decision on every particle, {r['particles']} particles: "
                    f"{r['informative_step_s']:.2f} s (GP predictions {r['profile_predict_s']:.2f} s, entropy {r['profile_entropy_s']:.2f} s)")
            if "ratio" in r:
                text += f"; unbatched loop {r['per_grasp_loop_s']:.1f} s, ratio {r['ratio']:.1f}, same choice: {r['decisions_agree']}"
            out.append(text)
            out.append(f"* stability decision (expected stability of every candidate, stability head only), {r['particles']} particles: "
                       f"{1000 * r['expected_stability_s']:.0f} ms")
            if "lookahead_step_s" in r:
                out.append(f"* lookahead decision on every particle, {r['particles']} particles: {r['lookahead_step_s']:.2f} s "
                           f"({r['lookahead_over_informative']:.2f} x the informative step)")
        if "prediction_by_chunk_size_s" in p:
            c = p["prediction_by_chunk_size_s"]
            out.append("* sensor-head predictions for the first row's candidates and particles, by fast-path chunk size: "
                       + ", ".join(f"{k} poses per call {v:.2f} s" for k, v in c.items()))
    return "\n".join(out)


# The shipped models' calibration (seed 1: the stretches were fitted on runs of seed 0), merged
# (experiments.calibration --merge) from the run of one stretch per object (the cylinder), the
# box's run with its top grasps stretched apart, and the densely refitted, x-y-stretched mug's run; the release
# before the dense mug is BOX_TOP_RUN (the mug from ONE_STRETCH_RUN), and DENSE_MUG_RUN is the
# densely refitted mug before its x, y stretch.
SHIPPED_RUN, ONE_STRETCH_RUN, BOX_TOP_RUN = "calibration_shipped", "calibration_stretched", "calibration_box_top_apart"
DENSE_MUG_RUN = "calibration_mug_dense"


def calibration_table(logs: Path) -> str:
    path = logs / SHIPPED_RUN / "calibration.md"
    if not path.exists():
        return f"(run `python -m experiments.calibration --seed 1 --out logs/{SHIPPED_RUN}`)"
    config = json.loads((logs / SHIPPED_RUN / "calibration.json").read_text())["config"]
    merged = config.get("merged_from")
    source = "" if not merged else " (" + "; ".join(f"{obj} from `{Path(p).parent.name}`" for obj, p in merged.items()) + ")"
    return (f"{config['poses']} true poses per object, planner `{config['method']}`, {config['particles']} particles, "
            f"{config['grasps']} candidates, seed {config['seed']}{source}; 95% Wilson intervals:\n\n" + path.read_text())


SEED_RUNS = (("seed 1", SHIPPED_RUN), ("seed 2", "calibration_seed2"))  # the shipped models on other true poses
POOLED_RUN = "calibration_pooled"  # experiments.calibration --pool of SEED_RUNS


def seeds_table(logs: Path) -> str:
    """The shipped models' coverage of the 90% / 50% intervals on each seed's runs
    (``SEED_RUNS``) and on all of them together (``POOLED_RUN``, with its 95% Wilson intervals),
    per object, attempt and axis; a last row counts each column's x and y rows in the target
    bands, then the pooled run's band summary."""
    from experiments.calibration import band_summary

    paths = [logs / name / "calibration.json" for _, name in SEED_RUNS] + [logs / POOLED_RUN / "calibration.json"]
    if not all(p.exists() for p in paths):
        return ("(run `python -m experiments.calibration --seed 2 --poses 800 --out logs/calibration_seed2`, then `--pool "
                + " ".join(f"logs/{name}/calibration.json" for _, name in SEED_RUNS) + f" --out logs/{POOLED_RUN}`)")
    columns = [{(r["object"], r["attempt"], r["axis"]): r for r in json.loads(p.read_text())["rows"]} for p in paths]
    labels = [label for label, _ in SEED_RUNS]
    lines = ["| object | attempt | axis | " + " | ".join(f"{label}: 90% / 50%" for label in labels)
             + " | pooled n | pooled 90% | 95% CI | pooled 50% | 95% CI |",
             "| --- | --- | --- | " + " | ".join("---" for _ in labels) + " | --- | --- | --- | --- | --- |"]
    counts = [[0, 0, 0] for _ in columns]
    for key, pooled in columns[-1].items():
        cells = [c.get(key) for c in columns[:-1]]
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | "
                     + " | ".join("" if c is None else f"{c['coverage90']:.3f} / {c['coverage50']:.3f}" for c in cells)
                     + f" | {pooled['n']} | {pooled['coverage90']:.3f} | {pooled['coverage90_ci'][0]:.3f}-{pooled['coverage90_ci'][1]:.3f}"
                     + f" | {pooled['coverage50']:.3f} | {pooled['coverage50_ci'][0]:.3f}-{pooled['coverage50_ci'][1]:.3f} |")
        if key[2] != "theta":
            for hits, c in zip(counts, cells + [pooled]):
                if c is not None:
                    hits[0] += BANDS[90][0] <= c["coverage90"] <= BANDS[90][1]
                    hits[1] += BANDS[50][0] <= c["coverage50"] <= BANDS[50][1]
                    hits[2] += 1
    lines.append("| x, y rows in 85-95 / 45-55 | | | " + " | ".join(f"{h[0]} / {h[1]} of {h[2]}" for h in counts[:-1])
                 + f" | | {counts[-1][0]} of {counts[-1][2]} | | {counts[-1][1]} of {counts[-1][2]} | |")
    lines.append("")
    for level, b in band_summary(list(columns[-1].values())).items():
        lines.append(f"Pooled, {level}% intervals: {b['ci_excludes_nominal']} of {b['rows']} x/y rows whose 95% CI excludes {level}%; "
                     f"a calibrated belief at these sizes has all in band with probability {b['calibrated_all_in_band']:.2f}.")
    return "\n".join(lines) + "\n"


PEAK_RUN, HAND_REPLAYS = "peak_at_truth", "replay_hand"  # experiments.peak_at_truth; calibration_replay runs, one directory per object group
MIN_ATTEMPTS = 10  # rows of fewer attempts are left out of the README's tables


def peaks_table(logs: Path) -> str:
    """``experiments.peak_at_truth``'s rows of at least ``MIN_ATTEMPTS`` attempts."""
    from experiments.peak_at_truth import markdown as peak_markdown

    path = logs / PEAK_RUN / "peak_at_truth.json"
    if not path.exists():
        return f"(run `python -m experiments.peak_at_truth --out logs/{PEAK_RUN}`)"
    return peak_markdown([r for r in json.loads(path.read_text())["rows"] if r["n"] >= MIN_ATTEMPTS])


def hand_frame_table(logs: Path) -> str:
    """The ``hand_frame`` rows (of at least ``MIN_ATTEMPTS`` runs) of the replays under
    ``logs/HAND_REPLAYS/*/calibration.json``, objects in order."""
    from experiments.calibration import hand_frame_markdown

    rows = [r for path in sorted((logs / HAND_REPLAYS).glob("*/calibration.json")) for r in json.loads(path.read_text()).get("hand_frame", [])]
    if not rows:
        return f"(run `python -m experiments.calibration_replay --runs logs/{SHIPPED_RUN}/calibration.json --out logs/{HAND_REPLAYS}/NAME`)"
    order = {"box": 0, "cylinder": 1, "mug": 2}
    rows.sort(key=lambda r: (order.get(r["object"], 3), r["object"], r["attempt"]))
    return hand_frame_markdown([r for r in rows if r["n"] >= MIN_ATTEMPTS])


# The calibration of the models before the stretch shipped (seed 0): the baseline of the tables of
# variants (README calibration steps 1-11), and the runs the rates and the stretches were fitted on.
UNSTRETCHED_RUN = "calibration"
OFFSET_VARIANTS = (("unstretched", UNSTRETCHED_RUN), ("offset, 1-SE scale", "calibration_offset_1se"), ("offset, best-NLPD scale", "calibration_offset_ml"),
                   ("w from episode grasps", "calibration_rate_episode"), ("offset with a knee, best-NLPD", "calibration_knee_best"))


def offset_table(logs: Path) -> str:
    """Coverage of the 90% / 50% intervals per variant of the sensor model (pose offset, learning
    rate) on each object's first ``n`` runs (the same true poses and seeds in every run; ``n``
    the smallest run's), and a last row counting each variant's x and y rows inside the target
    (85-95% and 45-55%) among the objects it was run on."""
    runs = {}
    for label, name in OFFSET_VARIANTS:
        path = logs / name / "calibration.json"
        if path.exists():
            runs[label] = json.loads(path.read_text())["runs"]
    if len(runs) < 2:
        return "(run `python -m experiments.calibration` with and without `--pose-offset` models into " + ", ".join(f"logs/{n}" for _, n in OFFSET_VARIANTS) + ")"
    labels = list(runs)
    in_band: dict[str, list[int]] = {}
    lines = ["| object | attempt | axis | n | " + " | ".join(f"{label}: 90% / 50%" for label in labels) + " |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in labels) + " |"]
    for obj in ("box", "cylinder", "mug"):
        mine = {label: [r for r in rs if r["object"] == obj] for label, rs in runs.items()}
        present = [label for label in labels if mine[label]]
        if len(present) < 2:
            continue
        n = min(len(mine[label]) for label in present)
        for attempt in range(min(r["attempts"] for r in mine[present[0]])):
            for axis in ("x", "y", "theta"):
                if axis not in mine[present[0]][0]["attempts_log"][attempt]["pit"]:
                    continue
                cells = []
                for label in labels:
                    if not mine[label]:
                        cells.append("")
                        continue
                    u = [r["attempts_log"][attempt]["pit"][axis] for r in mine[label][:n]]
                    c90, c50 = sum(0.05 <= v <= 0.95 for v in u) / n, sum(0.25 <= v <= 0.75 for v in u) / n
                    cells.append(f"{c90:.3f} / {c50:.3f}")
                    if axis != "theta":
                        hits = in_band.setdefault(label, [0, 0, 0])
                        hits[0] += BANDS[90][0] <= c90 <= BANDS[90][1]
                        hits[1] += BANDS[50][0] <= c50 <= BANDS[50][1]
                        hits[2] += 1
                lines.append(f"| {obj} | {attempt + 1} | {axis} | {n} | " + " | ".join(cells) + " |")
    lines.append("| x, y rows in 85-95 / 45-55 | | | | " + " | ".join(f"{h[0]} / {h[1]} of {h[2]}" for h in (in_band.get(label, [0, 0, 0]) for label in labels)) + " |")
    return "\n".join(lines)


# experiments.calibration_replay runs: logs/NAME/calibration.json, or one directory per object below it
REPLAY_VARIANTS = (("unstretched, bridged updates", "replay_bridging"), ("96 inducing points per GP", "replay_inducing_96"),
                   ("96 inducing points, bridged", "replay_inducing_96_bridging"))


def replay_table(logs: Path) -> str:
    """Coverage of the 90% / 50% intervals of the unstretched belief (``logs/UNSTRETCHED_RUN``) and of
    each variant's replay of the same runs (the same grasps and readings), per object,
    attempt and axis, and a last row counting the x and y rows inside the target bands."""
    base = logs / UNSTRETCHED_RUN / "calibration.json"
    variants = {label: [p for p in [logs / name / "calibration.json"] + [logs / name / obj / "calibration.json" for obj in ("box", "cylinder", "mug")]
                        if p.exists()] for label, name in REPLAY_VARIANTS}
    if not base.exists() or not any(variants.values()):
        return ("(run `python -m experiments.calibration_replay --models-dir DIR --objects OBJECT --out logs/NAME/OBJECT` for "
                + ", ".join(f"logs/{n}" for _, n in REPLAY_VARIANTS) + ")")
    columns = {"unstretched": json.loads(base.read_text())["rows"]}
    for label, paths in variants.items():
        if paths:
            columns[label] = [row for p in paths for row in json.loads(p.read_text())["rows"]]
    keyed = {label: {(r["object"], r["attempt"], r["axis"]): r for r in rows} for label, rows in columns.items()}
    labels = list(columns)
    lines = ["| object | attempt | axis | n | " + " | ".join(f"{label}: 90% / 50%" for label in labels) + " |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in labels) + " |"]
    counts = {label: [0, 0, 0] for label in labels}
    replayed = dict.fromkeys(k for label in labels[1:] for k in keyed[label])
    for key in [k for k in keyed["unstretched"] if k in replayed]:
        cells = [keyed[label].get(key) for label in labels]
        n = cells[0]["n"]  # a column replayed on other runs says how many
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {n} | "
                     + " | ".join("" if c is None else f"{c['coverage90']:.3f} / {c['coverage50']:.3f}" + ("" if c["n"] == n else f" (n {c['n']})")
                                  for c in cells) + " |")
        if key[2] != "theta":
            for label, c in zip(labels, cells):
                if c is not None:
                    counts[label][0] += BANDS[90][0] <= c["coverage90"] <= BANDS[90][1]
                    counts[label][1] += BANDS[50][0] <= c["coverage50"] <= BANDS[50][1]
                    counts[label][2] += 1
    lines.append("| x, y rows in 85-95 / 45-55 | | | | " + " | ".join(f"{h[0]} / {h[1]} of {h[2]}" for h in counts.values()) + " |")
    return "\n".join(lines) + "\n"


RATE_FIT, RATE_REPLAY = "rate_by_coverage", "replay_rate_by_coverage"  # experiments.rate_by_coverage, its replay (one directory per job)


def rate_table(logs: Path) -> str:
    """The learning rates chosen by coverage (``logs/RATE_FIT/*/rate_by_coverage.json``) and, on
    the runs they were not fitted on (``logs/RATE_REPLAY/*/calibration.json``: a replay of the
    unstretched calibration's later runs), the coverage of the 90% / 50% intervals with the shipped
    sandwich rates (each run's recorded PIT) and with the chosen ones, paired on the same grasps
    and readings; a last row counts the x and y rows inside the target bands."""
    fits = sorted((logs / RATE_FIT).glob("*/rate_by_coverage.json"))
    replays = sorted((logs / RATE_REPLAY).glob("*/calibration.json"))
    if not fits or not replays:
        return (f"(run `python -m experiments.rate_by_coverage --runs logs/{UNSTRETCHED_RUN}/calibration.json "
                f"--objects OBJECT --out logs/{RATE_FIT}/OBJECT --write-models DIR` and `python -m experiments.calibration_replay "
                f"--runs logs/{UNSTRETCHED_RUN}/calibration.json --models-dir DIR --skip 200 --objects OBJECT --out logs/{RATE_REPLAY}/OBJECT`)")
    fit_reports = [json.loads(p.read_text()) for p in fits]
    fitted = {obj: r for report in fit_reports for obj, r in report["objects"].items()}
    fit_runs = max(report["fit_runs"] for report in fit_reports)
    lines = ["| object | grasp | shipped (sandwich) rate | rate by coverage | coverage loss, fitting runs: shipped -> by coverage |",
             "| --- | --- | --- | --- | --- |"]
    for obj, r in fitted.items():
        for t in r["grasp_types"]:
            note = "" if t in r["attempted_types"] else " (never attempted: kept)"
            lines.append(f"| {obj} | {t} | {r['shipped'][t]:.2f} | {r['chosen'][t]:.2f}{note} | "
                         f"{r['loss_shipped']:.4f} -> {r['loss_chosen']:.4f} ({r['runs']} runs) |")
    pits: dict = {}
    seen = set()
    for p in replays:
        replay = json.loads(p.read_text())
        if replay["config"]["skip"] < fit_runs:
            raise ValueError(f"{p}: replays runs from {replay['config']['skip'] + 1} on, but the rates were fitted on the first {fit_runs}")
        for run in replay["runs"]:
            if (run["object"], run["trial"]) in seen:
                raise ValueError(f"{p}: {run['object']} run {run['trial']} is in another replay too")
            seen.add((run["object"], run["trial"]))
            for a in run["attempts_log"]:
                for axis in a["pit"]:
                    cell = pits.setdefault((run["object"], a["attempt"], axis), ([], []))
                    cell[0].append(a["recorded_pit"][axis])
                    cell[1].append(a["pit"][axis])
    lines += ["", "| object | attempt | axis | n | shipped (sandwich rates): 90% / 50% | rates by coverage: 90% / 50% |", "| --- | --- | --- | --- | --- | --- |"]
    counts = [[0, 0, 0], [0, 0, 0]]
    for (obj, attempt, axis), columns in sorted(pits.items(), key=lambda kv: (kv[0][0], kv[0][1], ("x", "y", "theta").index(kv[0][2]))):
        n = len(columns[0])
        cells = []
        for k, u in enumerate(columns):
            c90, c50 = sum(0.05 <= v <= 0.95 for v in u) / n, sum(0.25 <= v <= 0.75 for v in u) / n
            cells.append(f"{c90:.3f} / {c50:.3f}")
            if axis != "theta":
                counts[k][0] += BANDS[90][0] <= c90 <= BANDS[90][1]
                counts[k][1] += BANDS[50][0] <= c50 <= BANDS[50][1]
                counts[k][2] += 1
        lines.append(f"| {obj} | {attempt} | {axis} | {n} | " + " | ".join(cells) + " |")
    lines.append("| x, y rows in 85-95 / 45-55 | | | | " + " | ".join(f"{h[0]} / {h[1]} of {h[2]}" for h in counts) + " |")
    return "\n".join(lines) + "\n"


STRETCH_FIT = "stretch_by_coverage"
# Later fits: the densely refitted mug (README calibration step 13; every axis, then x and y alone, shipped), then
# the box per type in the hand frame on all 800 runs (step 14, shipped).
LATER_FITS = (("refitted densely", "stretch_dense_mug"), ("refitted densely, x and y stepped", "stretch_xy_mug"),
              ("per type, hand frame, 800 runs", "stretch_hand800_box"), ("by outcome, hand frame, 800 runs", "stretch_outcome800_mug"),
              ("refitted densely, by outcome, hand frame, 800 runs", "stretch_outcome800_dense_cylinder"))
STRETCH_RUNS = (("one stretch, full run", ONE_STRETCH_RUN), ("box top grasps apart", BOX_TOP_RUN),
                ("mug refitted densely", DENSE_MUG_RUN), ("shipped (steps 13-14)", SHIPPED_RUN))  # and replays of later runs


def _stretch_text(fit: dict, stretch: list | dict) -> str:
    """A chosen stretch as ``x / y / theta`` (``x / y`` for an object without a heading); one
    per outcome (``stretch_by_coverage --by-outcome``) as ``failed ..., held ...``."""
    if isinstance(stretch, dict):
        return ", ".join(f"{outcome} {_stretch_text(fit, row)}" for outcome, row in stretch.items())
    return " / ".join(f"{v:.2f}" for v in (stretch if "theta" in fit["axes"] else stretch[:2]))


def stretch_table(logs: Path) -> str:
    """The stretches chosen by coverage (``logs/STRETCH_FIT/*/stretch_by_coverage.json`` and ``LATER_FITS``: per
    object the chosen stretch and each iterate's loss on the fitting runs) and the coverage of
    the 90% / 50% intervals of the unstretched calibration (``logs/UNSTRETCHED_RUN``) beside runs with
    the stretched models (``STRETCH_RUNS``: full calibration runs on other true poses, not
    paired), with a last row counting the x and y rows inside the target bands."""
    fits = [("", p) for p in sorted((logs / STRETCH_FIT).glob("*/stretch_by_coverage.json"))]
    fits += [(f", {label}", logs / name / "stretch_by_coverage.json") for label, name in LATER_FITS if (logs / name / "stretch_by_coverage.json").exists()]
    runs = [(label, logs / name / "calibration.json") for label, name in STRETCH_RUNS if (logs / name / "calibration.json").exists()]
    base = logs / UNSTRETCHED_RUN / "calibration.json"
    if not fits or not runs or not base.exists():
        return (f"(run `python -m experiments.stretch_by_coverage --runs logs/{UNSTRETCHED_RUN}/calibration.json --objects OBJECT "
                f"--out logs/{STRETCH_FIT}/OBJECT --write-models DIR`, then `experiments.calibration` with those models into "
                + ", ".join(f"logs/{name}" for _, name in STRETCH_RUNS) + ")")
    lines = ["| object | stretch x / y / theta | iterate chosen | coverage loss per iterate, fitting runs | fitting runs |",
             "| --- | --- | --- | --- | --- |"]
    for label, p in fits:
        for obj, r in json.loads(p.read_text())["objects"].items():
            stretch = (", ".join(f"{t} {_stretch_text(r, c)}" for t, c in r["chosen_by_type"].items()) if "chosen_by_type" in r
                       else _stretch_text(r, r["chosen"]))
            lines.append(f"| {obj}{label} | {stretch} | {r['chosen_iterate']} | " + " -> ".join(f"{h['loss']:.4f}" for h in r["iterates"])
                         + f" | {r['runs']} |")
    columns = [("unstretched", json.loads(base.read_text()))] + [(label, json.loads(path.read_text())) for label, path in runs]
    keyed = [{(r["object"], r["attempt"], r["axis"]): r for r in report["rows"]} for _, report in columns]
    seeds = ", ".join(f"{label} seed {report['config']['seed']}" for label, report in columns)
    lines += ["", f"Full calibration runs ({seeds}; 95% Wilson intervals in the JSON):", "",
              "| object | attempt | axis | n | " + " | ".join(f"{label}: 90% / 50%" for label, _ in columns) + " |",
              "| --- | --- | --- | --- | " + " | ".join("---" for _ in columns) + " |"]
    counts = [[0, 0, 0] for _ in columns]
    for key in keyed[0]:
        cells = [k.get(key) for k in keyed]
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {cells[0]['n']} | "
                     + " | ".join("" if c is None else f"{c['coverage90']:.3f} / {c['coverage50']:.3f}" for c in cells) + " |")
        if key[2] != "theta":
            for count, c in zip(counts, cells):
                if c is not None:
                    count[0] += BANDS[90][0] <= c["coverage90"] <= BANDS[90][1]
                    count[1] += BANDS[50][0] <= c["coverage50"] <= BANDS[50][1]
                    count[2] += 1
    lines.append("| x, y rows in 85-95 / 45-55 | | | | " + " | ".join(f"{h[0]} / {h[1]} of {h[2]}" for h in counts) + " |")
    return "\n".join(lines) + "\n"


def study_table(logs: Path) -> str:
    path = logs / "study" / "results.md"
    if not path.exists():
        return "(run the study command above)"
    config = json.loads((logs / "study" / "results.json").read_text())["config"]
    # The comparisons' table keeps its mean-attempts rows here; every metric is in results.md.
    rows, table = [], None
    for line in path.read_text().splitlines():
        if line.startswith("| object | uncertainty | method | baseline"):
            table = "comparisons"
        if table == "comparisons" and line.startswith("| ") and not line.startswith(("| object", "| ---")) and "| mean_attempts |" not in line:
            continue
        rows.append(line)
    text = "\n".join(rows).replace("Against stability, paired over trials:", "Against stability, paired over trials (mean attempts, a failure "
                                                                            "counted as attempts + 1; every metric in `logs/study/results.md`):")
    return (f"{config['trials']} trials per row, {config['attempts']} attempts, {config['particles']} particles, "
            f"{config['grasps']} candidates, {config['samples']} readings per candidate, seed {config['seed']}:\n\n" + text + "\n")


def identity_table(logs: Path) -> str:
    path = logs / "identity" / "identity.md"
    if not path.exists():
        return "(run the identity command above)"
    report = json.loads((logs / "identity" / "identity.json").read_text())
    c = report["config"]
    return (f"Uniform prior over {', '.join(c['objects'])}, {c['uncertainty']} pose uncertainty; {c['trials']} trials per true object, "
            f"{c['attempts']} attempts, {c['particles']} particles, {c['grasps']} candidates, {c['samples']} readings per candidate, "
            f"seed {c['seed']}; {report['elapsed_s'] / 60:.1f} min with {c['workers']} worker{'s' * (c['workers'] > 1)}. Last column: the fraction of episodes "
            f"with P(true object) >= 0.9 after attempt 2 (or at the end of an episode that ended sooner), 95% Wilson interval:\n\n"
            + path.read_text())


def at_truth_table(logs: Path) -> str:
    path = logs / "readings_at_truth" / "readings_at_truth.md"
    if not path.exists():
        return f"(run `python -m experiments.readings_at_truth --runs logs/{SHIPPED_RUN}/calibration.json --out logs/readings_at_truth`)"
    return path.read_text()


def attempt_pairs_table(logs: Path) -> str:
    path = logs / "readings_at_truth" / "attempt_pairs.md"
    if not path.exists():
        return f"(run `python -m experiments.readings_at_truth --runs logs/{SHIPPED_RUN}/calibration.json --out logs/readings_at_truth`)"
    return path.read_text()


def sandwich_table(logs: Path) -> str:
    path = logs / "sandwich_sites" / "sandwich_sites.json"
    if not path.exists():
        return "(run `python -m experiments.sandwich_sites --out logs/sandwich_sites`)"
    rows = json.loads(path.read_text())["rows"]
    sites = ("approach", "fingers", "stable", "all")
    fmt = lambda values: " / ".join(f"{v:.2f}" for v in values)  # noqa: E731
    lines = ["| object | grasp | held-out grasps | axes | " + " | ".join(f"J/H {s}" for s in sites) + " | approach-fingers score correlation |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in sites) + " | --- |"]
    for r in rows:
        lines.append(f"| {r['object']} | {r['approach']} | {r['grasps']} | {' / '.join(r['axes'])} | "
                     + " | ".join(fmt(r["ratio"][s]) for s in sites) + f" | {fmt(r['approach_fingers_score_correlation'])} |")
    return "\n".join(lines) + "\n"


DISTANCE_RUN = "rate_by_distance"  # experiments.rate_from_episodes on the calibration run's poses after the first 200


def distance_table(logs: Path) -> str:
    """``J / H`` per site and axis by the grasp's distance from the object, on calibration
    episodes' attempts (``experiments.rate_from_episodes``; ``-``: the mean curvature is not negative)."""
    path = logs / DISTANCE_RUN / "rate_from_episodes.json"
    if not path.exists():
        return (f"(run `python -m experiments.rate_from_episodes --runs logs/{UNSTRETCHED_RUN}/calibration.json --skip 200 "
                f"--out logs/{DISTANCE_RUN}`)")
    report = json.loads(path.read_text())
    sites = SITES_AND_ALL
    fmt = lambda values: " / ".join("-" if v is None else f"{v:.2f}" for v in values)  # noqa: E731
    lines = ["| object | grasp | distance | attempts | " + " | ".join(f"J/H {s}" for s in sites) + " |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in sites) + " |"]
    for r in report["rows"]:
        for b in r.get("by_distance", []):
            span = f"{b['from_m'] * 100:g}-{b['to_m'] * 100:g} cm" if b["to_m"] is not None else f">= {b['from_m'] * 100:g} cm"
            lines.append(f"| {r['object']} | {r['approach']} | {span} | {b['grasps']} | " + " | ".join(fmt(b["j_over_h"][s]) for s in sites) + " |")
    return "\n".join(lines) + "\n"


def replace(text: str, name: str, body: str) -> str:
    pattern = re.compile(rf"(<!-- {name}:begin -->\n).*?(<!-- {name}:end -->)", re.S)
    if not pattern.search(text):
        raise ValueError(f"README has no {name} markers")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(2), text)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    tables = {"accuracy": accuracy_table, "belief": belief_table, "calibration": calibration_table, "benchmarks": benchmark_lines,
              "study": study_table, "identity": identity_table, "sandwich": sandwich_table, "offset": offset_table,
              "distance": distance_table, "replay": replay_table, "rate": rate_table, "stretch": stretch_table,
              "at_truth": at_truth_table, "attempt_pairs": attempt_pairs_table, "seeds": seeds_table, "peaks": peaks_table, "hand_frame": hand_frame_table, "bridging": lambda logs: belief_table(logs, "belief_accuracy_bridging")}
    parser.add_argument("--logs", type=Path, default=Path("logs"))
    parser.add_argument("--only", default=None, help=f"comma-separated tables to refresh, the rest left as they are ({', '.join(tables)}; "
                                                     f"default: all, a table whose results are missing says how to make them)")
    args = parser.parse_args(argv)
    only = list(tables) if args.only is None else [t.strip() for t in args.only.split(",")]
    unknown = [t for t in only if t not in tables]
    if unknown:
        parser.error(f"--only: unknown table(s) {unknown}; known: {', '.join(tables)}")
    text = README.read_text()
    for name in only:
        text = replace(text, name, tables[name](args.logs))
    README.write_text(text)
    print(f"updated {README}")


if __name__ == "__main__":
    main()
