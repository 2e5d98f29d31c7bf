"""Simulation-based calibration of the belief against the simulator.

    python -m experiments.calibration --objects box,cylinder,mug --uncertainty large,very_large \\
        --methods stability,informative --poses 400 --attempts 3 --seed S --out DIR [--particles 500] [--grasps 60] \\
        [--world pybullet|mujoco|replay:DIR] [--save-attempts DIR]

For each object, uncertainty level and method, ``--poses`` true poses are drawn from the prior
(the same poses for every method); in each, the planner chooses ``--attempts`` grasps in turn,
the simulator executes them at the true pose and the belief is updated on what the hand sensed
(every attempt is made: this measures the belief, not the episode). After each attempt the
belief's CDF at the truth is recorded for x, y and theta (theta modulo the object's symmetry;
the cylinder's heading is not reported; ``probgrasp.inference.summaries.posterior_cdf``). A calibrated
belief holds the truth inside its central 90% interval in 90% of runs and inside its 50% one in
50% (``probgrasp.coverage``).

``--world`` says where the grasps are made (``pybullet``, the default, or ``mujoco``); a run with
``--save-attempts DIR`` writes each trial's attempts to ``DIR/OBJECT_UNCERTAINTY_METHOD_POSE.jsonl``
(``probgrasp.runner.Trial.attempts_file``), and ``--world replay:DIR`` with the same settings
replays them: the same episodes, from the recorded readings.

Writes ``OUT/calibration.json`` (the coverage rows with 95% Wilson intervals and rank
histograms, the band counts, the x and y coverage split by the approach of the attempt just made
(``by_approach``), the config and library versions, and every episode with its
grasps, readings and PITs), ``OUT/calibration.md`` and ``OUT/rank_histograms.png``. Seeds have
jobs: a report seed is run once, after every choice, and reported as it comes out.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from experiments._args import existing_dir, method_spec, output_dir, seed, uncertainty_levels
from probgrasp.coverage import band_summary, coverage_by_approach, coverage_rows, markdown, plot
from probgrasp.io import atomic_write, write_json
from probgrasp.runner import Trial, apply_preset, check_sweep_world, derive_seed, in_world, run_trials, sweep_output, unfinished
from probgrasp.sim.installed import DEFAULT_WORLD

PRESETS = {"tiny": dict(objects="box", uncertainty="large", methods="stability", poses=2, attempts=2, particles=100, grasps=20, workers=1)}


def trials(args) -> list[Trial]:
    """One trial per object, level, method and pose; the true pose's seed leaves the method out,
    so every method meets the same poses. Each is made in ``--world`` (a replay's directory: each
    trial's own file, ``probgrasp.runner.in_world``)."""
    return in_world([Trial(object=obj, uncertainty=level, method=method, trial=i, seed=derive_seed(args.seed, "calibration-run", obj, level, method, i),
                  pose_seed=derive_seed(args.seed, "calibration", obj, level, i), attempts=args.attempts, num_particles=args.particles,
                  num_grasps=args.grasps, num_samples=args.readings, stop_on_success=False, calibration=True,
                  models_dir=None if args.models_dir is None else str(args.models_dir))
            for obj in args.objects.split(",") for level in args.uncertainty.split(",") for method in args.methods.split(",")
            for i in range(args.poses)], args.world, args.save_attempts)


def write_report(out: Path, config: dict, episodes: list[dict], elapsed_s: float, quiet: bool) -> dict:
    rows = coverage_rows(episodes)
    report = {"config": config, "rows": rows, "bands": band_summary(rows), "by_approach": coverage_by_approach(episodes),
              "elapsed_s": elapsed_s, "episodes": episodes}
    write_json(out / "calibration.json", report, indent=1)
    text = markdown(rows)
    atomic_write(out / "calibration.md", text)
    plot(rows, out / "rank_histograms.png")
    if not quiet:
        print(text)
        print(f"wrote {out / 'calibration.json'} in {elapsed_s:.0f} s")
    return report


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="box,cylinder,mug")
    parser.add_argument("--uncertainty", type=uncertainty_levels, default="large", help="comma-separated prior levels (small, large, very_large)")
    parser.add_argument("--methods", default="stability", help="comma-separated method specs (NAME or NAME@OPTION=VALUE)")
    parser.add_argument("--poses", type=int, default=200, help="true poses per object and uncertainty level")
    parser.add_argument("--attempts", type=int, default=3)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--grasps", type=int, default=60, help="planner candidates per decision")
    parser.add_argument("--readings", type=int, default=8, help="simulated readings per candidate (informative planners)")
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--models-dir", type=existing_dir, default=None, help="read the objects' models from here first")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--world", default=DEFAULT_WORLD, metavar="SPEC",
                        help="where the grasps are made: pybullet, mujoco (pip install probgrasp[mujoco]) or replay:DIR, a directory "
                             "of attempts files, one per trial, as --save-attempts DIR writes them (default: pybullet where "
                             "installed, else mujoco)")
    parser.add_argument("--save-attempts", type=output_dir, default=None, metavar="DIR",
                        help="write every trial's attempts to DIR/OBJECT_UNCERTAINTY_METHOD_POSE.jsonl, for --world replay:DIR")
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None)
    parser.add_argument("--resume", action="store_true", help="continue the unfinished run in --out from its journal")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    apply_preset(args, PRESETS, parser.parse_args(["--out", str(args.out)]))
    for name in ("poses", "attempts", "particles", "grasps", "readings", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    for spec in args.methods.split(","):
        try:
            method_spec(spec)
        except argparse.ArgumentTypeError as e:
            parser.error(f"argument --methods: {e}")
    from probgrasp.sim.objects import get_object

    for name in args.objects.split(","):
        try:
            get_object(name, models_dir=args.models_dir)
        except ValueError as e:
            parser.error(f"argument --objects: {e}")
    try:
        check_sweep_world(args.world, trials(args))  # a replay: every trial's attempts file is there
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as e:
        parser.error(f"argument --world: {e}")
    if unfinished(args.out) and not args.resume:
        parser.error(f"argument --out: {args.out} holds the journal of an unfinished run: add --resume to continue it")
    from probgrasp.gp.training import library_versions

    started = time.perf_counter()
    with sweep_output(args.out, args.resume, args.save_attempts) as journal:
        episodes = run_trials(trials(args), workers=args.workers, progress=not args.quiet, journal=journal)
        config = {**{k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "resume"},
                  "versions": library_versions()}
        return write_report(args.out, config, episodes, time.perf_counter() - started, args.quiet)


if __name__ == "__main__":
    main()
