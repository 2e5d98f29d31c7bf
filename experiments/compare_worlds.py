"""The same grasp attempts in the PyBullet and the MuJoCo world: time per attempt and how often
their readings and outcomes agree.

    python -m experiments.compare_worlds --out logs/compare_worlds [--attempts 20] [--objects box cylinder mug]

Writes ``OUT/compare_worlds.json``. Per object, ``attempts`` grasps (seeded: side and top, the
grasp point within 2 cm of the object, any heading) on the object at the origin, run one after
the other in each world (one process, one world at a time). Agreement: the same approach stop,
shake outcome and pads; the median absolute difference of the approach depth (metres) and of
the proximal joints (radians). Needs the mujoco package (``pip install probgrasp[mujoco]``).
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
from probgrasp.pose import Grasp, Pose2D


def make_jobs(num_attempts: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [(Grasp(*(float(v) for v in rng.uniform(-0.02, 0.02, size=2)), float(rng.uniform(-np.pi, np.pi)), str(rng.choice(["side", "top"]))),
             (0.0, 0.0, float(rng.uniform(-np.pi, np.pi)))) for _ in range(num_attempts)]


def timed(world, jobs) -> tuple[list, float]:
    """The results of ``jobs`` in ``world`` and the wall seconds per attempt."""
    start = time.perf_counter()
    results = [world.execute(grasp, Pose2D(*pose), allow_miss=True) for grasp, pose in jobs]
    return results, (time.perf_counter() - start) / len(jobs)


def compare(object_: str, jobs: list) -> dict:
    from probgrasp.sim.mujoco_world import MuJoCoWorld
    from probgrasp.sim.world import GraspWorld

    with GraspWorld(object_) as world:
        pybullet, pybullet_s = timed(world, jobs)
    with MuJoCoWorld(object_) as world:
        mujoco, mujoco_s = timed(world, jobs)
    pairs = list(zip(pybullet, mujoco))
    return {"object": object_, "seconds_per_attempt": {"pybullet": pybullet_s, "mujoco": mujoco_s},
            "stable_fraction": {"pybullet": float(np.mean([a.stable for a in pybullet])), "mujoco": float(np.mean([b.stable for b in mujoco]))},
            "same_approach_stop": float(np.mean([a.approach_stop == b.approach_stop for a, b in pairs])),
            "same_stable": float(np.mean([a.stable == b.stable for a, b in pairs])),
            "same_pads": float(np.mean([a.pad_contacts == b.pad_contacts for a, b in pairs])),
            "approach_depth_median_abs_diff": float(np.median([abs(a.approach_depth - b.approach_depth) for a, b in pairs])),
            "proximal_joints_median_abs_diff": float(np.median([abs(u - v) for a, b in pairs
                                                                for u, v in zip(a.joint_angles[0::2], b.joint_angles[0::2])]))}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, default=Path("logs/compare_worlds"))
    parser.add_argument("--attempts", type=positive_int, default=20)
    parser.add_argument("--objects", type=object_name, nargs="+", default=["box", "cylinder", "mug"])
    parser.add_argument("--seed", type=seed, default=0)
    args = parser.parse_args(argv)

    import importlib.util

    if importlib.util.find_spec("mujoco") is None:
        parser.error("the MuJoCo world needs the mujoco package: pip install probgrasp[mujoco]")
    jobs = make_jobs(args.attempts, args.seed)
    report = {"attempts": args.attempts, "seed": args.seed, "cpu_count": os.cpu_count(), "python": platform.python_version(), "objects": []}
    for object_ in args.objects:
        row = compare(object_, jobs)
        report["objects"].append(row)
        t = row["seconds_per_attempt"]
        print(f"{object_}: {1000 * t['pybullet']:.0f} ms per attempt in PyBullet, {1000 * t['mujoco']:.0f} ms in MuJoCo; same stop "
              f"{row['same_approach_stop']:.0%}, same outcome {row['same_stable']:.0%}, same pads {row['same_pads']:.0%}")
    print(f"wrote {write_json(args.out / 'compare_worlds.json', report)}")
    return report


if __name__ == "__main__":
    main()
