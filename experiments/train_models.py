"""Simulate training grasps for one object and fit its learned models.

    python -m experiments.train_models --object box [--grasps 2000] [--workers 2] [--seed 0]

For each grasp type (side and top approaches, spread 0) it samples relative poses
``r = G^-1 * O`` from the documented training mixture (``probgrasp.gp.dataset``), simulates them
with ``GraspWorld`` in worker processes, keeps 20% aside, fits the GPs on the rest, and writes
``models/<object>/``: ``data_<type>.npz`` (every simulated grasp), ``models.pt`` and the sidecar
``models.json`` (versions, seed, data sizes and hashes, hyperparameters, training time,
held-out metrics). ``--reuse-data`` refits on the stored data without simulating again.
"""

from __future__ import annotations

import argparse
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from probgrasp.gp.checkpoint import checkpoint_path, save_models
from probgrasp.gp.dataset import CORE_FRACTION, CORE_SIGMA, POSITION_RANGE, GraspDataset, sample_relative_poses
from probgrasp.gp.metrics import accuracy_report
from probgrasp.gp.models import POSITION_SCALE, GraspTypeModels, LearnedGraspModels, TrainConfig, features
from probgrasp.pose import Grasp, Pose2D

GRASP_TYPES = ("side", "top")
HELD_OUT_FRACTION = 0.2


def library_versions() -> dict:
    names = ["probgrasp", "torch", "gpytorch", "pyro-ppl", "pybullet", "numpy"]
    versions = {name: metadata.version(name) for name in names}
    versions["python"] = platform.python_version()
    return versions


def simulate_dataset(object_name: str, approach: str, num_grasps: int, seed: int, workers: int, progress: bool = True) -> GraspDataset:
    """``num_grasps`` grasps of type ``approach`` at relative poses drawn with ``seed``.

    The grasp sits at the world origin and the object at ``G * r``: physics on the flat table
    depends only on ``r`` (tested in ``tests/test_sim.py``).
    """
    from probgrasp.sim.parallel import simulate_many

    relative = sample_relative_poses(num_grasps, np.random.default_rng(seed))
    grasp = Grasp(0.0, 0.0, 0.0, approach=approach)
    jobs = [(grasp, tuple(grasp.pose.compose(Pose2D(*r)).as_tensor().tolist())) for r in relative]
    results = simulate_many(object_name, jobs, workers=workers, progress=progress, desc=f"{object_name} {approach}")
    return GraspDataset.from_results(relative, results)


def split(data: GraspDataset, seed: int) -> tuple[GraspDataset, GraspDataset]:
    order = np.random.default_rng(seed).permutation(len(data))
    cut = int(round(len(data) * (1 - HELD_OUT_FRACTION)))
    return data.subset(order[:cut]), data.subset(order[cut:])


def evaluate(models: GraspTypeModels, data: GraspDataset) -> dict:
    return accuracy_report(models.predict_flat(features(torch.as_tensor(data.relative), models.symmetry)), data)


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
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    from probgrasp.sim.objects import get_object

    spec = get_object(args.object)  # unknown names fail here, listing the known ones
    out = args.out or checkpoint_path(args.object)
    config = TrainConfig(num_inducing=args.num_inducing, iterations=args.iterations, symmetry=spec.symmetry)
    torch.manual_seed(args.seed)
    started = time.perf_counter()
    types, data_info, metrics, timings = {}, {}, {}, {}
    for k, approach in enumerate(args.types.split(",")):
        data_file = out.parent / f"data_{approach}.npz"
        t0 = time.perf_counter()
        if args.reuse_data:
            data = GraspDataset.load(data_file)
        else:
            data = simulate_dataset(args.object, approach, args.grasps, args.seed + 1000 * k, args.workers, progress=not args.quiet)
            data.save(data_file)
        t1 = time.perf_counter()
        train, held_out = split(data, args.seed + k)
        types[approach] = GraspTypeModels.fit(train, config, seed=args.seed + 10 * k, progress=not args.quiet)
        t2 = time.perf_counter()
        metrics[approach] = evaluate(types[approach], held_out)
        data_info[approach] = {"file": data_file.name, "size": len(data), "train_size": len(train), "held_out_size": len(held_out),
                               "sha256": data.digest(), "stable_fraction": float(data.stable.mean()),
                               "seed": args.seed + 1000 * k}
        timings[approach] = {"simulate_s": t1 - t0, "fit_s": t2 - t1}
        if not args.quiet:
            m = metrics[approach]
            print(f"{args.object} {approach}: {len(data)} grasps ({data.stable.mean():.0%} stable); held-out shake AUC "
                  f"{m['shake_auc']:.3f}, joint 95% coverage {m['joint_coverage95']:.3f}, joint RMSE {m['joint_rmse']:.3f} rad, "
                  f"pad accuracy {m['pad_accuracy']:.3f} ({t1 - t0:.0f} s simulating, {t2 - t1:.0f} s fitting)")
    meta = {
        "versions": library_versions(),
        "seed": args.seed,
        "command": f"python -m experiments.train_models --object {args.object} --grasps {args.grasps} --seed {args.seed}"
                   + ("" if args.types == ",".join(GRASP_TYPES) else f" --types {args.types}"),
        "data": data_info,
        "sampling": {"position_range_m": POSITION_RANGE, "core_sigma_m": CORE_SIGMA, "core_fraction": CORE_FRACTION,
                     "theta": "uniform on (-pi, pi]"},
        "hyperparameters": {**config.__dict__, "position_scale_m": POSITION_SCALE, "kernel": "Matern 5/2 ARD",
                            "joints_likelihood": "Student-t", "classifiers": "Bernoulli probit",
                            "symmetry": config.symmetry},
        "training_time_s": time.perf_counter() - started,
        "timings_s": timings,
        "held_out_metrics": metrics,
    }
    path = save_models(LearnedGraspModels(args.object, types), out, meta)
    if not args.quiet:
        print(f"wrote {path} and {path.with_suffix('.json').name} in {meta['training_time_s']:.0f} s")
    return path


if __name__ == "__main__":
    main()
