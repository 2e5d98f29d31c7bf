"""The paper's study: success by attempt for every planner, object and uncertainty level.

    probgrasp study --objects box,cylinder,mug --uncertainty small,large,very_large \\
        --methods stability,informative,informative@tau=0.3,lookahead --trials 10 --attempts 4 \\
        --seed 0 --out logs/study [--workers 2] [--backend local|ray] [--address ADDR] [--preset tiny] \\
        [--models-dir DIR] [--bootstrap 2000]

(``python -m experiments.sequential_grasping`` takes the same options.)

``--methods`` takes method specs (``probgrasp.planning.parse_method``): a planner name, or a
name with options, ``NAME@OPTION=VALUE[@OPTION=VALUE...]``; each spec is a method of its own,
labelled by its text, so ``informative@tau=0.3,informative@tau=0.9`` sweeps the threshold.

Every (object, uncertainty, trial) has one true pose drawn from the prior and one episode seed,
shared by all methods (``make_trials``): the methods are compared on the same problems. Writes
``OUT/results.json``:

* ``rows``, one per (object, uncertainty, method): ``success_by_attempt`` (cumulative fraction
  of episodes that succeeded by attempt k), ``success_ci`` (95% Wilson intervals),
  ``mean_attempts`` (attempts to the first success, a failure counted as ``attempts + 1``),
  ``mean_attempts_used`` (attempts made, a failure counted as ``attempts``),
  ``entropy_by_attempt`` and ``pose_error_by_attempt`` (means over episodes, an episode that
  ended early keeps its last value; the entropy is the particles' k-NN differential entropy,
  because the paper's discrete entropy of the weights is log N again after every resampling),
  ``explore_fraction``;
* ``comparisons``, one per (object, uncertainty, method, baseline, metric) for every method
  against ``stability`` (when it ran): ``metric`` is ``success_by_attempt_<k>`` (k = 1..attempts)
  or ``mean_attempts``, ``difference`` the method's mean minus the baseline's over the paired
  trials, ``ci95`` its 95% paired bootstrap interval (trial indices resampled with replacement,
  ``--bootstrap`` times, seeded by ``--seed``);
* ``information``, one per (object, uncertainty, method): the planner's expected posterior
  entropy of each attempt against the realised one (``expected_mean``, ``realised_mean``,
  ``correlation`` over attempts; discrete entropies of the weights, in nats).

Also ``OUT/episodes.json`` (every episode), ``OUT/results.md`` (the rows' and the comparisons'
tables), ``OUT/success.png``, ``OUT/entropy.png``, ``OUT/comparisons.png`` (the differences
with their intervals) and recordings of the first ``--record-trials`` trials under
``OUT/recordings/``.

``--merge A/results.json B/results.json --out OUT`` writes the same outputs (no recordings) from
earlier runs, each object from the last run that has it: after one object's models change, rerun
that object alone and merge it into the others' run.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from probgrasp import checks
from probgrasp.coverage import wilson
from probgrasp.io import check_output_dir, write_json
from probgrasp.paths import ENV_VAR, user_models_dir
from probgrasp.runner import Trial, apply_preset, derive_seed, run_trials, sweep_output, unfinished

PRESETS = {
    "tiny": dict(objects="box", uncertainty="large", methods="stability,informative", trials=2, attempts=2, particles=150,
                 grasps=40, samples=4, record_trials=1),
}


def by_attempt(episodes: list[dict], attempts: int, value) -> list[float]:
    """Mean over episodes of ``value(attempt_record)`` after each attempt; an episode that ended
    early keeps its last value."""
    table = np.empty((len(episodes), attempts))
    for i, ep in enumerate(episodes):
        values = [value(a) for a in ep["attempts"]]
        table[i] = values + [values[-1]] * (attempts - len(values))
    return table.mean(0).tolist()


BASELINE = "stability"


def names(text: str) -> list[str]:
    """A comma-separated option's entries, stripped."""
    return [item.strip() for item in text.split(",")]


