"""Simulate training grasps for one object and fit its learned models (``probgrasp.gp.training``).

    python -m experiments.train_models --object box [--grasps 2400] [--workers 2] [--seed 0]

Writes ``models/<object>/`` of this checkout (the shipped models; ``--out`` elsewhere):
``data_<type>.npz``, ``models.pt`` and ``models.json``. ``--reuse-data`` refits on the stored data
without simulating again; ``--refit-constants`` re-estimates only the readings' residual coupling
and the likelihood's learning rate (a minute); ``--pose-offset`` also fits a pose error shared by an
attempt's readings, its scale and knee chosen by the rule ``1se`` (default) or ``best`` (``probgrasp.gp.pose_offset``; the shipped models have none: README);
``--far-knee METRES`` estimates a second learning rate for the touches whose likelihood peaks that
far from the hand's centre or farther (``SensorParams.temperature_far``; the shipped cylinder's), with
``--far-by-outcome`` one per outcome of the shake test. ``--unclamp-near TYPES`` lets the
near touches' rate of those grasp types exceed 1 where the sandwich says the likelihood is
flatter than its scores' spread (the shipped cylinder's side grasps); ``--bridged`` records that
the rates were calibrated for bridged beliefs, which the belief then takes by default
(``BeliefConfig.bridging``; the shipped cylinder's). ``probgrasp train`` does the same for user
models and objects.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from probgrasp.cli import positive_float
from probgrasp.gp.models import TrainConfig
from probgrasp.gp.training import (GRASP_TYPES, HELD_OUT_FRACTION, evaluate, library_versions, refit_constants, simulate_dataset, split,
                                   train_object, unclamp_flags)
from probgrasp.gp.pose_offset import RULES
from probgrasp.paths import shipped_models_dir

__all__ = ["GRASP_TYPES", "HELD_OUT_FRACTION", "evaluate", "library_versions", "main", "simulate_dataset", "split"]


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", required=True)
    parser.add_argument("--grasps", type=int, default=2400, help="simulated grasps per grasp type")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--types", default=",".join(GRASP_TYPES))
    parser.add_argument("--num-inducing", type=int, default=TrainConfig.num_inducing)
    parser.add_argument("--iterations", type=int, default=TrainConfig.iterations)
    parser.add_argument("--out", type=Path, default=None, help="checkpoint path (default models/<object>/models.pt)")
    parser.add_argument("--reuse-data", action="store_true", help="fit on the stored data_<type>.npz instead of simulating")
    parser.add_argument("--refit-constants", action="store_true", help="re-estimate only the readings' residual coupling and the likelihood's learning rate")
    parser.add_argument("--pose-offset", nargs="?", const="1se", default=None, choices=RULES,
                        help="fit a pose offset shared by an attempt's readings, its scale and knee chosen by this rule "
                             "(probgrasp.gp.pose_offset; default 1se; off in the shipped models)")
    parser.add_argument("--far-knee", type=positive_float, default=None, metavar="METRES",
                        help="a second learning rate for the touches whose likelihood peaks this far from the centre or farther "
                             "(SensorParams.temperature_far; the cylinder's: 0.02)")
    parser.add_argument("--far-by-outcome", action="store_true",
                        help="with --far-knee, one far rate per outcome of the shake test (failed, held; not shipped: README step 19)")
    parser.add_argument("--unclamp-near", type=_type_list, default=(), metavar="TYPES",
                        help="grasp types (comma-separated) whose near rate may exceed 1 (the sandwich's; the cylinder's: side)")
    parser.add_argument("--bridged", action="store_true",
                        help="record that the rates were calibrated for bridged beliefs (BeliefConfig.bridging; the cylinder's)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.far_by_outcome and args.far_knee is None:
        parser.error("--far-by-outcome needs --far-knee")
    if unknown := [t for t in args.unclamp_near if t not in args.types.split(",")]:
        parser.error(f"--unclamp-near: {','.join(unknown)} not among the grasp types {args.types}")
    out = args.out or shipped_models_dir() / args.object / "models.pt"
    if args.refit_constants:
        return refit_constants(out, progress=not args.quiet, pose_offset=args.pose_offset, far_knee=args.far_knee, far_by_outcome=args.far_by_outcome,
                               unclamp_near=args.unclamp_near, bridged=args.bridged)
    data = "--reuse-data" if args.reuse_data else f"--grasps {args.grasps}"
    command = (f"python -m experiments.train_models --object {args.object} {data} --seed {args.seed}"
               + (f" --out {args.out}" if args.out else "")
               + ("" if args.types == ",".join(GRASP_TYPES) else f" --types {args.types}") + (f" --pose-offset {args.pose_offset}" if args.pose_offset else "")
               + (f" --far-knee {args.far_knee:g}" if args.far_knee is not None else "") + (" --far-by-outcome" if args.far_by_outcome else "")
               + unclamp_flags(args.unclamp_near, args.bridged))
    return train_object(args.object, out, grasps=args.grasps,
                        workers=args.workers, seed=args.seed, types=tuple(args.types.split(",")),
                        config=TrainConfig(num_inducing=args.num_inducing, iterations=args.iterations), reuse_data=args.reuse_data,
                        progress=not args.quiet, command=command, pose_offset=args.pose_offset, far_knee=args.far_knee,
                        far_by_outcome=args.far_by_outcome, unclamp_near=args.unclamp_near, bridged=args.bridged)


def _type_list(text: str) -> tuple[str, ...]:
    types = tuple(t for t in text.split(",") if t)
    if not types:
        raise argparse.ArgumentTypeError("give one or more grasp types, e.g. side or side,top")
    return types


if __name__ == "__main__":
    main()
