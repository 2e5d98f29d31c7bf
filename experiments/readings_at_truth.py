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
heading and distance of the grasp from the object's centre. Writes ``OUT/readings_at_truth.json``
and ``OUT/readings_at_truth.md``.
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


def attempts_of(runs: list[dict], kind: str):
    """``(r (A, 3), readings)`` of every recorded attempt of grasp type ``kind`` at its true relative pose."""
    from experiments.calibration import READING_FIELDS, recorded_attempt
    from probgrasp.gp.prediction import Readings
    from probgrasp.pose import Pose2D

    rel, readings = [], []
    for run in runs:
        truth = Pose2D.from_tensor(torch.tensor(run["truth"], dtype=torch.float64))
        for attempt in run["attempts_log"]:
            grasp, z = recorded_attempt(attempt)
            if grasp.approach == kind:
                rel.append(grasp.relative(truth).as_tensor())
                readings.append(z)
    if not rel:
        return None, None
    stacked = Readings(*(torch.stack([getattr(z, f) for z in readings]) for f in READING_FIELDS))
    return torch.stack(rel), stacked


def object_rows(models, runs: list[dict]) -> list[dict]:
    """Per grasp type and reading: the PIT summary overall, by relative heading and by distance."""
    rows = []
    for kind in models.types:
        r, z = attempts_of(runs, kind)
        if r is None:
            continue
        with torch.no_grad():
            pred = models.predict(r, kind, heads=HEADS)
        heading = np.digitize(r[:, 2].numpy(), np.linspace(-math.pi, math.pi, HEADING_BINS + 1)[1:-1])
        distance = np.digitize(r[:, :2].norm(dim=-1).numpy(), DISTANCE_EDGES_M[1:-1])
        pits = {"approach": (approach_pit(pred, z.approach).numpy(), np.ones(len(r), dtype=bool))}
        joints, stopped = joint_pits(pred, z.joint_angles)
        for j, name in enumerate(JOINT_NAMES):
            pits[name] = (joints[:, j].numpy(), stopped[:, j].numpy())
        for reading, (u, mask) in pits.items():
            row = {"type": kind, "reading": reading, **summary(u[mask]),
                   "by_heading": [summary(u[mask & (heading == b)]) for b in range(HEADING_BINS)],
                   "by_distance": [summary(u[mask & (distance == b)]) for b in range(len(DISTANCE_EDGES_M) - 1)]}
            rows.append(row)
    return rows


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
              "heading_bins": HEADING_BINS, "distance_edges_m": [e if math.isfinite(e) else None for e in DISTANCE_EDGES_M], "objects": {}}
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
        report["objects"][obj] = object_rows(models, mine)
    write_json(args.out / "readings_at_truth.json", report)
    atomic_write(args.out / "readings_at_truth.md", markdown(report))
    if not args.quiet:
        print(markdown(report))
    return report


if __name__ == "__main__":
    main()