def attempts_to_success(episode: dict, attempts: int) -> int:
    """The attempt (1-based) that first held, or ``attempts + 1`` if none did."""
    return next((k + 1 for k, a in enumerate(episode["attempts"]) if a["stable"]), attempts + 1)


def episode_metrics(episode: dict, attempts: int) -> list[float]:
    """``[success by attempt 1, ..., success by attempt T, attempts to success]`` of one episode
    (``metric_names``)."""
    first = attempts_to_success(episode, attempts)
    return [float(first <= k) for k in range(1, attempts + 1)] + [float(first)]


def metric_names(attempts: int) -> list[str]:
    return [f"success_by_attempt_{k}" for k in range(1, attempts + 1)] + ["mean_attempts"]


def paired_bootstrap(differences: np.ndarray, num_resamples: int, seed: int) -> np.ndarray:
    """95% percentile intervals ``(m, 2)`` of the means of paired ``differences (n, m)`` (trials by
    metrics): the trials resampled with replacement ``num_resamples`` times, the same resamples
    for every metric."""
    n = len(differences)
    index = np.random.default_rng(seed).integers(0, n, size=(num_resamples, n))
    means = differences[index].mean(1)  # (B, m)
    return np.percentile(means, [2.5, 97.5], axis=0).T


def comparisons(episodes: list[dict], objects: list[str], levels: list[str], methods: list[str], attempts: int,
                num_resamples: int, seed: int) -> list[dict]:
    """Every method against ``BASELINE`` on the same trials (none when the baseline did not run):
    paired differences of ``metric_names`` with paired bootstrap intervals. A trial whose two
    episodes do not share the true pose and seed raises ``RuntimeError`` (they would not be paired)."""
    if BASELINE not in methods:
        return []
    out = []
    for obj in objects:
        for unc in levels:
            by_method = {m: {e["trial"]["trial"]: e for e in episodes if e["object"] == obj and e["trial"]["uncertainty"] == unc
                             and e["method"] == m} for m in methods}
            base = by_method[BASELINE]
            for method in methods:
                if method == BASELINE:
                    continue
                trials = sorted(by_method[method])
                for t in trials:
                    a, b = by_method[method][t], base[t]
                    if a["true_pose"] != b["true_pose"] or a["seed"] != b["seed"]:
                        raise RuntimeError(f"{obj}, {unc}, trial {t}: {method} and {BASELINE} episodes do not share the true pose and seed")
                diff = np.array([np.subtract(episode_metrics(by_method[method][t], attempts), episode_metrics(base[t], attempts))
                                 for t in trials])
                ci = paired_bootstrap(diff, num_resamples, derive_seed(seed, "bootstrap", obj, unc, method))
                for j, metric in enumerate(metric_names(attempts)):
                    out.append({"object": obj, "uncertainty": unc, "method": method, "baseline": BASELINE, "metric": metric,
                                "trials": len(trials), "difference": float(diff[:, j].mean()), "ci95": [float(ci[j, 0]), float(ci[j, 1])]})
    return out


def information(episodes: list[dict]) -> dict:
    """Expected against realised posterior entropy over every attempt of ``episodes``: the
    number of attempts, the mean of each, and their Pearson correlation (``None`` with fewer
    than 2 attempts or a constant series)."""
    pairs = np.array([(a["expected_entropy"], a["realised_entropy"]) for ep in episodes for a in ep["attempts"]], dtype=float).reshape(-1, 2)
    correlation = None
    if len(pairs) >= 2 and pairs.std(0).min() > 0:
        correlation = float(np.corrcoef(pairs.T)[0, 1])
    return {"attempts": len(pairs), "expected_mean": float(pairs[:, 0].mean()) if len(pairs) else None,
            "realised_mean": float(pairs[:, 1].mean()) if len(pairs) else None, "correlation": correlation}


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
        "mean_attempts": float(np.mean([attempts_to_success(ep, attempts) for ep in episodes])),
        "mean_attempts_used": float(np.mean([ep["attempts_used"] for ep in episodes])),
    }


