"""Many grasp attempts at once: one ``GraspWorld`` per worker process, results in input order."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence

from tqdm.auto import tqdm

from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim.world import GraspResult, GraspWorld

_WORLD: GraspWorld | None = None


def _init_worker(object_name: str, seed: int, joint_noise_std: float) -> None:
    global _WORLD
    _WORLD = GraspWorld(object_name, seed=seed, joint_noise_std=joint_noise_std)


def _run(job: tuple[int, Grasp, tuple[float, float, float]]) -> tuple[int, GraspResult]:
    index, grasp, pose = job
    return index, _WORLD.execute(grasp, Pose2D(*pose))


def simulate_many(object_name: str, jobs: Sequence[tuple[Grasp, tuple[float, float, float]]], workers: int = 1,
                  seed: int = 0, joint_noise_std: float = 0.0, progress: bool = True, desc: str = "grasps") -> list[GraspResult]:
    """Execute ``(grasp, (x, y, theta))`` jobs; ``workers > 1`` spreads them over processes.

    Every worker's world gets ``seed``, which matters only for encoder noise: with the default
    ``joint_noise_std = 0`` the results do not depend on the worker count (tested).
    """
    indexed = [(i, g, tuple(float(v) for v in pose)) for i, (g, pose) in enumerate(jobs)]
    results: list[GraspResult | None] = [None] * len(indexed)
    bar = tqdm(total=len(indexed), desc=desc, disable=not progress, unit="grasp")
    if workers <= 1:
        _init_worker(object_name, seed, joint_noise_std)
        for job in indexed:
            i, result = _run(job)
            results[i] = result
            bar.update()
    else:
        # spawn, not fork: PyBullet clients and torch threads do not survive a fork cleanly.
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(object_name, seed, joint_noise_std)) as pool:
            for i, result in pool.imap_unordered(_run, indexed, chunksize=4):
                results[i] = result
                bar.update()
    bar.close()
    return results
