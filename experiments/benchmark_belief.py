"""Time a belief update with rejuvenation, per shipped object, and against another checkout.

    python -m experiments.benchmark_belief --out DIR [--particles 1000] [--repeats 5] [--baseline CHECKOUT]

Each object's update reweights by one simulated attempt (the third of a fixed sequence, so the
likelihood is joint over three attempts) and then, forced (ESS threshold 1), resamples and runs
the MH moves: every figure includes rejuvenation. The same timing code runs in a fresh process
for this checkout and, with ``--baseline``, for another one (for example ``git worktree add
/tmp/base e3651ed``), each with its own shipped models, side by side in one run; the JSON has
both medians and their ratio. Writes ``OUT/benchmark_belief.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from experiments._args import output_dir, positive_int
from probgrasp.io import write_json
from probgrasp.paths import ENV_VAR

OBJECTS = ("box", "cylinder", "mug")
# Runs in the checkout it times, with that checkout's code and models: only names both the
# current and earlier releases have (ParticleBelief, BeliefConfig, load_models, Readings, GraspWorld).
TIMING = r"""
import json, statistics, sys, time
import torch
torch.set_num_threads(1)
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.prediction import Readings
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import large_uncertainty
from probgrasp.sim import GraspWorld
objects, particles, repeats = sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3])
truth = Pose2D(0.006, -0.004, 0.3)
grasps = [Grasp(0.0, 0.0, 0.0), Grasp(0.004, -0.002, 0.2), Grasp(0.006, -0.003, 0.25)]
out = {}
for name in objects:
    models = load_models(name)
    with GraspWorld(name) as world:
        attempts = [(g, Readings.from_result(world.execute(g, truth))) for g in grasps]
    times = []
    for r in range(repeats + 1):
        belief = ParticleBelief.from_prior(large_uncertainty(), particles, seed=r, models=models, config=BeliefConfig(ess_threshold=1.0))
        for g, z in attempts[:-1]:
            belief.update(g, z)
        start = time.perf_counter()
        belief.update(*attempts[-1])
        times.append(time.perf_counter() - start)
    out[name] = {"median_s": statistics.median(times[1:]), "times_s": times[1:]}
print(json.dumps(out))
"""


def time_checkout(checkout: Path, objects: tuple[str, ...], particles: int, repeats: int, python: str, baseline: bool = False) -> dict:
    """The timing code run in a fresh process at ``checkout`` (its ``probgrasp`` and models first
    on the path), one torch thread; a baseline reads its own shipped models (the user's models
    directory is left out: its checkpoints may be of another format)."""
    env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
    if baseline:
        env.pop(ENV_VAR, None)
    done = subprocess.run([python, "-c", TIMING, ",".join(objects), str(particles), str(repeats)], cwd=checkout, env=env,
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"timing in {checkout} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def commit_of(checkout: Path) -> str | None:
    done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=checkout, capture_output=True, text=True, check=False)
    return done.stdout.strip() or None


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, default=Path("logs/benchmark_belief"))
    parser.add_argument("--particles", type=positive_int, default=1000)
    parser.add_argument("--repeats", type=positive_int, default=5)
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout (a git worktree) timed the same way, in the same run")
    args = parser.parse_args(argv)
    objects = tuple(args.objects.split(","))
    here = Path(__file__).resolve().parents[1]
    if args.baseline is not None and not (args.baseline / "probgrasp").is_dir():
        parser.error(f"--baseline {args.baseline} is not a probgrasp checkout")
    report = {"particles": args.particles, "repeats": args.repeats, "torch_threads": 1, "commit": commit_of(here),
              "current": time_checkout(here, objects, args.particles, args.repeats, sys.executable)}
    if args.baseline is not None:
        report["baseline_commit"] = commit_of(args.baseline)
        report["baseline"] = time_checkout(args.baseline, objects, args.particles, args.repeats, sys.executable, baseline=True)
        report["ratio"] = {o: report["current"][o]["median_s"] / report["baseline"][o]["median_s"] for o in objects}
    box = report["current"].get("box", {}).get("median_s")
    if box:
        report["relative_to_box"] = {o: report["current"][o]["median_s"] / box for o in objects}
    write_json(args.out / "benchmark_belief.json", report)
    for o in objects:
        line = f"{o}: {report['current'][o]['median_s'] * 1e3:.0f} ms per update with rejuvenation ({args.particles} particles)"
        if "ratio" in report:
            line += f"; baseline {report['baseline'][o]['median_s'] * 1e3:.0f} ms, ratio {report['ratio'][o]:.2f}"
        print(line)
    return report


if __name__ == "__main__":
    main()
