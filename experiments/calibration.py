"""Simulation-based calibration of the belief against the simulator.

    python -m experiments.calibration --objects box,cylinder,mug --uncertainty large --poses 200 \\
        --attempts 3 --out logs/calibration [--particles 500] [--grasps 60] [--method stability] [--workers 2]

For each object and uncertainty level, ``--poses`` true poses are drawn from the prior; in each,
the planner chooses ``--attempts`` grasps in turn, the simulator executes them at the true pose
and the belief is updated on what the hand sensed (every attempt is made, a held grasp does not
end the run: this measures the belief, not the episode). After each attempt it records the
posterior CDF at the truth of x, y and theta (theta modulo the object's symmetry, the circle cut
opposite the posterior's circular mean; the cylinder's heading is not reported):

    u = sum_i w_i [v_i < v_true] + 0.5 sum_i w_i [v_i = v_true]

For a calibrated belief ``u`` is uniform: the truth falls inside the central 90% interval
(``0.05 <= u <= 0.95``) in 90% of runs and inside the 50% one in 50%. Writes ``OUT/calibration.json``
(per object, level, attempt and axis: coverage of both intervals with 95% Wilson intervals, the
PIT values, a 10-bin histogram; how many x and y rows meet the target and what a calibrated
belief would give at these sizes, ``band_summary``; the same given what each attempt sensed,
``by_outcome``, and read along each attempt's grasp axes, ``hand_frame``; and every run's attempts
with their grasps and readings, to recompute a posterior from them), ``OUT/calibration.md`` and
``OUT/rank_histograms.png``.

``--merge A/calibration.json B/calibration.json --out OUT`` writes the same outputs from earlier
runs, each object from the last file that has it (after models of one object change, rerun that
object alone and merge it into the others' run). ``--pool A/calibration.json B/calibration.json
--out OUT`` writes them from all the runs of files that differ only in their seed (a replication
on other true poses, counted together: twice the runs, intervals about 0.7 times as wide).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from experiments._args import method_spec, uncertainty_levels
from experiments._jobs import run_jobs
from probgrasp.io import atomic_write, write_json
from probgrasp.runner import derive_seed
from probgrasp.study import wilson

PRESETS = {"tiny": dict(objects="box", uncertainty="large", poses=3, attempts=2, particles=100, grasps=20, workers=1)}
AXES = ("x", "y", "theta")
READING_FIELDS = ("joint_angles", "pads", "approach", "stable")  # a recorded attempt's readings, as Readings orders them
_MODELS: dict = {}


def posterior_cdf(values, weights, truth: float) -> float:
    """Weighted empirical CDF at ``truth`` (ties count half): ``values``, ``weights`` ``(N,)``."""
    below = float(weights[values < truth].sum())
    tied = float(weights[values == truth].sum())
    return below + 0.5 * tied


def pit(belief, truth) -> dict:
    """Posterior CDF at the truth of each axis (theta modulo the object's symmetry)."""
    import torch

    from probgrasp.pose import wrap_symmetric

    poses, weights = belief.poses, belief.weights
    out = {"x": posterior_cdf(poses[:, 0], weights, float(truth[0])), "y": posterior_cdf(poses[:, 1], weights, float(truth[1]))}
    k = belief.symmetry
    if k >= 1:
        centre = belief.mean()[2]
        theta = wrap_symmetric(poses[:, 2] - centre, k)
        out["theta"] = posterior_cdf(theta, weights, float(wrap_symmetric(torch.tensor(float(truth[2])) - centre, k)))
    return out


def hand_pit(belief, truth, psi: float) -> dict:
    """Posterior CDF at the truth of x and y read along the axes of a grasp approaching along
    ``psi`` (the hand frame's x along the approach, y across it; the translation does not change
    a CDF): the axes along which ``SensorParams.stretch`` acts."""
    import math

    c, s = math.cos(psi), math.sin(psi)
    poses, weights = belief.poses, belief.weights
    along, across = c * poses[:, 0] + s * poses[:, 1], -s * poses[:, 0] + c * poses[:, 1]
    tx, ty = float(truth[0]), float(truth[1])
    return {"x": posterior_cdf(along, weights, c * tx + s * ty), "y": posterior_cdf(across, weights, -s * tx + c * ty)}


ABLATIONS = ("approach", "stable", "tie", "rho")


class AblatedModels:
    """The belief's view of the models with parts of the sensor model removed (for measuring
    what each part does to calibration; the planner keeps the full models): ``approach`` and
    ``stable`` make that reading's density the same at every pose (it then carries no
    information), ``tie`` scores fingers 1 and 2 independently, ``rho`` drops the residual
    coupling of the continuous readings (``SensorParams.chain``: the distal on the proximal,
    the fingers on the approach and on each other)."""

    def __init__(self, models, drop: tuple[str, ...]):
        self.models, self.drop = models, drop
        self.object_name, self.grasp_types, self.symmetry = models.object_name, models.grasp_types, models.symmetry
        self.bridged = getattr(models, "bridged", False)

    def predict(self, r, grasp_type, heads=None):
        return self._ablate(self.models.predict(r, grasp_type) if heads is None else self.models.predict(r, grasp_type, heads=heads))

    def predict_shifted(self, r, grasp_type, heads=None):
        from probgrasp.gp.prediction import OffsetPrediction

        pred = self.models.predict_shifted(r, grasp_type) if heads is None else self.models.predict_shifted(r, grasp_type, heads=heads)
        return OffsetPrediction(self._ablate(pred.pred), pred.log_weights) if isinstance(pred, OffsetPrediction) else self._ablate(pred)

    def _ablate(self, pred):
        import dataclasses

        import torch

        params = pred.params
        if "tie" in self.drop:
            params = dataclasses.replace(params, tied=False)
        if "rho" in self.drop:  # no residual coupling at all (the chain, and rho and beta it replaces)
            params = dataclasses.replace(params, chain=None, chain_corr=None, joint_rho=torch.zeros_like(params.joint_rho),
                                         approach_beta=torch.zeros_like(params.approach_beta))
        pred.params = params
        if "approach" in self.drop and pred.approach_mean is not None:
            pred.approach_free_prob = torch.full_like(pred.approach_free_prob, 0.5)
            pred.approach_mean = torch.full_like(pred.approach_mean, 0.1)
            pred.approach_scale = torch.full_like(pred.approach_scale, 1.0)
        if "stable" in self.drop and pred.stable_prob is not None:
            pred.stable_prob = torch.full_like(pred.stable_prob, 0.5)
        return pred


def run_one(job: dict) -> dict:
    """One true pose: ``attempts`` planned grasps at it, the PIT after each update."""
    import torch

    from probgrasp import model as gm
    from probgrasp.belief import ParticleBelief
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.prediction import Readings
    from probgrasp.planning import make_planner
    from probgrasp.pose import Pose2D
    from probgrasp.priors import get_prior
    from probgrasp.sim import GraspWorld

    torch.set_num_threads(1)
    obj = job["object"]
    if obj not in _MODELS:
        _MODELS[obj] = load_models(obj)
    models = _MODELS[obj]
    prior = get_prior(job["uncertainty"])
    drawn = gm.sample_prior(prior, 1, seed=job["pose_seed"])
    truth = [float(drawn[k][0]) for k in AXES]
    sensed = AblatedModels(models, tuple(job["ablate"])) if job["ablate"] else models
    belief = ParticleBelief.from_prior(prior, job["particles"], seed=job["seed"], models=sensed)
    planner = make_planner(job["method"], seed=job["seed"], num_grasps=job["grasps"], num_samples=8)
    rows = []
    with GraspWorld(obj, seed=job["seed"]) as world:
        for t in range(job["attempts"]):
            decision = planner.decide(belief, models, step=t)
            result = world.execute(decision.grasp, Pose2D(*truth))
            info = belief.update(decision.grasp, result)
            readings = Readings.from_result(result)
            rows.append({"attempt": t + 1, "pit": pit(belief, truth), "hand_pit": hand_pit(belief, truth, decision.grasp.psi),
                         "stable": result.stable, "touched": result.touched,
                         "ess": info.ess_before_resampling, "bridges": info.bridges, "recovered": info.recovered, "grasp": decision.grasp.to_dict(),
                         "readings": {name: getattr(readings, name).tolist() for name in READING_FIELDS}})
    return {**job, "truth": truth, "attempts_log": rows}


def recorded_runs(parser, path) -> list[dict]:
    """The runs of the ``experiments.calibration`` JSON at ``path`` (``--runs``), refused through
    ``parser.error`` if it is missing, has no recorded grasps and readings, or was run with
    ``--ablate`` (its beliefs used other models than a recomputation would)."""
    import json

    if not path.is_file():
        parser.error(f"--runs: {path} is not a file (run experiments.calibration first)")
    runs = json.loads(path.read_text())["runs"]
    if not runs or "grasp" not in runs[0]["attempts_log"][0]:
        parser.error(f"--runs: {path} has no recorded grasps and readings (re-run experiments.calibration)")
    if any(r.get("ablate") for r in runs):
        parser.error(f"--runs: {path} was run with --ablate; its beliefs used other models than these recomputations")
    return runs


def checkpoints_for(parser, runs: list[dict], models_dir, objects=None, runs_path=None) -> dict:
    """``{object: checkpoint path}`` for the objects of ``runs`` (in file order; only those in
    ``objects`` if given): the shipped checkpoint, or ``models_dir/<object>/models.pt`` with
    ``--models-dir``; refused through ``parser.error`` where one is missing or no object is left."""
    from probgrasp.gp.checkpoint import checkpoint_path

    chosen = [obj for obj in dict.fromkeys(r["object"] for r in runs) if objects is None or obj in objects]
    if objects is not None and not chosen:
        parser.error(f"--objects: {runs_path} has no runs of {', '.join(objects)}")
    paths = {obj: checkpoint_path(obj) if models_dir is None else models_dir / obj / "models.pt" for obj in chosen}
    for path in paths.values():
        if not path.is_file():
            parser.error(f"--models-dir: no checkpoint at {path}")
    return paths


def recorded_attempt(attempt: dict):
    """``(Grasp, Readings)`` of one entry of a run's ``attempts_log``, as ``run_one`` recorded it."""
    import torch

    from probgrasp.gp.prediction import Readings
    from probgrasp.pose import Grasp

    return Grasp.from_dict(attempt["grasp"]), Readings(*(torch.tensor(attempt["readings"][name], dtype=torch.float64) for name in READING_FIELDS))


def summarise(runs: list[dict], attempts: int) -> list[dict]:
    rows = []
    keys = sorted({(r["object"], r["uncertainty"]) for r in runs})
    for obj, unc in keys:
        chosen = [r for r in runs if r["object"] == obj and r["uncertainty"] == unc]
        for t in range(attempts):
            for axis in AXES:
                u = np.array([r["attempts_log"][t]["pit"][axis] for r in chosen if axis in r["attempts_log"][t]["pit"]])
                if len(u) == 0:
                    continue
                n = len(u)
                in90, in50 = int(((u >= 0.05) & (u <= 0.95)).sum()), int(((u >= 0.25) & (u <= 0.75)).sum())
                rows.append({"object": obj, "uncertainty": unc, "attempt": t + 1, "axis": axis, "n": n,
                             "coverage90": in90 / n, "coverage90_ci": list(wilson(in90, n)),
                             "coverage50": in50 / n, "coverage50_ci": list(wilson(in50, n)),
                             "histogram": np.histogram(u, bins=10, range=(0, 1))[0].tolist(), "pit": u.tolist()})
    return rows


OUTCOMES = ("held", "touched", "missed")  # what an attempt sensed: the shake test held; it failed after a touch; nothing touched


def outcome(attempt: dict) -> str:
    """The ``OUTCOMES`` entry of one recorded attempt."""
    return "held" if attempt["stable"] else ("touched" if attempt["touched"] else "missed")


def by_outcome(runs: list[dict], attempts: int, field: str = "pit") -> list[dict]:
    """Coverage after each attempt given what that attempt sensed (``outcome``), per object,
    level and axis: a calibrated belief is calibrated given anything the hand observed, so each
    of these rows should hold the truth at the nominal rate too, and where the overall rows
    miss, these say after which kind of attempt. Each row also has the share of runs whose truth
    lies below the belief's median (``below_median``, with its 95% Wilson interval; 0.5 when
    calibrated). ``field``: the attempts' PITs to read (``"hand_pit"``: ``hand_frame``)."""
    rows = []
    for obj, unc in sorted({(r["object"], r["uncertainty"]) for r in runs}):
        chosen = [r for r in runs if r["object"] == obj and r["uncertainty"] == unc and field in r["attempts_log"][0]]
        for t in range(attempts):
            for kind in OUTCOMES:
                pits = [r["attempts_log"][t][field] for r in chosen if outcome(r["attempts_log"][t]) == kind]
                for axis in AXES:
                    u = np.array([p[axis] for p in pits if axis in p])
                    if len(u) == 0:
                        continue
                    n = len(u)
                    in90, in50, below = int(((u >= 0.05) & (u <= 0.95)).sum()), int(((u >= 0.25) & (u <= 0.75)).sum()), int((u < 0.5).sum())
                    rows.append({"object": obj, "uncertainty": unc, "attempt": t + 1, "outcome": kind, "axis": axis, "n": n,
                                 "coverage90": in90 / n, "coverage90_ci": list(wilson(in90, n)),
                                 "coverage50": in50 / n, "coverage50_ci": list(wilson(in50, n)),
                                 "below_median": below / n, "below_median_ci": list(wilson(below, n))})
    return rows


def hand_frame(runs: list[dict], attempts: int) -> list[dict]:
    """``by_outcome`` of the belief after each attempt read along that attempt's grasp's axes
    (``hand_pit``: x along the approach, y across it), for the runs that record it. A likelihood
    whose peak sits off the truth along a hand axis, the same way on every grasp, shows there as
    a ``below_median`` far from 0.5, which the world axes (every grasp at its own heading) spread
    into a belief that only looks too narrow."""
    return by_outcome(runs, attempts, "hand_pit")


def hand_frame_markdown(rows: list[dict]) -> str:
    """``hand_frame``'s rows, one line per object, level, attempt and outcome."""
    lines = ["| object | uncertainty | attempt | outcome | n | hand x: 90% / 50% | hand x: below median (95% CI) | hand y: 90% / 50% | hand y: below median (95% CI) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key in dict.fromkeys((r["object"], r["uncertainty"], r["attempt"], r["outcome"]) for r in rows):
        cells = {r["axis"]: r for r in rows if (r["object"], r["uncertainty"], r["attempt"], r["outcome"]) == key}
        lines.append(f"| {' | '.join(map(str, key))} | {cells['x']['n']} | "
                     + " | ".join(f"{c['coverage90']:.2f} / {c['coverage50']:.2f} | {c['below_median']:.2f} ({c['below_median_ci'][0]:.2f}-{c['below_median_ci'][1]:.2f})"
                                  for c in (cells["x"], cells["y"])) + " |")
    return "\n".join(lines) + "\n"


def outcome_markdown(rows: list[dict]) -> str:
    """``by_outcome``'s rows, one line per object, level, attempt and outcome."""
    axes = [a for a in AXES if any(r["axis"] == a for r in rows)]
    lines = ["| object | uncertainty | attempt | outcome | n | " + " | ".join(f"{a}: 90% / 50%" for a in axes) + " |",
             "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in axes) + " |"]
    keys = list(dict.fromkeys((r["object"], r["uncertainty"], r["attempt"], r["outcome"]) for r in rows))
    for key in keys:
        cells = {r["axis"]: r for r in rows if (r["object"], r["uncertainty"], r["attempt"], r["outcome"]) == key}
        n = next(iter(cells.values()))["n"]
        lines.append(f"| {' | '.join(map(str, key))} | {n} | "
                     + " | ".join(f"{cells[a]['coverage90']:.2f} / {cells[a]['coverage50']:.2f}" if a in cells else "" for a in axes) + " |")
    return "\n".join(lines) + "\n"


def report_markdown(rows: list[dict], outcome_rows: list[dict], hand_rows: list[dict] = ()) -> str:
    """``calibration.md``: the coverage table and its band counts, then the same given what the
    attempt sensed, then (where the runs record it) the belief along each attempt's grasp axes."""
    text = (markdown(rows) + "\nGiven what the attempt sensed (held: the shake test held; touched: it failed after a touch; "
            "missed: nothing touched), the 90% / 50% intervals:\n\n" + outcome_markdown(outcome_rows))
    if hand_rows:
        text += ("\nAlong the attempt's grasp axes (x along the approach, y across it), given what it sensed; "
                 "below median: the share of runs whose truth lies below the belief's median (0.5 when calibrated):\n\n" + hand_frame_markdown(hand_rows))
    return text


BANDS = {90: (0.85, 0.95), 50: (0.45, 0.55)}  # the target: each x and y row's coverage inside its band


def band_summary(rows: list[dict]) -> dict:
    """Per interval (90%, 50%), over the x and y rows: how many coverages lie in the target band
    (``BANDS``), how many rows' 95% Wilson intervals exclude the nominal level, and what a
    calibrated belief would give at the rows' sizes: the expected number in band and the
    probability that every row is (binomial, rows taken as independent). At 200 runs per row a
    calibrated belief has all 18 of three objects' 50% rows in band with probability 0.07."""
    from scipy.stats import binom

    out = {}
    chosen = [r for r in rows if r["axis"] != "theta"]
    for level, (lo, hi) in BANDS.items():
        p = level / 100
        inside = [binom.cdf(math.floor(hi * r["n"] + 1e-9), r["n"], p) - binom.cdf(math.ceil(lo * r["n"] - 1e-9) - 1, r["n"], p) for r in chosen]
        key = f"coverage{level}"
        out[level] = {"rows": len(chosen), "in_band": sum(lo <= r[key] <= hi for r in chosen),
                      "ci_excludes_nominal": sum(not (r[f"{key}_ci"][0] <= p <= r[f"{key}_ci"][1]) for r in chosen),
                      "calibrated_expected_in_band": float(sum(inside)), "calibrated_all_in_band": float(np.prod(inside)) if inside else 1.0}
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| object | uncertainty | attempt | axis | n | 90% interval holds truth | 95% CI | 50% interval holds truth | 95% CI |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['object']} | {r['uncertainty']} | {r['attempt']} | {r['axis']} | {r['n']} | {r['coverage90']:.3f} | "
                     f"{r['coverage90_ci'][0]:.3f}-{r['coverage90_ci'][1]:.3f} | {r['coverage50']:.3f} | "
                     f"{r['coverage50_ci'][0]:.3f}-{r['coverage50_ci'][1]:.3f} |")
    lines.append("")
    for level, b in band_summary(rows).items():
        lo, hi = BANDS[level]
        lines.append(f"{level}% intervals, x and y: {b['in_band']} of {b['rows']} rows in {lo:.0%}-{hi:.0%}, {b['ci_excludes_nominal']} "
                     f"whose 95% CI excludes {level}%; a calibrated belief at these sizes: {b['calibrated_expected_in_band']:.1f} "
                     f"in band expected, all in band with probability {b['calibrated_all_in_band']:.2f}.")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["object"], r["uncertainty"], r["axis"]) for r in rows})
    attempts = sorted({r["attempt"] for r in rows})
    fig, axes = plt.subplots(len(panels), len(attempts), figsize=(2.6 * len(attempts), 1.9 * len(panels)), squeeze=False)
    for i, (obj, unc, axis) in enumerate(panels):
        for j, t in enumerate(attempts):
            ax = axes[i, j]
            r = next((r for r in rows if (r["object"], r["uncertainty"], r["axis"], r["attempt"]) == (obj, unc, axis, t)), None)
            if r is None:
                ax.axis("off")
                continue
            ax.bar(np.arange(10) / 10 + 0.05, np.array(r["histogram"]) / r["n"], width=0.09, color="tab:blue")
            ax.axhline(0.1, color="k", lw=0.8, ls="--")
            ax.set_ylim(0, max(0.3, max(r["histogram"]) / r["n"] * 1.1))
            ax.set_title(f"{obj} {unc} {axis}, after {t}", fontsize=8)
            ax.tick_params(labelsize=6)
    fig.suptitle("posterior CDF at the truth (uniform when calibrated)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="box,cylinder,mug")
    parser.add_argument("--uncertainty", type=uncertainty_levels, default="large", help="comma-separated prior levels (small, large, very_large)")
    parser.add_argument("--poses", type=int, default=200, help="true poses per object and uncertainty level")
    parser.add_argument("--attempts", type=int, default=3)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--grasps", type=int, default=60, help="planner candidates per decision")
    parser.add_argument("--method", type=method_spec, default="stability", help="a method spec (NAME or NAME@OPTION=VALUE)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ablate", default="", help=f"comma-separated parts of the sensor model the belief ignores ({', '.join(ABLATIONS)})")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None)
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                        help="write OUT from these runs' calibration.json instead of running (each object from the last file that has it)")
    parser.add_argument("--pool", type=Path, nargs="+", default=None, metavar="JSON",
                        help="write OUT from all the runs of these calibration.json, which must differ in their seed alone")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.merge is not None and args.pool is not None:
        parser.error("--merge and --pool exclude each other")
    if args.merge is not None:
        return merge_reports(parser, args.merge, args.out, args.quiet)
    if args.pool is not None:
        return pool_reports(parser, args.pool, args.out, args.quiet)
    if args.preset:
        for key, value in PRESETS[args.preset].items():
            setattr(args, key, value)
    for name in ("poses", "attempts", "particles", "grasps", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    ablate = [a for a in args.ablate.split(",") if a]
    if any(a not in ABLATIONS for a in ablate):
        parser.error(f"--ablate takes {', '.join(ABLATIONS)}; got {args.ablate!r}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is a file, not a directory")


    jobs = [{"object": obj, "uncertainty": unc, "trial": i, "pose_seed": derive_seed(args.seed, "calibration", obj, unc, i),
             "seed": derive_seed(args.seed, "calibration-run", obj, unc, i), "attempts": args.attempts, "particles": args.particles,
             "grasps": args.grasps, "method": args.method, "ablate": ablate}
            for obj in args.objects.split(",") for unc in args.uncertainty.split(",") for i in range(args.poses)]
    started = time.perf_counter()
    runs = run_jobs(run_one, jobs, args.workers, "calibration", "pose", args.quiet)  # in job order
    from probgrasp.gp.training import library_versions

    config = {**{k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "versions": library_versions()}
    return write_report(args.out, config, runs, args.attempts, started, args.quiet)


MERGE_KEYS = ("uncertainty", "poses", "attempts", "particles", "grasps", "method", "seed", "ablate")  # equal in runs that merge


def read_reports(parser: argparse.ArgumentParser, option: str, paths: list[Path], keys: tuple[str, ...]) -> list[tuple[Path, dict]]:
    """``(path, report)`` of each ``calibration.json``, refused through ``parser.error`` where one
    is missing or the files differ in one of ``keys``."""
    import json

    from probgrasp.io import check_mergeable

    reports = []
    for path in paths:
        if not path.is_file():
            parser.error(f"{option}: no such file {path}")
        reports.append((path, json.loads(path.read_text())))
    try:
        check_mergeable([(str(path), report["config"]) for path, report in reports], keys)
    except ValueError as e:
        parser.error(f"{option}: {e}")
    return reports


def merge_reports(parser: argparse.ArgumentParser, paths: list[Path], out: Path, quiet: bool) -> dict:
    """One report from several runs' ``calibration.json``: each object's runs from the last file
    that has that object. The runs' seeds derive from the object, not from the object list, so an
    object's runs are the same whichever objects were run beside it; a merge is refused unless the
    files agree on ``MERGE_KEYS``."""
    from probgrasp.io import last_per_object

    reports = read_reports(parser, "--merge", paths, MERGE_KEYS)
    first = reports[0][1]["config"]
    taken = last_per_object([(str(path), report["runs"]) for path, report in reports])
    runs = [r for _, mine in taken.values() for r in mine]
    config = {**{k: first.get(k) for k in MERGE_KEYS}, "objects": ",".join(taken), "out": str(out),
              "merged_from": {obj: path for obj, (path, _) in taken.items()}}
    return write_report(out, config, runs, first["attempts"], None, quiet)


POOL_KEYS = tuple(k for k in MERGE_KEYS if k not in ("seed", "poses"))  # equal in runs that pool


def pool_reports(parser: argparse.ArgumentParser, paths: list[Path], out: Path, quiet: bool) -> dict:
    """One report from all the runs of several ``calibration.json`` of the same objects that
    differ in their seed (their true poses and the runs' seeds derive from it, so no run is in two
    files), refused unless they agree on ``POOL_KEYS`` and their seeds differ. Its config lists the
    seeds and the files, and ``poses`` counts the runs per object."""
    reports = read_reports(parser, "--pool", paths, POOL_KEYS)
    seeds = [report["config"]["seed"] for _, report in reports]
    if len(set(seeds)) < len(seeds):
        parser.error(f"--pool: files share a seed ({seeds}); their runs would be counted twice")
    objects = [list(dict.fromkeys(r["object"] for r in report["runs"])) for _, report in reports]
    if any(sorted(o) != sorted(objects[0]) for o in objects):
        parser.error(f"--pool: the files hold different objects ({objects})")
    runs = [r for obj in objects[0] for _, report in reports for r in report["runs"] if r["object"] == obj]
    first = reports[0][1]["config"]
    config = {**{k: first.get(k) for k in POOL_KEYS}, "objects": ",".join(objects[0]), "out": str(out), "seed": seeds,
              "poses": sum(report["config"]["poses"] for _, report in reports), "pooled_from": [str(path) for path, _ in reports]}
    return write_report(out, config, runs, first["attempts"], None, quiet)


def write_report(out: Path, config: dict, runs: list[dict], attempts: int, started: float | None, quiet: bool) -> dict:
    """Summarise ``runs`` (each with its ``attempts_log`` of PITs) and write ``OUT/calibration.json``,
    ``calibration.md`` and ``rank_histograms.png``; returns the report (``elapsed_s`` from
    ``started``, a ``time.perf_counter()``; None for runs merged from earlier reports)."""
    rows, outcomes, hand_rows = summarise(runs, attempts), by_outcome(runs, attempts), hand_frame(runs, attempts)
    report = {"config": config, "rows": rows, "bands": band_summary(rows), "by_outcome": outcomes, "hand_frame": hand_rows, "runs": runs,
              "elapsed_s": None if started is None else time.perf_counter() - started}
    write_json(out / "calibration.json", report, indent=1)
    text = report_markdown(rows, outcomes, hand_rows)
    atomic_write(out / "calibration.md", text)
    plot(rows, out / "rank_histograms.png")
    if not quiet:
        print(text)
        print(f"wrote {out / 'calibration.json'}" + ("" if started is None else f" in {report['elapsed_s']:.0f} s"))
    return report


if __name__ == "__main__":
    main()
