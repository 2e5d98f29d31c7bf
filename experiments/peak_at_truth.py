"""Where does one attempt's likelihood peak, against the truth?

    python -m experiments.peak_at_truth --runs logs/calibration_shipped/calibration.json --poses 200 --out logs/peak_at_truth

A stretch, a learning rate or a pose offset changes how wide an attempt's likelihood is about its
peak; none of them moves the peak. This replays every recorded attempt that touched (of each
object's first ``--poses`` runs of an ``experiments.calibration`` JSON), finds the peak of its
untempered, unstretched likelihood over relative poses (``probgrasp.stretch.find_peak``, the
search the stretch uses) and reports the peak minus the true relative pose ``r = G^-1 O`` in the
hand frame (x along the approach, y across it, theta modulo the symmetry), per object, grasp
type, outcome (the shake test failed or held) and attempt: how many, the median, mean and
spread, and the share of peaks above the truth. For right models (and readings as informative
as these) the peak scatters about the truth: median near 0, half above. A median that is
several spreads' worth of the belief's width from 0 is a bias of the likelihood: the belief
after several such attempts sits off the truth, on the same side of it along the hand's axis,
and a belief that is centred off the truth reads as one that is too narrow on the world axes.
Writes ``OUT/peak_at_truth.json`` (every attempt's peak and true relative pose) and
``OUT/peak_at_truth.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from experiments._args import choice_list, output_dir, positive_int
from experiments._jobs import run_jobs
from experiments.calibration import checkpoints_for, recorded_runs
from probgrasp.io import atomic_write, write_json

_MODELS: dict = {}
AXES_MM = (("x", 0, 1000.0), ("y", 1, 1000.0), ("theta", 2, 1.0))  # hand-frame axis, its index, the unit factor (mm; rad)


def peaks_of_run(job: dict) -> list[dict]:
    """The peak and the true relative pose ``(3,)`` of each attempt of ``job["run"]`` that
    touched, with the models of the checkpoint ``job["checkpoint"]`` (a path)."""
    import torch

    from experiments.calibration import recorded_attempt
    from probgrasp import sensing, stretch
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.model import LIKELIHOOD_HEADS, predict_for_likelihood
    from probgrasp.pose import Pose2D, wrap_symmetric

    torch.set_num_threads(1)
    run = job["run"]
    if job["checkpoint"] not in _MODELS:
        _MODELS[job["checkpoint"]] = load_models(job["checkpoint"], expected_object=run["object"])
    models = _MODELS[job["checkpoint"]]
    truth = Pose2D.from_tensor(torch.tensor(run["truth"], dtype=torch.float64))
    out = []
    for t, attempt in enumerate(run["attempts_log"]):
        if not attempt["touched"]:
            continue
        grasp, readings = recorded_attempt(attempt)
        kind = grasp.approach
        with torch.no_grad():
            peak = stretch.find_peak(lambda q: sensing.log_prob(predict_for_likelihood(models, q, kind, LIKELIHOOD_HEADS), readings),
                                     models.symmetry)
        r = grasp.relative(truth).as_tensor()
        error = torch.cat([peak[:2] - r[:2], wrap_symmetric(peak[2:] - r[2:], models.symmetry)])
        out.append({"object": run["object"], "trial": run["trial"], "attempt": t + 1, "type": kind,
                    "outcome": "held" if attempt["stable"] else "failed", "symmetry": models.symmetry, "r_true": r.tolist(), "peak": peak.tolist(), "error": error.tolist()})
    return out


def summary_rows(peaks: list[dict]) -> list[dict]:
    """Per object, type, outcome and attempt: ``n`` and per hand-frame axis the median, mean and
    standard deviation of the peak's error (mm; theta in rad, left out for an object without a
    heading, symmetry 0) and the share above the truth."""
    rows = []
    for key in sorted({(p["object"], p["type"], p["outcome"], p["attempt"]) for p in peaks}):
        mine = [p for p in peaks if (p["object"], p["type"], p["outcome"], p["attempt"]) == key]
        errors = np.array([p["error"] for p in mine])
        row = {"object": key[0], "type": key[1], "outcome": key[2], "attempt": key[3], "n": len(errors)}
        for axis, i, unit in AXES_MM:
            if axis == "theta" and mine[0]["symmetry"] == 0:
                continue
            e = errors[:, i] * unit
            row[axis] = {"median": float(np.median(e)), "mean": float(e.mean()), "sd": float(e.std()), "above": float((e > 0).mean())}
        rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| object | type | outcome | attempt | n | x (mm): median / mean / sd, above | y (mm): median / mean / sd, above | theta (rad): median / sd, above |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        cells = [f"{r[a]['median']:+.2f} / {r[a]['mean']:+.2f} / {r[a]['sd']:.2f}, {r[a]['above']:.2f}" for a in ("x", "y")]
        cells.append(f"{r['theta']['median']:+.3f} / {r['theta']['sd']:.3f}, {r['theta']['above']:.2f}" if "theta" in r else "")
        lines.append(f"| {r['object']} | {r['type']} | {r['outcome']} | {r['attempt']} | {r['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration_shipped/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--poses", type=positive_int, default=200, help="each object's first POSES runs")
    parser.add_argument("--models-dir", type=Path, default=None, help="read the objects' models here first (default: the shipped ones)")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    runs = recorded_runs(parser, args.runs)
    paths = checkpoints_for(parser, runs, args.models_dir, args.objects, args.runs)
    jobs = [{"run": r, "checkpoint": str(path.resolve())} for obj, path in paths.items() for r in [r for r in runs if r["object"] == obj][:args.poses]]
    peaks = [p for found in run_jobs(peaks_of_run, jobs, args.workers, "peaks", "run", args.quiet) for p in found]
    rows = summary_rows(peaks)
    report = {"runs": str(args.runs), "poses": args.poses, "models_dir": None if args.models_dir is None else str(args.models_dir),
              "rows": rows, "peaks": peaks}
    write_json(args.out / "peak_at_truth.json", report)
    atomic_write(args.out / "peak_at_truth.md", markdown(rows))
    if not args.quiet:
        print(markdown(rows))
    return report


if __name__ == "__main__":
    main()
