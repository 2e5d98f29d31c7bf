"""Are the sensor models right where the hand grasps? Each reading's PIT at the true pose.

    python -m experiments.readings_at_truth --runs logs/calibration_shipped/calibration.json --out logs/readings_at_truth

The held-out metrics of training (``models.json``) average over relative poses spread across
+-8 cm and every heading; the belief reads the models where the planner grasps, near the
object's centre. This replays every recorded attempt of an ``experiments.calibration`` run at
its true relative pose ``r = G^-1 O`` and asks whether what the simulated hand read there is
distributed as the models predict, per continuous reading (the shipped models' GPs at their
point predictions, untempered, unstretched, no pose offset: a check of the GPs, not of the
belief's likelihood):

* the approach shortfall ``d``: its PIT under the predicted mixture (free with probability
  ``a``: ``Normal(free_mean, free_scale)``; else ``StudentT(approach_df, mean, scale)``);
* each stopped finger's proximal and distal joint: its PIT under the stopped regime's
  Student-t (a finger is taken as stopped by the training data's rule, ``observed_stopped``).

For right models every PIT is uniform: mean 0.5, 5% of them below 0.05 and 5% above 0.95. A
mean PIT well below 0.5 says the simulator's reading sits below the models' prediction at the
truth, so the belief moves to poses where the models predict lower: a bias of the pose, not
only of its spread. Rows per object, grasp type and reading, overall and by the relative
heading and distance of the grasp from the object's centre.

Are two attempts at the same object independent evidence? The belief multiplies their
likelihoods as if their readings' errors were independent given the pose. The simulator is
deterministic, so what the models get wrong is a function of the relative pose, and two attempts
of one run whose relative poses nearly coincide could err alike. Per object and grasp type, every
pair of attempts of the same run is binned by the distance between their relative poses
(``PAIR_EDGES_M``, the headings within ``PAIR_MAX_HEADING`` of each other modulo the symmetry),
and the correlation of the two attempts' normal scores ``Phi^-1(PIT)`` is reported for the
approach shortfall and, averaged over the six joints, for the stopped joints (pairs where both
stopped). For right models it is 0 at every distance. Whether such pairs are what the belief
gets wrong: the runs' own coverage after each later attempt (their recorded PITs), split by
whether that attempt was a near repeat (its relative pose within ``REPEAT_M`` and
``PAIR_MAX_HEADING`` of an earlier attempt's of the same type) or not. Writes
``OUT/readings_at_truth.json`` (with ``pairs`` and ``repeats`` per object), ``OUT/readings_at_truth.md``
and ``OUT/attempt_pairs.md``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from experiments._args import choice_list, output_dir
from probgrasp.io import atomic_write, write_json

HEADING_BINS = 8  # relative heading bins over (-pi, pi]
DISTANCE_EDGES_M = (0.0, 0.01, 0.02, 0.04, math.inf)  # |r_xy|: how far the grasp was from the centre
TAIL = 0.05
HEADS = ("closed", "joints", "approach_free", "approach")
JOINT_NAMES = tuple(f"f{f + 1} {part}" for f in range(3) for part in ("proximal", "distal"))  # the joints' order
PAIR_EDGES_M = (0.0, 0.003, 0.006, 0.012, 0.03, math.inf)  # distance between two attempts' relative poses (x, y)
PAIR_MAX_HEADING = 0.3  # rad: pairs whose relative headings differ more are left out
PAIR_MIN = 10  # pairs: fewer give no correlation
REPEAT_M = 0.006  # a later attempt this near an earlier one's relative pose is a near repeat


def student_cdf(x: torch.Tensor, df: torch.Tensor) -> torch.Tensor:
    """CDF of a standard Student-t with ``df`` degrees of freedom at ``x`` (broadcast)."""
    from scipy.stats import t

    return torch.as_tensor(t.cdf(x.numpy(), np.broadcast_to(df.numpy(), x.shape)), dtype=x.dtype)


def approach_pit(pred, shortfall: torch.Tensor) -> torch.Tensor:
    """``(B,)`` PIT of the shortfall ``(B,)`` under the predicted free / stopped mixture."""
    par, a = pred.params, pred.approach_free_prob.clamp(0.0, 1.0)
    free = torch.special.ndtr((shortfall - par.free_mean) / par.free_scale)
    stopped = student_cdf((shortfall - pred.approach_mean) / pred.approach_scale, par.approach_df)
    return a * free + (1 - a) * stopped


def joint_pits(pred, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, 6)`` PITs of the joints ``(B, 6)`` under the stopped regime's Student-t, and the
    ``(B, 6)`` mask of the joints whose finger was stopped (only those PITs are meaningful)."""
    from probgrasp import sensing

    stopped = sensing.observed_stopped(joints, pred.params).repeat_interleave(2, dim=-1)
    return student_cdf((joints - pred.joint_mean) / pred.joint_scale, pred.params.joint_df), stopped


