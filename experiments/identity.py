"""Which object is it? Grasping with the object's identity unknown.

    python -m experiments.identity --objects box,cylinder,mug --methods stability,informative,known:stability \\
        --trials 50 --attempts 3 --out logs/identity [--true-objects box] [--particles 300] [--grasps 60] [--samples 8] \\
        [--seed 0] [--workers 2] [--world pybullet|mujoco] [--preset tiny]

The prior is uniform over ``--objects`` with the ``--uncertainty`` pose prior
(``probgrasp.priors.unknown_object``). For each true object and trial a true pose is drawn from
the pose prior; every method runs an episode on it (the same pose and episode seed for every
method: paired). A method is a planner name (``stability``, ``informative``, ``lookahead`` where
it exists...), or ``known:NAME``: planner ``NAME`` with the known-object prior (the pose prior
alone, the true object's models), the baseline that knows which object it is. By default the
methods are ``stability``, ``informative``, ``lookahead`` and ``identify`` (those of them that
``probgrasp.planning.PLANNERS`` has), and ``known:stability``.

Per (true object, method) it reports the success by attempt (cumulative, 95% Wilson
intervals), the mean P(true object) after each attempt (an episode that ended early keeps its
last value) and the fraction of episodes with P(true object) >= 0.9 after attempt 2, or at the
end of an episode that ended sooner (``identified``). With ``--reference-particles M`` it also
computes that P(true object) by importance sampling with ``M`` pose-prior draws per object from
the same readings: the model's own answer, which tells the belief's particle error from the
learned models' (``reference_p_true``). ``reliability``: whether the identity means what it
says, the most probable object's stated probability against how often it was the object there.
Writes ``OUT/identity.json`` (config, rows, reliability, every episode's summary, each attempt's
grasp and readings), ``OUT/identity.md`` and ``OUT/identity.png``. The episodes run on
``probgrasp.runner.run_trials``, as the study's and the calibration's do, in ``--world``'s simulator.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from experiments._args import nonnegative_int, output_dir, positive_int, seed
from probgrasp.io import atomic_write, write_json
from probgrasp.runner import SIMULATORS, Trial, apply_preset, derive_seed, run_trials, sweep_output, unfinished
from probgrasp.sim.installed import DEFAULT_WORLD
from probgrasp.coverage import wilson

PRESETS = {"tiny": dict(objects="box,cylinder", methods="stability,known:stability", trials=1, attempts=2, particles=80, grasps=20,
                        samples=2, workers=1, reference_particles=200)}
IDENTIFIED = 0.9  # P(true object) that counts as identified
IDENTIFIED_BY = 2  # ... after this attempt (or at the end of an episode that ended sooner)
KNOWN = "known:"
READING_FIELDS = ("joint_angles", "pads", "approach", "stable")  # a recorded attempt's readings, as Readings orders them


def default_methods() -> str:
    from probgrasp.planning import PLANNERS

    optional = [name for name in ("lookahead", "identify") if name in PLANNERS]
    return ",".join(["stability", "informative"] + optional + [KNOWN + "stability"])


def check_methods(text: str) -> list[str]:
    """``"stability,known:stability"`` -> the list; each a planner name, or ``known:`` one."""
    from probgrasp.planning import PLANNERS

    methods = [m.strip() for m in text.split(",")]
    bad = [m for m in methods if (m[len(KNOWN):] if m.startswith(KNOWN) else m) not in PLANNERS]
    if not text.strip() or bad:
        raise argparse.ArgumentTypeError(f"unknown method(s) {bad or [text]}; known: {', '.join(PLANNERS)}, each also as known:NAME")
    return methods


def check_objects(text: str) -> list[str]:
    from probgrasp.priors import unknown_object

    objects = [o.strip() for o in text.split(",")]
    try:
        unknown_object(objects)
    except (TypeError, ValueError) as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return objects


def trials(args) -> list:
    """The sweep's ``Trial`` s: per true object, trial and method, paired on the pose and seed; a
    ``known:NAME`` method is planner ``NAME`` with the true object's prior and models."""
    out = []
    for obj in args.true_objects:
        for i in range(args.trials):
            for method in args.methods:
                known = method.startswith(KNOWN)
                out.append(Trial(obj, args.uncertainty, method[len(KNOWN):] if known else method, i,
                                 seed=derive_seed(args.seed, "identity-episode", obj, i), pose_seed=derive_seed(args.seed, "identity", obj, i),
                                 attempts=args.attempts, num_particles=args.particles, num_grasps=args.grasps, num_samples=args.samples,
                                 objects=None if known else tuple(args.objects), world=args.world))
    return out


