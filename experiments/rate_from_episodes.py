"""The likelihood's learning rate estimated where the planner puts grasps, not on the training split.

    python -m experiments.rate_from_episodes --runs logs/calibration_offset_1se/calibration.json --skip 200 \\
        --out logs/rate_from_episodes

The shipped rate (``probgrasp.gp.tempering``) is the sandwich ``w = p / tr(H^-1 J)`` over the
training data's held-out split, 60% of which are far misses. Here the same sandwich is taken
over the attempts of calibration episodes (``experiments.calibration`` records every attempt's
grasp and readings and the true pose): each attempt's score and curvature at its true relative
pose, per object and grasp type. ``--skip N`` leaves out each object's first ``N`` runs, so
that the rate can be estimated on true poses that a calibration run with the first ``N`` seeds
never uses. A grasp type with fewer than ``--min-grasps`` attempts gets no estimate.

Where does the likelihood over- or understate? Each type's attempts are also split by the
distance ``|r_xy|`` of the grasp from the object (``DISTANCE_EDGES_M``; the last bin's ``to_m`` is
``null``: open), and per bin ``J / H``
is reported per axis for each site (the approach stop, the fingers with the palm pad, the shake
outcome) and for the whole attempt (1 for a correct model; above 1 the likelihood is sharper
than its errors allow, below 1 flatter; ``null`` where the mean curvature is not negative, so
that the ratio means nothing). A bin with fewer than ``--min-grasps`` attempts is
left out. Each type and bin also gets the NLPD of its attempts at their true relative poses
(``nlpd``: the held-out density where the planner grasps, which the training's held-out split,
60% far misses, says little about). ``--models-dir DIR`` scores the models at
``DIR/<object>/models.pt`` instead of the shipped ones. Writes ``OUT/rate_from_episodes.json``
(rates, NLPD, per-axis ``J / H``, counts, the bins) and prints them; it changes no models.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments._args import nonnegative_int, output_dir, positive_int
from probgrasp.io import write_json

DISTANCE_EDGES_M = (0.0, 0.005, 0.01, 0.02, 0.04, float("inf"))  # bins of |r_xy|
SITES_AND_ALL = ("approach", "fingers", "stable", "all")


def attempts_of(runs: list[dict], approach: str):
    """The true relative poses ``(n, 3)`` and readings (batch ``(n,)``, ``None`` if there are
    none) of ``runs``' attempts with ``approach``."""
    import torch

    from experiments.calibration import READING_FIELDS, recorded_attempt
    from probgrasp.gp.prediction import Readings
    from probgrasp.pose import Pose2D

    relative, readings = [], []
    for run in runs:
        truth = Pose2D.from_tensor(torch.tensor(run["truth"], dtype=torch.float64))
        for grasp, z in map(recorded_attempt, run["attempts_log"]):
            if grasp.approach == approach:
                relative.append(grasp.relative(truth).as_tensor())
                readings.append(z)
    if not relative:
        return torch.zeros(0, 3, dtype=torch.float64), None
    return torch.stack(relative), Readings(*(torch.stack([getattr(z, f) for z in readings]) for f in READING_FIELDS))


def attempt_scores(type_models, relative, readings):
    """Per-attempt scores ``(4, n, p)`` and Hessians ``(4, n, p, p)`` at ``relative (n, 3)`` of
    each site and of the whole attempt (``SITES_AND_ALL`` order; one pass of predictions)."""
    import torch

    from probgrasp.gp.tempering import site_scores_at

    grad, hess = site_scores_at(type_models, relative, readings, SITES_AND_ALL[:-1])
    return torch.cat([grad, grad.sum(0, keepdim=True)]), torch.cat([hess, hess.sum(0, keepdim=True)])


def episode_rate(grad, hess) -> dict:
    """The sandwich rate from the whole attempts' scores ``(n, p)`` and Hessians ``(n, p, p)``."""
    from probgrasp.gp.tempering import sandwich_temperature

    H, J = -hess.mean(0).diagonal(), (grad * grad).mean(0)
    report = sandwich_temperature(grad, hess)
    return {"temperature": report["temperature"], "unclamped": report["unclamped"], "j_over_h": (J / H).tolist(), "grasps": len(grad)}


def attempt_log_probs(models, approach: str, relative, readings):
    """``(n,)``: the untempered ``log p(z, d, s | r)`` of each attempt at its true relative pose
    ``relative (n, 3)`` (the held-out density where the planner grasps)."""
    from probgrasp import model as gm
    from probgrasp import sensing

    return sensing.log_prob(gm.predict_for_likelihood(models, relative, approach, gm.LIKELIHOOD_HEADS), readings)