def summary(u: np.ndarray) -> dict:
    """``n``, mean PIT and the two tails' fractions of the PITs ``u``."""
    return {"n": int(u.size), "mean_pit": float(u.mean()) if u.size else None,
            "below": float((u < TAIL).mean()) if u.size else None, "above": float((u > 1 - TAIL).mean()) if u.size else None}


def attempts_of(runs: list[dict], kind: str, with_runs: bool = False):
    """``(r (A, 3), readings)`` of every recorded attempt of grasp type ``kind`` at its true
    relative pose; with ``with_runs``, also each attempt's run index and attempt index ``(A, 2)``."""
    from experiments.calibration import READING_FIELDS, recorded_attempt
    from probgrasp.gp.prediction import Readings
    from probgrasp.pose import Pose2D

    rel, readings, run_of = [], [], []
    for i, run in enumerate(runs):
        truth = Pose2D.from_tensor(torch.tensor(run["truth"], dtype=torch.float64))
        for t, attempt in enumerate(run["attempts_log"]):
            grasp, z = recorded_attempt(attempt)
            if grasp.approach == kind:
                rel.append(grasp.relative(truth).as_tensor())
                readings.append(z)
                run_of.append((i, t))
    if not rel:
        return (None, None, None) if with_runs else (None, None)
    stacked = Readings(*(torch.stack([getattr(z, f) for z in readings]) for f in READING_FIELDS))
    return (torch.stack(rel), stacked, np.array(run_of)) if with_runs else (torch.stack(rel), stacked)


def reading_pits(models, kind: str, r: torch.Tensor, z) -> dict:
    """``{reading: (PIT (A,), counted (A,) bool)}`` at the relative poses ``r (A, 3)``: the
    approach shortfall (always counted) and each joint (counted where its finger stopped)."""
    with torch.no_grad():
        pred = models.predict(r, kind, heads=HEADS)
    pits = {"approach": (approach_pit(pred, z.approach).numpy(), np.ones(len(r), dtype=bool))}
    joints, stopped = joint_pits(pred, z.joint_angles)
    for j, name in enumerate(JOINT_NAMES):
        pits[name] = (joints[:, j].numpy(), stopped[:, j].numpy())
    return pits


