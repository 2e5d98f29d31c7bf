"""Build one object's models from its recipe, end to end.

Stages (each writes its files into ``MODELS_DIR/<object>/`` atomically before the next starts):

1. **data**: round 1, ``data.grasps`` simulated grasps per type at relative poses from the
   training mixture (``data_<type>.npz``);
2. **models**: the GPs fitted on round 1 (``models.pt``, sidecar ``models.json``);
3. **planned**: episodes under the recipe's planners with those models; their attempts, at the
   relative poses beliefs chose, are round 2 of the data (``planned_<type>.npz``);
4. **models** again, on both rounds (the shipped checkpoint);
5. **fit**: episodes with the final models; on them the likelihood's calibration record is fitted
   (shared error and rate per type, ``probgrasp.recipe.shared_error``: ``likelihood.json``);
6. **report**: episodes on poses and seeds no fit saw, with the final models and their
   calibration; coverage of the 50% and 90% intervals of x, y and theta after each attempt
   with binomial intervals (``calibration_report.json`` and ``.md``, ``rank_histograms.png``).

Every grasp is made in the recipe's ``world`` (``pybullet`` or ``mujoco``), which the sidecar records
(``world``): models are per world. The recipe's text and hash go into the sidecar and the
calibration record; the same recipe gives the same files (every stage is seeded by the recipe alone).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from probgrasp.accuracy import accuracy_report
from probgrasp.coverage import band_summary, coverage_rows, markdown, plot
from probgrasp.gp.checkpoint import save_models, sidecar_path
from probgrasp.gp.dataset import APPROACH_STOPS, CORE_FRACTION, CORE_SIGMA, POSITION_RANGE, GraspDataset, sample_relative_poses
from probgrasp.gp.models import POSITION_SCALE, TrainConfig, features
from probgrasp.gp.prediction import Readings
from probgrasp.gp.training import fit_models, library_versions
from probgrasp.io import atomic_write, write_json
from probgrasp.likelihood import CALIBRATION_FILE
from probgrasp.pose import Grasp, Pose2D
from probgrasp.recipe.shared_error import Episode, fit_calibration
from probgrasp.recipe.spec import Recipe, RoundSpec
from probgrasp.runner import Trial, check_sweep_world, derive_seed, in_world, run_trials, simulate_grasps

REPORT_FILE = "calibration_report.json"


def simulate_dataset(obj, approach: str, num_grasps: int, seed: int, workers: int, progress: bool = True,
                     world: str = "pybullet") -> GraspDataset:
    """``num_grasps`` grasps of type ``approach`` at relative poses drawn with ``seed`` from the
    training mixture, on the object ``obj`` (a name or an ``ObjectSpec``), simulated in ``world``
    (``"pybullet"`` or ``"mujoco"``). The grasp sits at the world origin and the object at
    ``G * r``: physics on the flat table depends only on ``r`` (tested in ``tests/test_sim.py``)."""
    from probgrasp.sim.objects import get_object

    spec = get_object(obj)
    relative = sample_relative_poses(num_grasps, np.random.default_rng(seed))
    grasp = Grasp(0.0, 0.0, 0.0, approach=approach)
    jobs = [(grasp, tuple(grasp.pose.compose(Pose2D(*r)).as_tensor().tolist())) for r in relative]
    results = simulate_grasps(spec, jobs, workers=workers, progress=progress, desc=f"{spec.name} {approach}", world=world)
    return GraspDataset.from_results(relative, results)


def stored_round_one(path: Path, num_grasps: int, seed: int) -> GraspDataset | None:
    """The stored simulation of round 1 at ``path`` if its first ``num_grasps`` grasps were made at
    exactly the relative poses this recipe draws (the simulator is deterministic given them, so
    simulating again would give the same readings); ``None`` otherwise."""
    if not path.is_file():
        return None
    data = GraspDataset.load(path)
    wanted = sample_relative_poses(num_grasps, np.random.default_rng(seed))
    if len(data) < num_grasps or not np.array_equal(data.relative[:num_grasps], wanted):
        return None
    return data.subset(np.arange(num_grasps))


def stored_world(directory: Path) -> str | None:
    """The world of the recipe an object's directory was last built with (its ``recipe.toml``;
    ``"pybullet"`` for one that names none), or None without a readable one."""
    import tomllib

    try:
        return tomllib.loads((Path(directory) / "recipe.toml").read_text()).get("world", "pybullet")
    except (OSError, tomllib.TOMLDecodeError):
        return None


def round_trials(recipe: Recipe, spec: RoundSpec, stage: str, models_dir: Path) -> list[Trial]:
    """The episodes of a round: ``spec.episodes`` per planner and level, every attempt made, the
    belief's CDF at the truth recorded, in the recipe's world; true poses and seeds from the
    round's seed alone."""
    e = recipe.episodes
    return [Trial(object=recipe.object, uncertainty=level, method=method, trial=i,
                  seed=derive_seed(spec.seed, stage, recipe.object, level, method, i), pose_seed=derive_seed(spec.seed, stage, recipe.object, level, i),
                  attempts=e.attempts, num_particles=e.particles, num_grasps=e.candidates, num_samples=e.readings, stop_on_success=False,
                  calibration=True, models_dir=str(models_dir), world=recipe.world)
            for level in spec.uncertainty for method in spec.planners for i in range(spec.episodes)]


