"""Grasp attempts per second, in one process and in worker processes.

    python -m experiments.benchmark_sim --out logs/benchmark_sim [--attempts 60] [--object box]

Writes ``OUT/benchmark_sim.json``. The attempts are the same in every configuration: side
grasps at random relative poses (seeded) that mix holds, touches and misses as training does.
Each configuration runs ``probgrasp.runner.simulate_grasps`` twice: on one attempt per worker
(``startup_seconds``: the pool, the worlds and a first attempt) and on every attempt
(``attempts_per_s`` counts that whole run, start-up included).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from experiments._args import object_name, output_dir, positive_int, seed
from probgrasp.io import write_json
from probgrasp.pose import Grasp
from probgrasp.runner import simulate_grasps


def make_jobs(num_attempts: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    jobs = []
    for _ in range(num_attempts):
        x, y = rng.uniform(-0.04, 0.04, size=2)
        jobs.append((Grasp(0.0, 0.0, float(rng.uniform(-np.pi, np.pi))), (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))))
    return jobs


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, default=Path("logs/benchmark_sim"))
    parser.add_argument("--attempts", type=positive_int, default=60)
    parser.add_argument("--object", type=object_name, default="box")
    parser.add_argument("--workers", type=positive_int, nargs="+", default=[1, 2])
    parser.add_argument("--seed", type=seed, default=0)
    args = parser.parse_args(argv)

    jobs = make_jobs(args.attempts, args.seed)
    report = {"object": args.object, "attempts": args.attempts, "seed": args.seed, "cpu_count": os.cpu_count(),
              "python": platform.python_version(), "runs": []}
    baseline = None
    for workers in args.workers:
        start = time.perf_counter()
        simulate_grasps(args.object, jobs[:workers], workers=workers, progress=False)
        startup = time.perf_counter() - start
        start = time.perf_counter()
        results = simulate_grasps(args.object, jobs, workers=workers, progress=False)
        elapsed = time.perf_counter() - start
        rate = len(jobs) / elapsed
        baseline = baseline or rate
        report["runs"].append({"workers": workers, "seconds": elapsed, "startup_seconds": startup, "attempts_per_s": rate,
                               "speedup": rate / baseline,
                               "stable_fraction": float(np.mean([r.stable for r in results])),
                               "touched_fraction": float(np.mean([r.touched for r in results]))})
        print(f"{workers} worker(s): {rate:.1f} attempts/s ({elapsed:.1f} s, start-up about {startup:.1f} s, speed-up {rate / baseline:.2f})")
    print(f"wrote {write_json(args.out / 'benchmark_sim.json', report)}")
    return report


if __name__ == "__main__":
    main()