def pair_indices(r: np.ndarray, run_of: np.ndarray, symmetry: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, distance, near_heading)`` of every pair ``i < j`` of attempts of the same run
    (``run_of (A,)``): the x-y distance between their relative poses ``r (A, 3)`` and whether their
    headings lie within ``PAIR_MAX_HEADING`` modulo ``symmetry`` (0: no heading, always)."""
    from probgrasp.pose import wrap_symmetric

    i, j = np.triu_indices(len(run_of), k=1)
    same = run_of[i] == run_of[j]
    i, j = i[same], j[same]
    d = r[i] - r[j]
    near_heading = np.ones(len(i), dtype=bool) if symmetry == 0 else np.abs(wrap_symmetric(torch.from_numpy(d[:, 2]), symmetry).numpy()) < PAIR_MAX_HEADING
    return i, j, np.hypot(d[:, 0], d[:, 1]), near_heading


def repeat_rows(runs: list[dict], r: np.ndarray, index: np.ndarray, symmetry: int) -> list[dict]:
    """Per later attempt ``t`` (2, 3, ...): the coverage of the runs' recorded 90% / 50% intervals
    (x and y) after it, for the runs whose attempt ``t`` was a near repeat (``REPEAT_M``) of an
    earlier attempt of the same type and for the others; ``index (A, 2)``: each attempt's run
    and attempt index, ``r (A, 3)`` its relative pose at the truth."""
    i, j, distance, near_heading = pair_indices(r, index[:, 0], symmetry)
    repeated = {tuple(index[j[k]]) for k in np.flatnonzero(near_heading & (distance < REPEAT_M))}  # j is the later attempt
    rows = []
    for t in sorted({int(a) for a in index[:, 1] if a > 0}):
        groups = {"repeat": [], "other": []}
        for run_index, attempt_index in index[index[:, 1] == t]:
            pit = runs[run_index]["attempts_log"][attempt_index]["pit"]
            groups["repeat" if (run_index, attempt_index) in repeated else "other"].append(pit)
        row = {"attempt": t + 1}
        for name, pits in groups.items():
            row[name] = {"n": len(pits), **{f"{axis}{level}": float(np.mean([lo <= p[axis] <= hi for p in pits])) if pits else None
                                            for axis in ("x", "y") for level, (lo, hi) in ((90, (0.05, 0.95)), (50, (0.25, 0.75)))}}
        rows.append(row)
    return rows


def pair_rows(pits: dict, r: np.ndarray, run_of: np.ndarray, symmetry: int) -> list[dict]:
    """Per ``PAIR_EDGES_M`` bin, the pairs of attempts of the same run (``run_of (A,)``) whose
    relative poses ``r (A, 3)`` lie that far apart in x and y (and within ``PAIR_MAX_HEADING`` in
    heading modulo ``symmetry``; 0: no heading), and the correlation of their normal scores:
    ``approach``, and ``joints`` the mean over the joints of each joint's (pairs where both
    counted; ``None`` under ``PAIR_MIN`` pairs)."""
    from scipy.stats import norm

    i, j, distance, near_heading = pair_indices(r, run_of, symmetry)
    scores = {name: (norm.ppf(np.clip(u, 1e-6, 1 - 1e-6)), counted) for name, (u, counted) in pits.items()}

    def corr(name: str, chosen: np.ndarray) -> float | None:
        score, counted = scores[name]
        both = chosen & counted[i] & counted[j]
        return float(np.corrcoef(score[i[both]], score[j[both]])[0, 1]) if both.sum() >= PAIR_MIN else None

    rows = []
    for b in range(len(PAIR_EDGES_M) - 1):
        chosen = near_heading & (distance >= PAIR_EDGES_M[b]) & (distance < PAIR_EDGES_M[b + 1])
        joints = [c for c in (corr(name, chosen) for name in JOINT_NAMES) if c is not None]
        rows.append({"from_m": PAIR_EDGES_M[b], "to_m": PAIR_EDGES_M[b + 1] if math.isfinite(PAIR_EDGES_M[b + 1]) else None,
                     "pairs": int(chosen.sum()), "approach": corr("approach", chosen), "joints": float(np.mean(joints)) if joints else None})
    return rows


def object_rows(models, runs: list[dict]) -> tuple[list[dict], list[dict], list[dict]]:
    """Per grasp type and reading: the PIT summary overall, by relative heading and by distance;
    per grasp type the attempt pairs' correlations (``pair_rows``) and the coverage after near
    repeats and other attempts (``repeat_rows``)."""
    rows, pairs, repeats = [], [], []
    for kind in models.types:
        r, z, index = attempts_of(runs, kind, with_runs=True)
        if r is None:
            continue
        pits = reading_pits(models, kind, r, z)
        heading = np.digitize(r[:, 2].numpy(), np.linspace(-math.pi, math.pi, HEADING_BINS + 1)[1:-1])
        distance = np.digitize(r[:, :2].norm(dim=-1).numpy(), DISTANCE_EDGES_M[1:-1])
        for reading, (u, mask) in pits.items():
            row = {"type": kind, "reading": reading, **summary(u[mask]),
                   "by_heading": [summary(u[mask & (heading == b)]) for b in range(HEADING_BINS)],
                   "by_distance": [summary(u[mask & (distance == b)]) for b in range(len(DISTANCE_EDGES_M) - 1)]}
            rows.append(row)
        pairs.append({"type": kind, "bins": pair_rows(pits, r.numpy(), index[:, 0], models.symmetry)})
        repeats.append({"type": kind, "attempts": repeat_rows(runs, r.numpy(), index, models.symmetry)})
    return rows, pairs, repeats


def markdown(report: dict) -> str:
    edges = DISTANCE_EDGES_M
    dist = [f"{edges[i] * 100:.0f}-{edges[i + 1] * 100:.0f} cm" if math.isfinite(edges[i + 1]) else f">{edges[i] * 100:.0f} cm"
            for i in range(len(edges) - 1)]
    lines = ["| object | type | reading | n | mean PIT | < 0.05 | > 0.95 | mean PIT by distance from the centre (" + ", ".join(dist) + ") |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for obj, rows in report["objects"].items():
        for row in rows:
            if row["n"] == 0:
                continue
            by = " / ".join("-" if b["mean_pit"] is None else f"{b['mean_pit']:.2f}" for b in row["by_distance"])
            lines.append(f"| {obj} | {row['type']} | {row['reading']} | {row['n']} | {row['mean_pit']:.3f} | {row['below']:.3f} | "
                         f"{row['above']:.3f} | {by} |")
    return "\n".join(lines) + "\n"


def pairs_markdown(report: dict) -> str:
    """The attempt pairs' correlations, one line per object and grasp type with pairs."""
    edges = PAIR_EDGES_M
    bins = [f"{edges[b] * 1000:.0f}-{edges[b + 1] * 1000:.0f} mm" if math.isfinite(edges[b + 1]) else f">{edges[b] * 1000:.0f} mm"
            for b in range(len(edges) - 1)]
    fmt = lambda v: "-" if v is None else f"{v:+.2f}"  # noqa: E731
    lines = ["| object | type | " + " | ".join(f"{b}: pairs, approach / joints" for b in bins) + " |",
             "| --- | --- | " + " | ".join("---" for _ in bins) + " |"]
    for obj, per_type in report["pairs"].items():
        for row in per_type:
            if sum(b["pairs"] for b in row["bins"]):
                lines.append(f"| {obj} | {row['type']} | " + " | ".join(f"{b['pairs']}, {fmt(b['approach'])} / {fmt(b['joints'])}" for b in row["bins"]) + " |")
    cov = lambda g: f"{g['n']}: " + ("-" if not g["n"] else f"{g['x90']:.2f} / {g['x50']:.2f}, {g['y90']:.2f} / {g['y50']:.2f}")  # noqa: E731
    lines += ["", f"Coverage after a later attempt (the runs' own PITs; n: x 90% / 50%, y 90% / 50%), split by whether it was within "
              f"{REPEAT_M * 1000:.0f} mm and {PAIR_MAX_HEADING} rad of an earlier attempt of its type at the truth:", "",
              "| object | type | attempt | near repeat | other |", "| --- | --- | --- | --- | --- |"]
    for obj, per_type in report["repeats"].items():
        for row in per_type:
            for a in row["attempts"]:
                if a["repeat"]["n"] + a["other"]["n"] >= PAIR_MIN:
                    lines.append(f"| {obj} | {row['type']} | {a['attempt']} | {cov(a['repeat'])} | {cov(a['other'])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration_shipped/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--models-dir", type=Path, default=None, help="read the objects' models here first (default: the shipped ones)")
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if not args.runs.is_file():
        parser.error(f"--runs: no such file {args.runs}")
    import json

    from probgrasp.gp.checkpoint import load_models

    runs = json.loads(args.runs.read_text())["runs"]
    objects = args.objects or list(dict.fromkeys(r["object"] for r in runs))
    report = {"runs": str(args.runs), "models_dir": None if args.models_dir is None else str(args.models_dir),
              "heading_bins": HEADING_BINS, "distance_edges_m": [e if math.isfinite(e) else None for e in DISTANCE_EDGES_M],
              "pair_max_heading": PAIR_MAX_HEADING, "repeat_m": REPEAT_M,
              "objects": {}, "pairs": {}, "repeats": {}}
    for obj in objects:
        mine = [r for r in runs if r["object"] == obj]
        if not mine:
            parser.error(f"--objects: {args.runs} has no runs of {obj}")
        if args.models_dir is None:
            models = load_models(obj)
        elif (args.models_dir / obj / "models.pt").is_file():  # no silent fallback to the shipped models
            models = load_models(args.models_dir / obj / "models.pt", expected_object=obj)
        else:
            parser.error(f"--models-dir {args.models_dir} has no {obj}/models.pt")
        report["objects"][obj], report["pairs"][obj], report["repeats"][obj] = object_rows(models, mine)
    write_json(args.out / "readings_at_truth.json", report)
    atomic_write(args.out / "readings_at_truth.md", markdown(report))
    atomic_write(args.out / "attempt_pairs.md", pairs_markdown(report))
    if not args.quiet:
        print(markdown(report) + "\n" + pairs_markdown(report))
    return report


if __name__ == "__main__":
    main()