def attempts_of(episode: dict) -> list[tuple[Grasp, Readings]]:
    """``(Grasp, Readings)`` of every attempt of an episode dict (``Episode.to_dict``)."""
    return [(Grasp.from_dict(a["grasp"]), Readings(torch.tensor(a["joint_angles"], dtype=torch.float64),
                                                    torch.tensor([float(p) for p in a["pad_contacts"]], dtype=torch.float64),
                                                    torch.tensor(a["approach_shortfall"], dtype=torch.float64),
                                                    torch.tensor(float(a["stable"]), dtype=torch.float64)))
            for a in episode["attempts"]]


def episodes_for_fit(episodes: list[dict]) -> list[Episode]:
    return [Episode(torch.tensor(e["true_pose"], dtype=torch.float64), attempts_of(e)) for e in episodes]


def planned_datasets(episodes: list[dict], types: tuple[str, ...]) -> dict[str, GraspDataset]:
    """The episodes' attempts as training grasps, per type: the relative pose at the truth
    ``G^-1 * O`` and what the hand sensed."""
    rows: dict[str, list] = {t: [] for t in types}
    for ep in episodes:
        truth = Pose2D(*ep["true_pose"])
        for a in ep["attempts"]:
            grasp = Grasp.from_dict(a["grasp"])
            if grasp.approach in rows:
                rows[grasp.approach].append((grasp.relative(truth).as_tensor().tolist(), a, ep["true_pose"]))
    out = {}
    for kind, items in rows.items():
        if not items:
            continue
        out[kind] = GraspDataset(
            relative=np.array([r for r, _, _ in items], dtype=np.float64),
            joint_angles=np.array([a["joint_angles"] for _, a, _ in items], dtype=np.float64),
            pads=np.array([[float(p) for p in a["pad_contacts"]] for _, a, _ in items], dtype=np.float64),
            stable=np.array([float(a["stable"]) for _, a, _ in items], dtype=np.float64),
            epsilon=np.array([a["epsilon"] for _, a, _ in items], dtype=np.float64),
            approach_shortfall=np.array([a["approach_shortfall"] for _, a, _ in items], dtype=np.float64),
            approach_stop=np.array([APPROACH_STOPS.index(a["approach_stop"]) for _, a, _ in items], dtype=np.int64),
            displacement=np.array([np.array(a["object_pose_after"]) - np.array(truth) for _, a, truth in items], dtype=np.float64))
    return out


def _concat(a: GraspDataset, b: GraspDataset | None) -> GraspDataset:
    if b is None:
        return a
    return GraspDataset(**{f.name: np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in dataclasses.fields(GraspDataset)})