def run_record(episode: dict, method: str, args) -> dict:
    """An episode of ``run_trials`` as the identity reports it: a summary per attempt, with its
    grasp and readings (``READING_FIELDS``)."""
    from types import SimpleNamespace

    from probgrasp.gp.prediction import Readings

    obj = episode["object"]
    attempts = []
    for a in episode["attempts"]:
        z = Readings.from_result(SimpleNamespace(**a))
        attempts.append({"stable": a["stable"], "mode": a["mode"], "p_true": a["belief"]["object_probs"][obj],
                         "object_probs": a["belief"]["object_probs"], "plan_s": a["timings"]["plan_s"], "grasp": a["grasp"],
                         "readings": {name: getattr(z, name).tolist() for name in READING_FIELDS}})
    trial = episode["trial"]
    return {"object": obj, "objects": args.objects, "uncertainty": args.uncertainty, "trial": trial["trial"], "method": method,
            "pose_seed": trial["pose_seed"], "seed": trial["seed"], "attempts": args.attempts, "particles": args.particles,
            "grasps": args.grasps, "samples": args.samples, "reference_particles": args.reference_particles,
            "truth": episode["true_pose"], "attempts_log": attempts}


def add_references(runs: list[dict], args) -> None:
    """``reference_p_true`` of every run that does not know the object (``reference_object_probs``
    after attempt ``IDENTIFIED_BY``, or the last one of an episode that ended sooner)."""
    from probgrasp.gp.prediction import Readings
    from probgrasp.identity import ObjectLikelihood
    from probgrasp.pose import Grasp
    from probgrasp.priors import get_prior, unknown_object

    prior = unknown_object(list(args.objects), pose=get_prior(args.uncertainty))
    likelihood = ObjectLikelihood.load(args.objects)
    for run in runs:
        if run["method"].startswith(KNOWN):
            continue
        sensed = [(Grasp.from_dict(a["grasp"]), Readings(*(torch.tensor(a["readings"][k], dtype=torch.float64) for k in READING_FIELDS)))
                  for a in run["attempts_log"][:IDENTIFIED_BY]]
        run["reference_p_true"] = reference_object_probs(prior, likelihood, sensed, args.reference_particles, run["seed"])[run["object"]]


def reference_poses(prior, num_particles: int, seed: int):
    """The reference's ``(num_particles, 3)`` pose-prior draws for an episode of ``seed``."""
    from probgrasp import model as gm

    drawn = gm.sample_prior(prior.pose, num_particles, seed=seed + 11)
    return torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)


def draw_log_likelihoods(likelihood, attempts: list, poses) -> "torch.Tensor":
    """``(K, N)``: every object's log-likelihood of ``attempts`` at the pose draws ``poses (N, 3)``,
    each at the objects' common learning rate (``ObjectLikelihood.rate``), as the belief weighs them."""
    n, k = len(poses), len(likelihood.names)
    labels = torch.arange(k).repeat_interleave(n)
    return likelihood.log_likelihood(attempts, poses.repeat(k, 1), labels).view(k, n)


def reference_object_probs(prior, models, attempts: list, num_particles: int, seed: int) -> dict[str, float]:
    """``P(object | the attempts' readings)`` (``attempts``: ``(Grasp, Readings)`` pairs) by
    importance sampling from the pose prior, ``num_particles`` draws shared by every object:
    ``P(k) * mean_i prod_t L_k(z_t | O_i)``, normalised, each ``L_k`` tempered by the objects'
    common learning rate as the belief's is (``draw_log_likelihoods``; an object's own rate
    would weigh the objects unequally). With many draws this is the model's own answer, free of
    the belief's particle approximation (what the belief's ``object_probs`` estimate)."""
    import math

    log_lik = draw_log_likelihoods(models, attempts, reference_poses(prior, num_particles, seed))  # (K, N)
    log_ml = torch.logsumexp(log_lik, 1) - math.log(num_particles)
    return dict(zip(models.names, torch.softmax(log_ml + torch.log(prior.probs), 0).tolist()))


