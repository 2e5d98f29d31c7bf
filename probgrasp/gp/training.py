"""Simulate training grasps for one object and fit its learned models.

For each grasp type (side and top approaches, spread 0) ``train_object`` samples relative poses
``r = G^-1 * O`` from the documented training mixture (``probgrasp.gp.dataset``), simulates them
with ``GraspWorld`` in worker processes, keeps ``HELD_OUT_FRACTION`` aside, fits the GPs on the
rest and writes ``<dir>/<object>/``: ``data_<type>.npz`` (every simulated grasp), ``models.pt``
and its sidecar ``models.json`` (versions, seed, data sizes and hashes, hyperparameters, training
time, held-out metrics). For a user object (``probgrasp.sim.custom``) it then orders and extends
the object's canonical grasps with the directions whose simulated grasps held
(``probgrasp.planning.candidates.canonical_from_data``) and rewrites its ``object.json``.

``python -m experiments.train_models`` and ``probgrasp train`` are its command lines.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from probgrasp.gp.checkpoint import resave_models, save_models
from probgrasp.gp.dataset import CORE_FRACTION, CORE_SIGMA, POSITION_RANGE, GraspDataset, sample_relative_poses
from probgrasp.gp.metrics import accuracy_report
from probgrasp.gp.models import POSITION_SCALE, GraspTypeModels, LearnedGraspModels, TrainConfig, features
from probgrasp.gp.pose_offset import fit_offset_scale
from probgrasp.gp.tempering import estimate_far_temperature, estimate_temperature
from probgrasp.pose import Grasp, Pose2D
from probgrasp.stretch import STRETCH_OUTCOMES

GRASP_TYPES = ("side", "top")
HELD_OUT_FRACTION = 0.2


def library_versions() -> dict:
    """The versions of the libraries a simulated grasp, a fit or a belief depends on (recorded
    beside results: the last bits of their numerics can flip a planner's choice)."""
    names = ["probgrasp", "torch", "gpytorch", "linear_operator", "pyro-ppl", "pybullet", "numpy", "scipy"]
    versions = {name: metadata.version(name) for name in names}
    versions["python"] = platform.python_version()
    return versions


def simulate_dataset(obj, approach: str, num_grasps: int, seed: int, workers: int, progress: bool = True) -> GraspDataset:
    """``num_grasps`` grasps of type ``approach`` at relative poses drawn with ``seed``, on the
    object ``obj`` (a name or an ``ObjectSpec``; a spec travels to the worker processes as it is).

    The grasp sits at the world origin and the object at ``G * r``: physics on the flat table
    depends only on ``r`` (tested in ``tests/test_sim.py``).
    """
    from probgrasp.sim.objects import get_object
    from probgrasp.sim.parallel import simulate_many

    spec = get_object(obj)
    relative = sample_relative_poses(num_grasps, np.random.default_rng(seed))
    grasp = Grasp(0.0, 0.0, 0.0, approach=approach)
    jobs = [(grasp, tuple(grasp.pose.compose(Pose2D(*r)).as_tensor().tolist())) for r in relative]
    results = simulate_many(spec, jobs, workers=workers, progress=progress, desc=f"{spec.name} {approach}")
    return GraspDataset.from_results(relative, results)


def split(data: GraspDataset, seed: int) -> tuple[GraspDataset, GraspDataset]:
    order = np.random.default_rng(seed).permutation(len(data))
    cut = int(round(len(data) * (1 - HELD_OUT_FRACTION)))
    return data.subset(order[:cut]), data.subset(order[cut:])


def evaluate(models: GraspTypeModels, data: GraspDataset) -> dict:
    return accuracy_report(models.predict_flat(features(torch.as_tensor(data.relative), models.symmetry)), data)


def train_object(obj: str, out: Path, grasps: int = 2400, workers: int = 2, seed: int = 0, types: tuple[str, ...] = GRASP_TYPES,
                 config: TrainConfig = TrainConfig(), reuse_data: bool = False, progress: bool = True, command: str | None = None,
                 pose_offset: str | None = None, far_knee: float | None = None, far_by_outcome: bool = False,
                 unclamp_near: tuple[str, ...] = (), bridged: bool = False) -> Path:
    """Simulate (or, with ``reuse_data``, reload) the data of ``obj`` (a known object's name),
    fit its models and write them to ``out`` (``.../<object>/models.pt``); returns ``out``.
    ``config.symmetry`` is taken from the object; ``pose_offset``, ``far_knee``, ``far_by_outcome``
    and, for the types in ``unclamp_near``, ``unclamped_near``: see ``fit_temperature``;
    ``bridged``: see ``belief_settings``."""
    from probgrasp.sim.objects import OBJECTS, get_object

    spec = get_object(obj)  # unknown names fail here, listing the known ones
    config = dataclasses.replace(config, symmetry=spec.symmetry)
    for name, value in (("grasps", grasps), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    unknown = [t for t in types if t not in GRASP_TYPES]
    if unknown or not types:
        raise ValueError(f"types must be some of {', '.join(GRASP_TYPES)}, got {','.join(types) or 'none'}")
    out = Path(out)
    torch.manual_seed(seed)
    started = time.perf_counter()
    models, data_info, metrics, timings, datasets, tempering = {}, {}, {}, {}, {}, {}
    for k, approach in enumerate(types):
        data_file = out.parent / f"data_{approach}.npz"
        t0 = time.perf_counter()
        if reuse_data:
            if not data_file.is_file():
                raise FileNotFoundError(f"no stored data at {data_file} to reuse; train without reuse_data (--reuse-data) first")
            data = GraspDataset.load(data_file)
        else:
            data = simulate_dataset(spec, approach, grasps, seed + 1000 * k, workers, progress=progress)
            data.save(data_file)
        datasets[approach] = data
        t1 = time.perf_counter()
        train, held_out = split(data, seed + k)
        models[approach] = GraspTypeModels.fit(train, config, seed=seed + 10 * k, progress=progress)
        tempering[approach] = fit_temperature(models[approach], held_out, pose_offset, far_knee, far_by_outcome, approach in unclamp_near)
        t2 = time.perf_counter()
        metrics[approach] = evaluate(models[approach], held_out)
        data_info[approach] = {"file": data_file.name, "size": len(data), "train_size": len(train), "held_out_size": len(held_out),
                               "sha256": data.digest(), "stable_fraction": float(data.stable.mean()), "seed": seed + 1000 * k}
        timings[approach] = {"simulate_s": t1 - t0, "fit_s": t2 - t1}
        if progress:
            m = metrics[approach]
            print(f"{spec.name} {approach}: {len(data)} grasps ({data.stable.mean():.0%} stable); held-out shake AUC "
                  f"{m['shake_auc']:.3f}, joint 95% coverage {m['joint_coverage95']:.3f}, joint RMSE {m['joint_rmse']:.3f} rad, "
                  f"pad accuracy {m['pad_accuracy']:.3f} ({t1 - t0:.0f} s simulating, {t2 - t1:.0f} s fitting)")
    meta = {
        "versions": library_versions(),
        "seed": seed,
        "command": command or f"probgrasp train --object {spec.name} --grasps {grasps} --seed {seed}",
        "data": data_info,
        "sampling": {"position_range_m": POSITION_RANGE, "core_sigma_m": CORE_SIGMA, "core_fraction": CORE_FRACTION,
                     "theta": "uniform on (-pi, pi]"},
        "hyperparameters": {**config.__dict__, "position_scale_m": POSITION_SCALE, "kernel": "Matern 5/2 ARD",
                            "joints_likelihood": "Student-t", "classifiers": "Bernoulli probit",
                            "symmetry": config.symmetry},
        "training_time_s": time.perf_counter() - started,
        "timings_s": timings,
        "held_out_metrics": metrics,
        "tempering": tempering,
        **belief_settings(bridged),
    }
    if reuse_data and (made_by := data_command(out.with_suffix(".json"))):
        meta["data_command"] = made_by
    if spec.name not in OBJECTS and spec.canonical_grasps is not None:
        _refine_canonical(spec, datasets, out.parent)
    path = save_models(LearnedGraspModels(spec.name, models), out, meta)
    if progress:
        print(f"wrote {path} and {path.with_suffix('.json').name} in {meta['training_time_s']:.0f} s")
    return path


def belief_settings(bridged: bool) -> dict:
    """The sidecar's ``belief`` entry: the ``BeliefConfig`` settings the models' rates (and any
    stretch) were calibrated under, which a belief with the default config takes
    (``LearnedGraspModels.bridged``); empty for the default, unbridged belief."""
    return {"belief": {"bridging": True}} if bridged else {}


def set_belief_settings(meta: dict, bridged: bool) -> None:
    """Replace the sidecar ``meta``'s ``belief`` entry by ``belief_settings(bridged)``: rates or a
    stretch refitted are calibrated for the beliefs they were fitted on, not those of before."""
    meta.pop("belief", None)
    meta.update(belief_settings(bridged))


def unclamp_flags(unclamp_near: tuple[str, ...], bridged: bool) -> str:
    """The ``experiments.train_models`` flags of ``unclamp_near`` and ``bridged``."""
    return (f" --unclamp-near {','.join(unclamp_near)}" if unclamp_near else "") + (" --bridged" if bridged else "")


def data_command(sidecar: Path) -> str | None:
    """The commands that made the data a refit reuses: the old sidecar's ``data_command``
    (``experiments.densify_data`` writes one), else the command that trained it."""
    if not sidecar.is_file():
        return None
    old = json.loads(sidecar.read_text())
    return old.get("data_command", old.get("command"))


def fit_temperature(models: GraspTypeModels, held_out: GraspDataset, pose_offset: str | None = None, far_knee: float | None = None,
                    far_by_outcome: bool = False, unclamped_near: bool = False) -> dict:
    """Estimate the likelihood's learning rate on ``held_out`` grasps (``probgrasp.gp.tempering``),
    with ``pose_offset`` (a rule of ``probgrasp.gp.pose_offset.RULES``) after choosing by it the
    scale and knee of a pose offset shared by an attempt's readings on them (off by default:
    README; without it any offset the models had is removed), and store them in ``models``; returns the reports
    (for the sidecar: the offset's report carries the held-out NLPD with it, which the sidecar's
    ``held_out_metrics``, at the GPs' point predictions, do not). With ``far_knee`` (metres), a
    second rate for the touches whose likelihood peaks that far from the centre or farther
    (``estimate_far_temperature``; the peaks are the belief's own search, ``held_out_peaks``),
    with ``far_by_outcome`` one per outcome of the shake test; without it any far rate the models
    had is removed. ``unclamped_near``: the rate of the touches within the knee (all grasps without
    one) is the sandwich's even above 1 (``tempering.sandwich_temperature``), where by default it is
    clamped at 1."""
    if pose_offset:
        offset = fit_offset_scale(models, held_out, pose_offset)
    else:
        models.constants.pop("offset_scale", None)
        models.constants.pop("offset_knee", None)
    models.constants.pop("stretch", None)  # a coverage fit on top of these constants (experiments.stretch_by_coverage)
    for key in ("temperature_far", "temperature_knee"):
        models.constants.pop(key, None)
    models.refresh()
    if far_knee is None:
        report = estimate_temperature(models, held_out, unclamped_near)
    else:
        report = estimate_far_temperature(models, held_out, held_out_peaks(models, held_out), far_knee, far_by_outcome, unclamped_near)
        models.constants["temperature_far"] = torch.tensor(report["temperature_far"], dtype=torch.float64)
        models.constants["temperature_knee"] = torch.tensor(float(far_knee), dtype=torch.float64)
    if pose_offset:
        report["offset"] = offset
    models.constants["temperature"] = torch.tensor(report["temperature"], dtype=torch.float64)
    models.refresh()
    return report


def held_out_peaks(models: GraspTypeModels, data: GraspDataset) -> torch.Tensor:
    """``(n, 3)``: where each grasp's likelihood under one type's ``models`` peaks
    (``probgrasp.model.readings_peak``, the search the belief makes), NaN for the grasps that
    touched nothing."""
    from probgrasp import model as gm

    approach = "held_out"  # the type's name inside a one-type wrapper; the search does not read it
    wrapped = LearnedGraspModels("held_out", {approach: models})
    readings = data.readings()
    peaks = torch.full((len(data), 3), float("nan"), dtype=torch.float64)
    for i in np.flatnonzero(data.pads.any(1)):
        peaks[i] = gm.readings_peak(wrapped, approach, readings.map(lambda t: t[i]))
    return peaks


def far_rates(report: dict) -> str:
    """The far rate of a ``tempering`` report (``estimate_far_temperature``), or its rates per outcome, in words."""
    if "far_grasps_by_outcome" not in report:
        return f"{report['temperature_far']:.3f} (unclamped {report['unclamped_far']:.3f})"
    return ", ".join(f"{outcome} {rate:.3f} (unclamped {raw:.3f}, {n} grasps)" for outcome, rate, raw, n in
                     zip(STRETCH_OUTCOMES, report["temperature_far"], report["unclamped_far"], report["far_grasps_by_outcome"]))


def refit_constants(path: Path, progress: bool = True, pose_offset: str | None = None, far_knee: float | None = None,
                    far_by_outcome: bool = False, unclamp_near: tuple[str, ...] = (), bridged: bool = False) -> Path:
    """Re-estimate the readings' noise shape and residual coupling
    (``GraspTypeModels.fit_noise_shape``, ``fit_correlations``, on the stored training split) and the likelihood's learning rate (``fit_temperature``, on the
    held-out split) of the checkpoint at ``path``, leaving the GPs as they are (a minute, where a
    refit of the GPs takes many); rewrites the checkpoint and its sidecar. ``unclamp_near``,
    ``bridged``: as ``train_object``'s."""
    from probgrasp.gp.checkpoint import load_models

    path = Path(path)
    models = load_models(path)
    meta = dict(models.metadata)
    seed = int(meta.get("seed", 0))
    meta["tempering"] = {}
    for k, (approach, type_models) in enumerate(models.types.items()):
        data = GraspDataset.load(path.parent / meta["data"][approach]["file"])
        train, held_out = split(data, seed + k)  # the split train_object fitted on
        type_models.fit_noise_shape(train)
        type_models.fit_correlations(train)
        meta["tempering"][approach] = fit_temperature(type_models, held_out, pose_offset, far_knee, far_by_outcome, approach in unclamp_near)
        if progress:
            t = meta["tempering"][approach]
            o = t.get("offset")
            knee = f"knee {o['offset_knee_m'] * 1e2:.0f} cm" if o is not None and o["offset_knee_m"] > 0 else "no knee"
            offset = "" if o is None else (f"pose offset {o['offset_scale_m'][0] * 1e3:.0f}, {o['offset_scale_m'][1] * 1e3:.0f} mm, {knee} "
                                           f"(held-out NLPD {o['nlpd_without']:.3f} -> {o['nlpd']:.3f}); ")
            print(f"{models.object_name} {approach}: noise shape and coupling refit on {len(train)} grasps; {offset}"
                  f"learning rate {t['temperature']:.3f} (unclamped {t['unclamped']:.3f}, 95% {t['unclamped_ci95'][0]:.2f}-{t['unclamped_ci95'][1]:.2f}) on {len(held_out) - t.get('far_grasps', 0)} held-out grasps"
                  + ("" if far_knee is None else f", {far_rates(t)} on the other {t['far_grasps']}, "
                                                 f"touches peaking {far_knee * 1e2:g} cm or more from the centre"))
    meta["constants_command"] = (f"python -m experiments.train_models --object {models.object_name} --refit-constants"
                                 + (f" --pose-offset {pose_offset}" if pose_offset else "") + (f" --far-knee {far_knee:g}" if far_knee is not None else "")
                                 + (" --far-by-outcome" if far_by_outcome else "") + unclamp_flags(unclamp_near, bridged))
    set_belief_settings(meta, bridged)
    meta.pop("coupling_command", None)
    meta.pop("rate_command", None)  # the rates are the sandwich's again (experiments.rate_by_coverage sets others)
    meta.pop("stretch_command", None)  # and nothing is stretched (experiments.stretch_by_coverage)
    return resave_models(models, path, meta)


def _refine_canonical(spec, datasets: dict[str, GraspDataset], directory: Path) -> None:
    """Reorder and extend a user object's canonical grasps from its simulated data; rewrite
    ``object.json`` (the canonical grasps are planning hints, outside the object fingerprint)."""
    from probgrasp.planning.candidates import canonical_from_axes, canonical_from_data
    from probgrasp.sim.objects import OBJECT_SIDECAR, register_object, write_object

    sidecar = Path(directory) / OBJECT_SIDECAR
    source = json.loads(sidecar.read_text()).get("source", {}) if sidecar.is_file() else {}
    # From the principal axes again, so that retraining does not pile up extra directions.
    base = canonical_from_axes(source["principal_axis"]) if "principal_axis" in source else list(spec.canonical_grasps)
    canonical = canonical_from_data(base, {t: d.relative for t, d in datasets.items()}, {t: d.stable for t, d in datasets.items()})
    refined = dataclasses.replace(spec, canonical_grasps=tuple(canonical))
    write_object(refined, directory, {**source, "canonical_grasps": "principal axes, ordered and extended by stable training grasps"})
    register_object(refined)
