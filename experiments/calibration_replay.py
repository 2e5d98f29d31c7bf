"""A calibration run's grasps and readings, replayed through the belief of other models.

    python -m experiments.calibration_replay --runs logs/calibration/calibration.json \\
        --out logs/calibration_replay [--models-dir DIR] [--bridging | --no-bridging] [--skip 200] [--poses 600] [--objects box,mug] [--workers 2]

Every run of an ``experiments.calibration`` JSON recorded each attempt's grasp and what the hand
sensed at the true pose. This rebuilds each run's belief (the same prior, particle count and
seed) with the learned models of ``--models-dir`` (which must hold ``<object>/models.pt`` for
every object replayed) or, without it, those ``load_models`` finds by name, updates
it on the recorded attempts in turn and records its posterior CDF at the truth after each, as
``experiments.calibration`` does. With the models the run used it reproduces the run's PITs
exactly (tested); with other models (or ``--bridging``: the belief takes each update in
likelihood powers, ``BeliefConfig.bridging``; ``--no-bridging``: it does not; neither: as the models
were calibrated, ``LearnedGraspModels.bridged``) it measures them against the simulator on the
same grasps, without planning or simulating.

Why that is a calibration test: the run's planner chose each grasp from the earlier readings,
never from the truth, and a design chosen from past data leaves the likelihood principle intact:
a correct model's posterior is calibrated given any such sequence of grasps. What a replay does
not show is which grasps the other models' own planner would have chosen (another mix of grasp
distances), so a variant that passes here is then run through ``experiments.calibration``.

Writes ``OUT/calibration.json`` (the format of ``experiments.calibration``: rows, bands, runs;
each replayed attempt keeps the run's own PIT as ``recorded_pit``), ``OUT/calibration.md`` and
``OUT/rank_histograms.png``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

from experiments._args import choice_list, nonnegative_int, output_dir, positive_int
from experiments._jobs import run_jobs
from experiments.calibration import hand_pit, pit, recorded_attempt, write_report

_MODELS: dict = {}


def replay_one(job: dict) -> dict:
    """One recorded run (``job["run"]``), its attempts replayed through a fresh belief built
    with the checkpoint ``job["checkpoints"][object]`` (a path; None: ``load_models`` by name),
    bridging its updates as ``job["bridging"]`` says (``BeliefConfig.bridging``)."""
    import torch

    from probgrasp.gp.checkpoint import load_models

    torch.set_num_threads(1)
    run = job["run"]
    key = job["checkpoints"].get(run["object"]) or run["object"]
    if key not in _MODELS:
        _MODELS[key] = load_models(key, expected_object=run["object"])
    return replay_run(run, _MODELS[key], job["bridging"])


def replay_run(run: dict, models, bridging: bool | None = None) -> dict:
    """``run`` with its attempts replayed through a fresh belief with ``models`` (the run's prior,
    particle count and seed): each attempt's ``pit`` is the new belief's, ``recorded_pit`` the
    run's, ``hand_pit`` the new belief's x and y along that attempt's grasp's axes
    (``calibration.hand_pit``); ``bridging``: ``BeliefConfig.bridging`` (None: as ``models`` ask)."""
    from probgrasp.belief import BeliefConfig, ParticleBelief
    from probgrasp.priors import get_prior

    belief = ParticleBelief.from_prior(get_prior(run["uncertainty"]), run["particles"], seed=run["seed"], models=models,
                                       config=BeliefConfig(bridging=bridging))
    log = []
    for attempt in run["attempts_log"]:
        info = belief.update(*recorded_attempt(attempt))
        log.append({**attempt, "pit": pit(belief, run["truth"]), "hand_pit": hand_pit(belief, run["truth"], attempt["grasp"]["psi"]),
                    "ess": info.ess_before_resampling, "recovered": info.recovered, "bridges": info.bridges, "recorded_pit": attempt["pit"]})
    return {**run, "attempts_log": log}


def select_runs(runs: list[dict], objects: list[str] | None, skip: int, poses: int | None) -> list[dict]:
    """Per object (in the file's order), its runs ``skip`` to ``skip + poses``."""
    chosen = []
    for obj in dict.fromkeys(r["object"] for r in runs):
        if objects is None or obj in objects:
            mine = [r for r in runs if r["object"] == obj]
            chosen += mine[skip:None if poses is None else skip + poses]
    return chosen


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--models-dir", type=Path, default=None, help="read the objects' models here first (default: the shipped ones)")
    parser.add_argument("--bridging", action=argparse.BooleanOptionalAction, default=None,
                        help="take each update in likelihood powers, or not (BeliefConfig.bridging; default: as the models were calibrated)")
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--skip", type=nonnegative_int, default=0, help="leave out each object's first SKIP runs")
    parser.add_argument("--poses", type=positive_int, default=None, help="replay at most this many runs per object (default: all)")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if not args.runs.is_file():
        parser.error(f"--runs: {args.runs} is not a file (run experiments.calibration first)")
    recorded = json.loads(args.runs.read_text())
    runs = select_runs(recorded["runs"], args.objects, args.skip, args.poses)
    if not runs:
        parser.error(f"--runs: no runs of {args.runs} are left after --objects, --skip and --poses")
    if "grasp" not in runs[0]["attempts_log"][0]:
        parser.error(f"--runs: {args.runs} has no recorded grasps and readings (re-run experiments.calibration)")
    if any(r.get("ablate") for r in runs):
        parser.error(f"--runs: {args.runs} was run with --ablate; replay it with the full models by re-running it without")
    objects = list(dict.fromkeys(r["object"] for r in runs))
    checkpoints = {}
    if args.models_dir is not None:  # no silent fallback to other models for an object it lacks
        missing = [obj for obj in objects if not (args.models_dir / obj / "models.pt").is_file()]
        if missing:
            parser.error(f"--models-dir {args.models_dir} has no {', '.join(f'{obj}/models.pt' for obj in missing)}")
        checkpoints = {obj: str((args.models_dir / obj / "models.pt").resolve()) for obj in objects}
    started = time.perf_counter()
    jobs = [{"run": r, "checkpoints": checkpoints, "bridging": args.bridging} for r in runs]
    replayed = run_jobs(replay_one, jobs, args.workers, "replay", "run", args.quiet)
    digests = {obj: hashlib.sha256(Path(path).read_bytes()).hexdigest() for obj, path in checkpoints.items()}
    config = {"runs": str(args.runs), "checkpoints": checkpoints, "checkpoint_sha256": digests, "bridging": args.bridging,
              "objects": args.objects, "skip": args.skip, "poses": args.poses, "workers": args.workers,
              "recorded_config": recorded.get("config")}
    return write_report(args.out, config, replayed, max(len(r["attempts_log"]) for r in replayed), started, args.quiet)

if __name__ == "__main__":
    main()