def summarise(runs: list[dict], attempts: int) -> list[dict]:
    rows = []
    for obj in dict.fromkeys(r["object"] for r in runs):
        for method in dict.fromkeys(r["method"] for r in runs):
            chosen = [r for r in runs if r["object"] == obj and r["method"] == method]
            n = len(chosen)
            first = [next((k for k, a in enumerate(r["attempts_log"]) if a["stable"]), None) for r in chosen]
            counts = [sum(1 for f in first if f is not None and f <= k) for k in range(attempts)]
            p_true = np.array([[a["p_true"] for a in r["attempts_log"]] + [r["attempts_log"][-1]["p_true"]] * (attempts - len(r["attempts_log"]))
                               for r in chosen])
            at = min(IDENTIFIED_BY, attempts) - 1  # an episode that ended sooner keeps its last value there
            identified = int((p_true[:, at] >= IDENTIFIED).sum())
            row = {"object": obj, "method": method, "trials": n, "success_by_attempt": [c / n for c in counts],
                   "success_ci": [list(wilson(c, n)) for c in counts], "p_true_by_attempt": p_true.mean(0).tolist(),
                   "identified_fraction": identified / n, "identified_ci": list(wilson(identified, n)),
                   "mean_plan_s": float(np.mean([a["plan_s"] for r in chosen for a in r["attempts_log"]]))}
            if all("reference_p_true" in r for r in chosen):
                reference = np.array([r["reference_p_true"] for r in chosen])
                row["reference_p_true"] = float(reference.mean())
                row["reference_identified_fraction"] = float((reference >= IDENTIFIED).mean())
            rows.append(row)
    return rows


RELIABILITY_EDGES = (0.0, 0.5, 0.7, 0.9, 0.99, 1.0)


def reliability(runs: list[dict]) -> list[dict]:
    """Does the belief's identity mean what it says? Over every attempt of every episode with the
    identity unknown, the most probable object's probability, binned by ``RELIABILITY_EDGES``
    (the last bin closed, with any rounding above 1): per bin the attempts, the mean stated probability and the fraction in
    which that object was the one really there (95% Wilson interval). A calibrated belief's
    fractions equal its stated probabilities."""
    stated, right = [], []
    for r in runs:
        if r["method"].startswith(KNOWN):
            continue
        for a in r["attempts_log"]:
            top = max(a["object_probs"], key=a["object_probs"].get)
            stated.append(a["object_probs"][top])
            right.append(top == r["object"])
    stated, right = np.array(stated), np.array(right)
    out = []
    for k, (lo, hi) in enumerate(zip(RELIABILITY_EDGES, RELIABILITY_EDGES[1:])):
        inside = (stated >= lo) & ((stated < hi) if k < len(RELIABILITY_EDGES) - 2 else True)  # the last bin: up to 1 and rounding above
        n = int(inside.sum())
        if n:
            hits = int(right[inside].sum())
            out.append({"bin": [lo, hi], "attempts": n, "stated": float(stated[inside].mean()), "actual": hits / n,
                        "actual_ci": list(wilson(hits, n))})
    return out