def j_over_h_by_distance(relative, grad, hess, min_grasps: int, log_probs=None) -> list[dict]:
    """Per bin of ``|r_xy|`` of the attempts at ``relative (n, 3)``: per-axis ``J / H`` of each
    site and of the whole attempt (``attempt_scores``' ``grad (4, n, p)``, ``hess (4, n, p, p)``;
    ``None`` where ``H <= 0``), the bin's count and, given ``log_probs (n,)``, its NLPD."""
    distance = relative[:, :2].norm(dim=1)
    rows = []
    for lo, hi in zip(DISTANCE_EDGES_M[:-1], DISTANCE_EDGES_M[1:]):
        inside = (distance >= lo) & (distance < hi)
        if int(inside.sum()) < min_grasps:
            continue
        J = (grad[:, inside] ** 2).mean(1)
        H = -hess[:, inside].mean(1).diagonal(dim1=-2, dim2=-1)
        rows.append({"from_m": lo, "to_m": None if hi == float("inf") else hi, "grasps": int(inside.sum()),
                     "j_over_h": {site: [j / h if h > 0 else None for j, h in zip(J[k].tolist(), H[k].tolist())]
                                  for k, site in enumerate(SITES_AND_ALL)}})
        if log_probs is not None:
            rows[-1]["nlpd"] = float(-log_probs[inside].mean())
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, required=True, help="an experiments.calibration JSON")
    parser.add_argument("--skip", type=nonnegative_int, default=0, help="leave out each object's first N runs")
    parser.add_argument("--min-grasps", type=positive_int, default=20)
    parser.add_argument("--models-dir", type=Path, default=None, metavar="DIR",
                        help="score with the models at DIR/<object>/models.pt (default: the shipped ones)")
    parser.add_argument("--out", type=output_dir, default=Path("logs/rate_from_episodes"))
    args = parser.parse_args(argv)
    if not args.runs.is_file():
        parser.error(f"--runs: {args.runs} is not a file (run experiments.calibration first)")
    from experiments.calibration import checkpoints_for
    from probgrasp.gp.checkpoint import load_models

    runs = json.loads(args.runs.read_text())["runs"]
    paths = checkpoints_for(parser, runs, args.models_dir)
    rows = []
    for obj, path in paths.items():
        mine = [r for r in runs if r["object"] == obj][args.skip:]
        models = load_models(path, expected_object=obj)
        for approach, type_models in models.types.items():
            relative, readings = attempts_of(mine, approach)
            shipped = float(type_models.params.temperature) if type_models.params.temperature is not None else 1.0
            row = {"object": obj, "approach": approach, "runs": len(mine), "grasps": len(relative), "shipped": shipped}
            if len(relative) >= args.min_grasps:
                grad, hess = attempt_scores(type_models, relative, readings)
                log_probs = attempt_log_probs(models, approach, relative, readings)
                row.update(episode_rate(grad[-1], hess[-1]))
                row["nlpd"] = float(-log_probs.mean())
                row["by_distance"] = j_over_h_by_distance(relative, grad, hess, args.min_grasps, log_probs)
                print(f"{obj} {approach}: w {row['unclamped']:.3f} over {len(relative)} attempts (shipped {shipped:.3f}); NLPD "
                      f"{row['nlpd']:.2f}; J/H " + " ".join(f"{v:.2f}" for v in row["j_over_h"]))
                for b in row["by_distance"]:
                    span = f"{b['from_m'] * 100:.1f}-{b['to_m'] * 100:.1f}" if b["to_m"] is not None else f">= {b['from_m'] * 100:.1f}"
                    print(f"    |r| {span} cm, {b['grasps']} attempts: J/H "
                          + "; ".join(f"{site} " + "/".join("-" if v is None else f"{v:.2f}" for v in values) for site, values in b["j_over_h"].items()))
            else:
                print(f"{obj} {approach}: {len(relative)} attempts, fewer than {args.min_grasps}: no estimate (shipped {shipped:.3f})")
            rows.append(row)
    report = {"runs": str(args.runs), "models_dir": None if args.models_dir is None else str(args.models_dir), "skip": args.skip,
              "min_grasps": args.min_grasps, "rows": rows}
    print(f"wrote {write_json(args.out / 'rate_from_episodes.json', report)}")
    return report


if __name__ == "__main__":
    main()
