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
from probgrasp.io import check_output_dir, write_json
from probgrasp.paths import ENV_VAR, user_models_dir
from probgrasp.runner import Trial, apply_preset, check_sweep_world, derive_seed, in_world, run_trials, sweep_output, unfinished
from probgrasp.sim.installed import DEFAULT_WORLD
from probgrasp.study_stats import BASELINE, cell_episodes, cells, comparisons, decide, information, study_cells, summarise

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


def names(text: str) -> list[str]:
    """A comma-separated option's entries, stripped."""
    return [item.strip() for item in text.split(",")]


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