def make_trials(args) -> list[Trial]:
    """Every (object, uncertainty, trial, method); the true pose's seed and the episode's seed
    depend on (object, uncertainty, trial) only, so every method meets the same problems."""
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
    parser.add_argument("--uncertainty", default="small,large", help="comma-separated prior levels (small, large, very_large)")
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
    with sweep_output(args.out, args.resume) as journal:
        episodes = run_trials(make_trials(args), workers=args.workers, backend=args.backend, address=args.address, progress=not args.quiet,
                              journal=journal)
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k not in ("func", "resume")}
        return write_results(args.out, config, episodes, time.perf_counter() - started, args.quiet)


def write_results(out: Path, config: dict, episodes: list[dict], elapsed_s: float | None, quiet: bool) -> dict:
    """Summarise ``episodes`` of the study ``config`` (its objects, levels, methods, attempts,
    bootstrap and seed) and write ``OUT/results.json``, ``episodes.json``, ``results.md`` and the
    plots; returns the report (``elapsed_s`` None for a merge of earlier runs)."""
    objects, levels, methods = names(config["objects"]), names(config["uncertainty"]), names(config["methods"])
    attempts = config["attempts"]
    rows, info = [], []
    for obj in objects:
        for unc in levels:
            for method in methods:
                chosen = [e for e in episodes if e["object"] == obj and e["trial"]["uncertainty"] == unc and e["method"] == method]
                rows.append({"object": obj, "uncertainty": unc, "method": method, **summarise(chosen, attempts)})
                info.append({"object": obj, "uncertainty": unc, "method": method, **information(chosen)})
    compared = comparisons(episodes, objects, levels, methods, attempts, config["bootstrap"], config["seed"])
    report = {"config": config, "rows": rows, "comparisons": compared, "information": info, "elapsed_s": elapsed_s,
              "stage_totals_s": stage_totals(episodes)}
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


# Settings that runs must share to merge (an object's episodes depend on these and its name only).
MERGE_KEYS = ("uncertainty", "methods", "trials", "attempts", "seed", "particles", "grasps", "samples", "motion", "bootstrap")


def merge_inputs(paths: list[Path]) -> list[tuple[str, dict]]:
    """``(path, config)`` of each run to merge; ``ValueError`` for a path that is not a study's
    ``results.json`` beside its ``episodes.json``, or runs that differ in ``MERGE_KEYS``."""
    import json

    from probgrasp.io import check_mergeable

    configs = []
    for path in paths:
        if not path.is_file() or not (path.parent / "episodes.json").is_file():
            raise ValueError(f"{path} is not a study's results.json beside its episodes.json")
        configs.append((str(path), json.loads(path.read_text())["config"]))
    check_mergeable(configs, MERGE_KEYS)
    return configs


def merge(paths: list[Path], out: Path, quiet: bool) -> dict:
    """One study from earlier runs' ``results.json`` (checked by ``merge_inputs``): each object's
    episodes from the last run that has it. A trial's pose and seed derive from the seed, the
    object, the level and the trial index (``make_trials``), not from the other objects, so the
    merge is the study of all of them. Recordings are not copied."""
    import json

    from probgrasp.io import last_per_object

    configs = merge_inputs(paths)
    taken = last_per_object([(path, json.loads((Path(path).parent / "episodes.json").read_text())) for path, _ in configs])
    config = {**configs[0][1], "objects": ",".join(taken), "out": str(out), "merged_from": {obj: path for obj, (path, _) in taken.items()}}
    return write_results(out, config, [e for _, mine in taken.values() for e in mine], None, quiet)


def check_output(parser: argparse.ArgumentParser, out: Path) -> None:
    """``parser.error`` unless a run can write into ``out`` (``probgrasp.io.check_output_dir``)."""
    try:
        check_output_dir(out, "directory")
    except ValueError as e:
        parser.error(f"argument --out: {e}")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """What argparse cannot check alone, before any work: counts, the seed, the models directory
    (it must exist), the output path (writable), the objects, methods and uncertainty levels
    (``parser.error`` names the option and the value)."""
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