def reliability_markdown(bins: list[dict]) -> str:
    lines = ["| most probable object's P | attempts | mean stated | was the object there | 95% CI |", "| --- | --- | --- | --- | --- |"]
    for b in bins:
        lines.append(f"| {b['bin'][0]:g}-{b['bin'][1]:g} | {b['attempts']} | {b['stated']:.3f} | {b['actual']:.3f} | "
                     f"{b['actual_ci'][0]:.2f}-{b['actual_ci'][1]:.2f} |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict], attempts: int) -> str:
    head = " | ".join(f"success by {k + 1}" for k in range(attempts))
    ptrue = " | ".join(f"P(true) after {k + 1}" for k in range(attempts))
    reference = any("reference_p_true" in r for r in rows)
    extra = f" reference P(true) after {IDENTIFIED_BY} | reference P(true) >= {IDENTIFIED} |" if reference else ""
    lines = [f"| true object | method | trials | {head} | {ptrue} | P(true) >= {IDENTIFIED} after {IDENTIFIED_BY} |{extra}",
             "| --- | --- | --- | " + "--- | " * (2 * attempts) + "--- |" + (" --- | --- |" if reference else "")]
    for r in rows:
        success = " | ".join(f"{s:.2f}" for s in r["success_by_attempt"])
        p = " | ".join(f"{v:.2f}" for v in r["p_true_by_attempt"])
        lo, hi = r["identified_ci"]
        line = f"| {r['object']} | {r['method']} | {r['trials']} | {success} | {p} | {r['identified_fraction']:.2f} ({lo:.2f}-{hi:.2f}) |"
        if reference:
            line += f" {r['reference_p_true']:.2f} | {r['reference_identified_fraction']:.2f} |" if "reference_p_true" in r else " - | - |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = list(dict.fromkeys(r["object"] for r in rows))
    fig, axes = plt.subplots(2, len(objects), figsize=(4.0 * len(objects), 6.0), squeeze=False)
    for j, obj in enumerate(objects):
        for r in (r for r in rows if r["object"] == obj):
            k = np.arange(1, len(r["success_by_attempt"]) + 1)
            axes[0, j].plot(k, r["success_by_attempt"], marker="o", label=r["method"])
            axes[1, j].plot(k, r["p_true_by_attempt"], marker="o", label=r["method"])
        axes[0, j].set_title(f"true object: {obj}")
        axes[0, j].set_ylabel("success by attempt")
        axes[1, j].set_ylabel("mean P(true object)")
        for ax in axes[:, j]:
            ax.set_xlabel("attempt")
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", type=check_objects, default="box,cylinder,mug",
                        help="the prior's objects (uniform), each also the true object in turn")
    parser.add_argument("--true-objects", type=check_objects, default=None, help="the objects really there (default: every one of --objects)")
    parser.add_argument("--methods", type=check_methods, default=None, help="planners, and known:NAME baselines (default: %(default)s)")
    parser.add_argument("--uncertainty", default="large", help="the pose prior's level (probgrasp.priors.PRIORS)")
    parser.add_argument("--trials", type=positive_int, default=50, help="true poses per true object")
    parser.add_argument("--attempts", type=positive_int, default=3)
    parser.add_argument("--particles", type=positive_int, default=300)
    parser.add_argument("--grasps", type=positive_int, default=60, help="planner candidates per decision")
    parser.add_argument("--samples", type=positive_int, default=8, help="simulated readings per candidate (informative)")
    parser.add_argument("--reference-particles", type=nonnegative_int, default=0,
                        help="also compute P(true object) after attempt 2 by importance sampling with this many pose-prior draws "
                             "per object (the model's answer without the belief's particle approximation); 0: off")
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--world", default=DEFAULT_WORLD, metavar="SPEC",
                        help="the simulator the grasps are made in: pybullet or mujoco (pip install probgrasp[mujoco]); default: "
                             "pybullet where installed, else mujoco")
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None)
    parser.add_argument("--resume", action="store_true", help="continue the unfinished run in --out from its journal")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    apply_preset(args, PRESETS, parser.parse_args(["--out", str(args.out)]))
    for name, check in (("objects", check_objects), ("methods", check_methods)):
        if isinstance(getattr(args, name), str):
            setattr(args, name, check(getattr(args, name)))
    if args.methods is None:
        args.methods = check_methods(default_methods())
    args.true_objects = args.true_objects or args.objects
    if any(o not in args.objects for o in args.true_objects):
        parser.error(f"--true-objects {args.true_objects} must be among --objects {args.objects}")
    from probgrasp.priors import PRIORS

    if args.uncertainty not in PRIORS:
        parser.error(f"--uncertainty must be one of {', '.join(PRIORS)}, got {args.uncertainty!r}")
    if args.world not in SIMULATORS:  # a replay's files are named by method: a known:NAME baseline's would be its planner's
        parser.error(f"argument --world: the identity study simulates its grasps: {' or '.join(SIMULATORS)}, got {args.world!r}")
    from probgrasp.sim.worlds import parse_world

    try:
        parse_world(args.world)
    except ModuleNotFoundError as e:
        parser.error(f"argument --world: {e}")
    if unfinished(args.out) and not args.resume:
        parser.error(f"argument --out: {args.out} holds the journal of an unfinished run: add --resume to continue it")
    started = time.perf_counter()
    sweep = trials(args)
    with sweep_output(args.out, args.resume) as journal:
        report = _run(args, sweep, journal, started)
    return report


def _run(args, sweep: list, journal: Path, started: float) -> dict:
    episodes = run_trials(sweep, workers=args.workers, progress=not args.quiet, journal=journal)  # in trial order
    runs = [run_record(e, (KNOWN if t.objects is None else "") + t.method, args) for e, t in zip(episodes, sweep)]
    if args.reference_particles:
        add_references(runs, args)
    rows = summarise(runs, args.attempts)
    bins = reliability(runs)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "resume"}
    report = {"config": config, "rows": rows, "reliability": bins, "runs": runs, "elapsed_s": time.perf_counter() - started}
    write_json(args.out / "identity.json", report, indent=1)
    tables = markdown(rows, args.attempts) + ("\nReliability of the identity (every attempt of every method that does not know the object):\n\n"
                                              + reliability_markdown(bins) if bins else "")
    atomic_write(args.out / "identity.md", tables)
    plot(rows, args.out / "identity.png")
    if not args.quiet:
        print(tables)
        print(f"wrote {args.out / 'identity.json'} in {report['elapsed_s']:.0f} s")
    return report


if __name__ == "__main__":
    main()
