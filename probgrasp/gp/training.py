"""Fitting one object's learned models from simulated grasp data, and their held-out accuracy.

``fit_models`` splits each grasp type's data into a training part and a held-out part
(``HELD_OUT_FRACTION``, seeded) and fits the type's GPs on the first (``GraspTypeModels.fit``).
Simulating the data, the held-out accuracy (``probgrasp.accuracy``) and everything fitted on
episodes belong to the recipe (``probgrasp.recipe``).
"""

from __future__ import annotations

import contextlib
import platform
import time
from importlib import metadata

import numpy as np
import torch

from probgrasp.gp.dataset import GraspDataset
from probgrasp.gp.models import GraspTypeModels, LearnedGraspModels, TrainConfig

HELD_OUT_FRACTION = 0.2


def library_versions() -> dict:
    """The versions of the libraries a simulated grasp, a fit or a belief depends on (recorded
    beside results: the last bits of their numerics can flip a planner's choice)."""
    names = ["probgrasp", "torch", "gpytorch", "linear_operator", "pyro-ppl", "pybullet", "mujoco", "numpy", "scipy"]
    versions = {}
    for name in names:
        with contextlib.suppress(metadata.PackageNotFoundError):  # a simulator that is not installed
            versions[name] = metadata.version(name)
    versions["python"] = platform.python_version()
    return versions


def split(data: GraspDataset, seed: int) -> tuple[GraspDataset, GraspDataset]:
    """The training and held-out parts of ``data`` (a seeded permutation; ``HELD_OUT_FRACTION`` held out)."""
    order = np.random.default_rng(seed).permutation(len(data))
    cut = int(round(len(data) * (1 - HELD_OUT_FRACTION)))
    return data.subset(order[:cut]), data.subset(order[cut:])


def fit_models(object_name: str, datasets: dict[str, GraspDataset], config: TrainConfig, seed: int = 0,
               progress: bool = True) -> tuple[LearnedGraspModels, dict]:
    """The models of ``object_name`` fitted on ``datasets`` (``{grasp type: data}``): per type the
    training part (``split`` with ``seed + k``), GPs seeded with ``seed + 10 k``. Returns the models
    and, per type, the data sizes, the held-out part and the fit time."""
    torch.manual_seed(seed)
    types, report = {}, {}
    for k, (kind, data) in enumerate(datasets.items()):
        started = time.perf_counter()
        train, held_out = split(data, seed + k)
        types[kind] = GraspTypeModels.fit(train, config, seed=seed + 10 * k, progress=progress)
        report[kind] = {"size": len(data), "train_size": len(train), "held_out_size": len(held_out), "sha256": data.digest(),
                        "stable_fraction": float(data.stable.mean()), "held_out": held_out, "fit_s": time.perf_counter() - started}
    return LearnedGraspModels(object_name, types), report
