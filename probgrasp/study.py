"""The paper's study: success by attempt for every planner, object and uncertainty level.

    probgrasp study --objects box,cylinder,mug --uncertainty small,large \\
        --methods informative,stability,mean_pose,no_update,random,hybrid --trials 10 --attempts 4 \\
        --seed 0 --out logs/study [--workers 2] [--backend local|ray] [--address ADDR] [--preset tiny] \\
        [--models-dir DIR]

(``python -m experiments.sequential_grasping`` takes the same options.)

Every (object, uncertainty, trial) has one true pose drawn from the prior, shared by all
methods. Writes ``OUT/results.json`` (the config and a ``rows`` list, one row per (object,
uncertainty, method): ``success_by_attempt`` (cumulative fraction of episodes that succeeded by
attempt k), ``success_ci`` (95% Wilson intervals), ``entropy_by_attempt`` and
``pose_error_by_attempt`` (means over episodes, an episode that ended early keeps its last
value; the entropy is the particles' k-NN differential entropy, because the paper's discrete
entropy of the weights is log N again after every resampling), ``explore_fraction``), ``OUT/episodes.json`` (every episode), ``OUT/results.md``,
``OUT/success.png``, ``OUT/entropy.png`` and recordings of the first ``--record-trials`` trials
under ``OUT/recordings/``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from probgrasp.io import write_json
from probgrasp.paths import ENV_VAR, user_models_dir
from probgrasp.runner import Trial, derive_seed, run_trials

PRESETS = {
    "tiny": dict(objects="box", uncertainty="large", methods="informative,no_update", trials=2, attempts=2, particles=150,
                 grasps=40, samples=4, record_trials=1),
}


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def by_attempt(episodes: list[dict], attempts: int, value) -> list[float]:
    """Mean over episodes of ``value(attempt_record)`` after each attempt; an episode that ended
    early keeps its last value."""
    table = np.empty((len(episodes), attempts))
    for i, ep in enumerate(episodes):
        values = [value(a) for a in ep["attempts"]]
        table[i] = values + [values[-1]] * (attempts - len(values))
    return table.mean(0).tolist()


def summarise(episodes: list[dict], attempts: int) -> dict:
    n = len(episodes)
    first_success = [next((k for k, a in enumerate(ep["attempts"]) if a["stable"]), None) for ep in episodes]
    counts = [sum(1 for f in first_success if f is not None and f <= k) for k in range(attempts)]
    modes = [a["mode"] for ep in episodes for a in ep["attempts"]]
    return {
        "trials": n,
        "success_by_attempt": [c / n for c in counts],
        "success_ci": [list(wilson(c, n)) for c in counts],
        # The differential entropy: the discrete one returns to log N after every resampling.
        "entropy_by_attempt": by_attempt(episodes, attempts, lambda a: a["belief"]["differential_entropy"]),
        "discrete_entropy_by_attempt": by_attempt(episodes, attempts, lambda a: a["belief"]["entropy"]),
        "pose_error_by_attempt": by_attempt(episodes, attempts, lambda a: a["pose_error"]["position"]),
        "angle_error_by_attempt": by_attempt(episodes, attempts, lambda a: a["pose_error"]["angle"]),
        "explore_fraction": sum(m == "explore" for m in modes) / max(1, len(modes)),
        "mean_attempts_used": float(np.mean([ep["attempts_used"] for ep in episodes])),
    }


def make_trials(args) -> list[Trial]:
    trials = []
    for obj in args.objects.split(","):
        for unc in args.uncertainty.split(","):
            for trial in range(args.trials):
                pose_seed = derive_seed(args.seed, obj, unc, trial)
                for method in args.methods.split(","):
                    recording = None
                    if trial < args.record_trials:
                        recording = str(args.out / "recordings" / f"{obj}_{unc}_{method}_{trial}.rrd")
                    trials.append(Trial(obj, unc, method, trial, derive_seed(args.seed, obj, unc, trial, "episode"), pose_seed,
                                        args.attempts, args.particles, args.grasps, args.samples, args.motion, recording))
    return trials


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
    parser.add_argument("--uncertainty", default="small,large", help="comma-separated prior levels")
    parser.add_argument("--methods", default="informative,stability,mean_pose,no_update,random,hybrid", help="comma-separated planners")
    parser.add_argument("--trials", type=int, default=10, help="true poses per (object, uncertainty)")
    parser.add_argument("--attempts", type=int, default=4, help="attempts per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="local", choices=["local", "ray"])
    parser.add_argument("--address", default=None, help="an existing Ray cluster (with --backend ray)")
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--grasps", type=int, default=100, help="candidate grasps per decision")
    parser.add_argument("--samples", type=int, default=8, help="simulated readings per candidate")
    parser.add_argument("--motion", default="static", choices=["static", "physical"])
    parser.add_argument("--record-trials", type=int, default=1, help="record the first N trials of every row")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None, help="override the sizes with a named preset")
    parser.add_argument("--models-dir", type=Path, default=None,
                        help=f"user models directory (default ${ENV_VAR}, then the shipped models)")
    parser.add_argument("--quiet", action="store_true")
    return parser


def stage_totals(episodes: list[dict]) -> dict:
    """Seconds spent planning, simulating and updating, summed over every attempt of every
    episode (so over all workers: compare with ``elapsed_s`` times the worker count)."""
    return {stage: float(sum(a["timings"][stage] for ep in episodes for a in ep["attempts"])) for stage in ("plan_s", "execute_s", "update_s")}


def run(args: argparse.Namespace) -> dict:
    """Run the study described by parsed ``args`` (``add_arguments``) and write its outputs."""
    if args.preset:
        for key, value in PRESETS[args.preset].items():
            setattr(args, key, value)
    if args.models_dir is not None:
        # The trials run in worker processes (spawned, or Ray's), which inherit the environment.
        os.environ[ENV_VAR] = str(user_models_dir(args.models_dir))

    started = time.perf_counter()
    episodes = run_trials(make_trials(args), workers=args.workers, backend=args.backend, address=args.address, progress=not args.quiet)
    rows = []
    for obj in args.objects.split(","):
        for unc in args.uncertainty.split(","):
            for method in args.methods.split(","):
                chosen = [e for e in episodes if e["object"] == obj and e["trial"]["uncertainty"] == unc and e["method"] == method]
                rows.append({"object": obj, "uncertainty": unc, "method": method, **summarise(chosen, args.attempts)})
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}
    report = {"config": config, "rows": rows, "elapsed_s": time.perf_counter() - started, "stage_totals_s": stage_totals(episodes)}
    write_json(args.out / "results.json", report, indent=1)
    write_json(args.out / "episodes.json", episodes, indent=1)
    (args.out / "results.md").write_text(markdown(rows, args.attempts))
    plot(rows, "success_by_attempt", "success by attempt", args.out / "success.png")
    plot(rows, "entropy_by_attempt", "differential entropy (nats)", args.out / "entropy.png")
    if not args.quiet:
        print(markdown(rows, args.attempts))
        totals = report["stage_totals_s"]
        print(f"wrote {args.out / 'results.json'} in {report['elapsed_s']:.0f} s (summed over workers: planning {totals['plan_s']:.0f} s, "
              f"simulation {totals['execute_s']:.0f} s, belief updates {totals['update_s']:.0f} s)")
    return report


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """What argparse cannot check alone, before any work: counts, the output path, the objects,
    methods and uncertainty levels (``parser.error`` names the option and the value)."""
    for name in ("trials", "attempts", "particles", "grasps", "samples", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"argument --{name}: must be a positive integer, got {getattr(args, name)}")
    if args.record_trials < 0:
        parser.error(f"argument --record-trials: must be a non-negative integer, got {args.record_trials}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"argument --out: {args.out} is a file, not a directory")
    from probgrasp.planning.planners import PLANNERS
    from probgrasp.priors import PRIORS
    from probgrasp.sim.objects import get_object

    for obj in args.objects.split(","):
        try:
            get_object(obj, models_dir=args.models_dir)
        except ValueError as e:
            parser.error(f"argument --objects: {e}")
    for option, given, known in (("methods", args.methods, PLANNERS), ("uncertainty", args.uncertainty, PRIORS)):
        unknown = [v for v in given.split(",") if v not in known]
        if unknown:
            parser.error(f"argument --{option}: unknown {', '.join(unknown)}; known: {', '.join(known)}")


def main(argv=None) -> dict:
    parser = add_arguments(argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter))
    args = parser.parse_args(argv)
    check_arguments(parser, args)
    return run(args)


if __name__ == "__main__":
    main()
