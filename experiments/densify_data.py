"""Training data with more grasps where the planner grasps: near the centred grasp.

    python -m experiments.densify_data --object box --extra 1200 --sigma 0.01 --out /tmp/dense
    python -m experiments.train_models --object box --reuse-data --out /tmp/dense/box/models.pt

The shipped data (``probgrasp.gp.dataset``) draw 40% of their relative poses from a Gaussian of
2.5 cm per axis and 60% uniformly over +-12 cm, so about 3% of them lie within 1 cm of the
object's centre; on the calibration's episodes a quarter of the attempts do. This copies an
object's models directory to ``OUT/<object>/`` and appends to each grasp type's data ``--extra``
grasps simulated at relative poses ``N(0, sigma)`` per axis (heading uniform), seeded apart
from the original data (``--seed``); the copy is then refitted with ``train_models
--reuse-data``, and judged on calibration episodes (``calibration_replay --models-dir OUT``).
The shipped models do not use it (README, calibration step 10).
"""

from __future__ import annotations

import argparse
import shutil
from dataclasses import fields
from pathlib import Path

from experiments._args import output_dir, positive_int

SEED_OFFSET = 5000  # the extra grasps' seeds, apart from the original data's (seed + 1000 k)


def centre_poses(num: int, sigma: float, seed: int):
    """``(num, 3)`` relative poses: x and y ``N(0, sigma)``, theta uniform on the circle."""
    import numpy as np

    rng = np.random.default_rng(seed)
    return np.column_stack([rng.normal(0.0, sigma, (num, 2)), rng.uniform(-np.pi, np.pi, num)])


def densify(obj: str, out: Path, extra: int, sigma: float, seed: int = 0, workers: int = 2, progress: bool = True) -> Path:
    """Copy ``obj``'s shipped models directory to ``out/<obj>`` with ``extra`` grasps near the
    centre appended to each type's data; returns the directory."""
    import numpy as np

    from probgrasp.gp.checkpoint import checkpoint_path
    from probgrasp.gp.dataset import GraspDataset
    from probgrasp.gp.training import GRASP_TYPES
    from probgrasp.pose import Grasp, Pose2D
    from probgrasp.sim.objects import get_object
    from probgrasp.sim.parallel import simulate_many

    source, target = checkpoint_path(obj).parent, out / obj
    shutil.copytree(source, target, dirs_exist_ok=True)
    for k, approach in enumerate(GRASP_TYPES):
        old = GraspDataset.load(source / f"data_{approach}.npz")
        relative = centre_poses(extra, sigma, seed + SEED_OFFSET + k)
        grasp = Grasp(0.0, 0.0, 0.0, approach=approach)
        jobs = [(grasp, tuple(grasp.pose.compose(Pose2D(*r)).as_tensor().tolist())) for r in relative]
        new = GraspDataset.from_results(relative, simulate_many(get_object(obj), jobs, workers=workers, progress=progress,
                                                                desc=f"{obj} {approach} near the centre"))
        both = GraspDataset(**{f.name: np.concatenate([getattr(old, f.name), getattr(new, f.name)]) for f in fields(GraspDataset)})
        both.save(target / f"data_{approach}.npz")
        if progress:
            print(f"{obj} {approach}: {len(old)} + {len(new)} grasps ({both.stable.mean():.0%} stable) in {target}")
    _record_data_command(target / "models.json", f"python -m experiments.densify_data --object {obj} --extra {extra} "
                                                 f"--sigma {sigma} --seed {seed} --out {out}")
    return target


def _record_data_command(sidecar: Path, command: str) -> None:
    """Chain ``command`` onto the sidecar's ``data_command`` (the commands that made its data), which
    ``train_models --reuse-data`` keeps in the refitted models' sidecar."""
    import json

    from probgrasp.gp.training import data_command

    meta = json.loads(sidecar.read_text())
    meta["data_command"] = f"{data_command(sidecar)} && {command}"
    sidecar.write_text(json.dumps(meta, indent=2, sort_keys=True))


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", required=True, choices=("box", "cylinder", "mug"))
    parser.add_argument("--extra", type=positive_int, default=1200, help="grasps added per grasp type")
    parser.add_argument("--sigma", type=float, default=0.01, help="m, the spread of their x and y about the centre")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if not args.sigma > 0:
        parser.error(f"--sigma must be positive, got {args.sigma}")
    return densify(args.object, args.out, args.extra, args.sigma, args.seed, args.workers, progress=not args.quiet)


if __name__ == "__main__":
    main()