def _held_out_metrics(models, report: dict) -> dict:
    out = {}
    for kind, m in models.types.items():
        held_out = report[kind].pop("held_out")
        out[kind] = accuracy_report(m.predict_flat(features(torch.as_tensor(held_out.relative), m.symmetry)), held_out)
    return out


class Builder:
    """One recipe's build into ``models_dir``, stage by stage (``run``)."""

    def __init__(self, recipe: Recipe, models_dir, workers: int = 2, progress: bool = True):
        self.recipe, self.models_dir, self.workers, self.progress = recipe, Path(models_dir), workers, progress
        self.out = self.models_dir / recipe.object
        self.timings: dict[str, float] = {}

    def say(self, text: str) -> None:
        if self.progress:
            print(f"[{self.recipe.object}] {text}", flush=True)

    def _timed(self, name: str, fn, *args):
        started = time.perf_counter()
        value = fn(*args)
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - started
        return value

    def _episodes(self, spec: RoundSpec, stage: str) -> list[dict]:
        trials = round_trials(self.recipe, spec, stage, self.models_dir)
        self.say(f"{stage}: {len(trials)} episodes of {self.recipe.episodes.attempts} attempts ({', '.join(spec.planners)}; "
                 f"{', '.join(spec.uncertainty)} uncertainty), seed {spec.seed}")
        return run_trials(trials, workers=self.workers, progress=self.progress)

    def _fit(self, datasets: dict[str, GraspDataset], stage: str):
        from probgrasp.sim.objects import get_object

        r = self.recipe.models
        config = TrainConfig(num_inducing=r.num_inducing, iterations=r.iterations, lr=r.lr, symmetry=get_object(self.recipe.object).symmetry)
        self.say(f"{stage}: fitting the GPs of {', '.join(datasets)} on {', '.join(str(len(d)) for d in datasets.values())} grasps")
        models, report = fit_models(self.recipe.object, datasets, config, seed=r.seed, progress=self.progress)
        metrics = _held_out_metrics(models, report)
        for kind, m in metrics.items():
            self.say(f"  {kind}: held-out shake AUC {m['shake_auc']:.3f}, joint 95% coverage {m['joint_coverage95']:.3f}, "
                     f"NLPD {m['nlpd']:.2f} nats per grasp")
        return models, report, metrics, config

    def _save(self, models, report: dict, metrics: dict, config: TrainConfig, stage: str) -> Path:
        meta = {"versions": library_versions(), "seed": self.recipe.models.seed, "stage": stage, "world": self.recipe.world,
                "recipe": {"sha256": self.recipe.sha256, "object": self.recipe.object, **self.recipe.to_dict()},
                "command": f"probgrasp build-models {self.out / 'recipe.toml'}",
                "data": report, "sampling": {"position_range_m": POSITION_RANGE, "core_sigma_m": CORE_SIGMA, "core_fraction": CORE_FRACTION,
                                             "theta": "uniform on (-pi, pi]"},
                "hyperparameters": {**dataclasses.asdict(config), "position_scale_m": POSITION_SCALE, "kernel": "Matern 5/2 ARD",
                                    "continuous_readings": "warped Gaussian", "classifiers": "Bernoulli probit"},
                "held_out_metrics": metrics, "timings_s": dict(self.timings)}
        return save_models(models, self.out / "models.pt", meta)

    def run(self) -> Path:
        """Every stage; returns the checkpoint's path."""
        from probgrasp.sim.objects import OBJECTS, get_object

        from probgrasp.sim.worlds import parse_world

        recipe = self.recipe
        parse_world(recipe.world)  # mujoco without its package: said before anything is written
        spec = get_object(recipe.object, models_dir=self.models_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        # Grasps stored by a build in another world are not this recipe's (the recipe.toml is written before any data).
        reuse = stored_world(self.out) == recipe.world
        atomic_write(self.out / "recipe.toml", recipe.text)
        for stale in (CALIBRATION_FILE, REPORT_FILE):  # fitted for earlier models
            (self.out / stale).unlink(missing_ok=True)
        started = time.perf_counter()
        mixture = {}
        for k, kind in enumerate(recipe.models.types):
            path, seed = self.out / f"data_{kind}.npz", recipe.data.seed + 1000 * k
            stored = stored_round_one(path, recipe.data.grasps, seed) if reuse else None
            if stored is not None:
                self.say(f"round 1 {kind}: reusing the {len(stored)} grasps stored in {path.name} (simulated at this recipe's poses "
                         f"in {recipe.world})")
                mixture[kind] = stored
            else:
                mixture[kind] = self._timed("data", simulate_dataset, spec, kind, recipe.data.grasps, seed, self.workers, self.progress,
                                            recipe.world)
            mixture[kind].save(path)
        models, report, metrics, config = self._timed("fit_round1", self._fit, mixture, "round 1")
        self._save(models, report, metrics, config, "round 1")
        planned_runs = self._timed("planned", self._episodes, recipe.planned, "planned")
        planned = planned_datasets(planned_runs, recipe.models.types)
        for kind in recipe.models.types:  # a type no planner chose this time leaves no stale file of an earlier build
            if kind in planned:
                planned[kind].save(self.out / f"planned_{kind}.npz")
            else:
                (self.out / f"planned_{kind}.npz").unlink(missing_ok=True)
        both = {kind: _concat(mixture[kind], planned.get(kind)) for kind in recipe.models.types}
        models, report, metrics, config = self._timed("fit_round2", self._fit, both, "round 2")
        if spec.name not in OBJECTS and spec.canonical_grasps is not None:
            _refine_canonical(spec, both, self.out)
        path = self._save(models, report, metrics, config, "round 2")
        fit_runs = self._timed("fit_episodes", self._episodes, recipe.fit, "fit")
        calibration, fit_report = self._timed("fit_calibration", fit_calibration, models, episodes_for_fit(fit_runs), recipe.fit.seed,
                                              lambda kind, rep: self.say(_fit_line(kind, rep)))
        sha = json.loads(sidecar_path(path).read_text())["checkpoint_sha256"]
        calibration = dataclasses.replace(calibration, checkpoint_sha256=sha, recipe_sha256=recipe.sha256,
                                          fit={"seed": recipe.fit.seed, "episodes": len(fit_runs), "planners": list(recipe.fit.planners),
                                               "uncertainty": list(recipe.fit.uncertainty), "types": fit_report})
        calibration.save(self.out / CALIBRATION_FILE)
        report_runs = self._timed("report", self._episodes, recipe.report, "report")
        self.timings["total"] = time.perf_counter() - started
        write_report(self.out, recipe, report_runs, self.timings)
        self.say(f"done in {self.timings['total'] / 60:.1f} min: {path}")
        return path


def _fit_line(kind: str, rep: dict) -> str:
    s, r = rep["shared_error"], rep["rate"]
    rate = "rate 1 (no sandwich: too few episodes)" if r["sandwich"] is None else (
        f"rate {r['rate']:.2f} (sandwich {r['sandwich']:.2f}, 95% {r['interval'][0]:.2f}-{r['interval'][1]:.2f}, {r['episodes']} episodes)")
    return (f"fit {kind}: shared error {s['share']:.2f} over {s['lengthscale'][0] * 1e3:.0f} mm / {s['lengthscale'][2]:.2f} rad "
            f"(log score {s['log_score']:.1f} vs {s['log_score_independent']:.1f} independent, {s['episodes']} episodes); {rate}")


def write_report(out: Path, recipe: Recipe, episodes: list[dict], timings: dict, world: str | None = None) -> dict:
    """The calibration report of ``episodes`` (``REPORT_FILE``, its markdown and rank histograms),
    made in ``world`` (default: the recipe's)."""
    rows = coverage_rows(episodes)
    report = {"object": recipe.object, "recipe_sha256": recipe.sha256, "world": recipe.world if world is None else world, "seed": recipe.report.seed, "planners": list(recipe.report.planners),
              "uncertainty": list(recipe.report.uncertainty), "episodes": len(episodes), "rows": [{k: v for k, v in r.items() if k != "pit"} for r in rows],
              "bands": band_summary(rows), "timings_s": timings, "versions": library_versions(),
              "rerun": f"probgrasp calibrate {recipe.object} --seed SEED (another seed than the recipe's {recipe.report.seed})"}
    write_json(out / REPORT_FILE, report)
    atomic_write(out / "calibration_report.md", f"# Calibration report: {recipe.object}\n\n{len(episodes)} episodes, seed {recipe.report.seed}\n\n"
                 + markdown(rows))
    plot(rows, out / "rank_histograms.png")
    return report


def _refine_canonical(spec, datasets: dict[str, GraspDataset], directory: Path) -> None:
    """Reorder and extend a user object's canonical grasps from its simulated data; rewrite
    ``object.json`` (the canonical grasps are planning hints, outside the object fingerprint)."""
    from probgrasp.canonical import canonical_from_axes, canonical_from_data
    from probgrasp.sim.objects import OBJECT_SIDECAR, register_object, write_object

    sidecar = Path(directory) / OBJECT_SIDECAR
    source = json.loads(sidecar.read_text()).get("source", {}) if sidecar.is_file() else {}
    # From the principal axes again, so that rebuilding does not pile up extra directions.
    base = canonical_from_axes(source["principal_axis"]) if "principal_axis" in source else list(spec.canonical_grasps)
    canonical = canonical_from_data(base, {t: d.relative for t, d in datasets.items()}, {t: d.stable for t, d in datasets.items()})
    refined = dataclasses.replace(spec, canonical_grasps=tuple(canonical))
    write_object(refined, directory, {**source, "canonical_grasps": "principal axes, ordered and extended by stable training grasps"})
    register_object(refined)


def build(recipe: Recipe, models_dir, workers: int = 2, progress: bool = True) -> Path:
    """Build ``recipe``'s object into ``models_dir/<object>/``; returns the checkpoint's path."""
    return Builder(recipe, models_dir, workers, progress).run()


def rerun_report(object_name: str, models_dir, seed: int, out, episodes: int | None = None, workers: int = 2, progress: bool = True,
                 world: str | None = None, save_attempts=None) -> Path:
    """The calibration report of ``object_name``'s models (from ``models_dir`` first, then the
    shipped ones) rerun with the report round of their recipe on another ``seed`` (and ``episodes``
    per planner and level, if given); writes ``out/<object>/calibration_report.json``. The
    episodes are made in ``world`` (default: the recipe's; ``replay:DIR`` replays each trial's
    file of a run that had ``save_attempts=DIR``: ``probgrasp.runner.in_world``)."""
    from probgrasp.gp.checkpoint import checkpoint_path
    from probgrasp.recipe.spec import parse

    directory = checkpoint_path(object_name, models_dir).parent
    if not (directory / "recipe.toml").is_file():
        raise FileNotFoundError(f"{directory} has no recipe.toml: build the models with `probgrasp build-models` first")
    recipe = parse((directory / "recipe.toml").read_text(), str(directory / "recipe.toml"))
    spec = dataclasses.replace(recipe.report, seed=seed, episodes=episodes or recipe.report.episodes)
    if seed in (recipe.planned.seed, recipe.fit.seed):
        raise ValueError(f"seed {seed} is one of the recipe's fit seeds ({recipe.planned.seed}, {recipe.fit.seed}); a report needs poses no fit saw")
    world = recipe.world if world is None else world
    trials = in_world(round_trials(recipe, spec, "report", directory.parent), world, save_attempts)
    check_sweep_world(world, trials)
    started = time.perf_counter()
    runs = run_trials(trials, workers=workers, progress=progress)
    target = Path(out) / object_name
    write_report(target, dataclasses.replace(recipe, report=spec), runs, {"report": time.perf_counter() - started}, world=world)
    if progress:
        print((target / "calibration_report.md").read_text())
    return target / REPORT_FILE
