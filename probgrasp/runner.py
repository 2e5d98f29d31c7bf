"""The one runtime of sweeps: episodes (``run_trials``, worker processes or Ray tasks) and
simulated grasps (``simulate_grasps``, one world per worker), both on ``map_jobs``.

Every trial is self-contained: its seed fixes the true pose, the belief, the planner and the
simulator, and it runs with one torch thread, so a sweep gives the same results on every
backend and worker count. Each worker process loads an object's models once (``_likelihood``).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import threading
import warnings
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm.auto import tqdm

from probgrasp.sim.installed import DEFAULT_WORLD

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Trial:
    """One episode of a sweep. ``method`` is a method spec (``probgrasp.planning.parse_method``);
    ``seed`` is the trial's own; ``pose_seed`` draws the true pose, shared by every method on the
    same (object, uncertainty, trial)."""

    object: str
    uncertainty: str
    method: str
    trial: int
    seed: int
    pose_seed: int
    attempts: int
    num_particles: int = 1000
    num_grasps: int = 200
    num_samples: int = 16
    motion: str = "static"
    recording: str | None = None
    stop_on_success: bool = True  # False: every attempt is made (calibration, the recipe's episodes)
    calibration: bool = False  # record the belief's CDF at the truth after each attempt
    models_dir: str | None = None  # where the object's models are read from first (a recipe's staging directory)
    # The identity's candidates: the prior is uniform over these objects with the uncertainty's
    # pose prior (``probgrasp.priors.unknown_object``); ``object`` is the one really there.
    objects: tuple[str, ...] | None = None
    # Where the grasps are made (``probgrasp.sim.worlds``): ``pybullet``, ``mujoco`` or ``replay:FILE``
    # (a sweep's ``replay:DIR`` gives each trial its own file: ``in_world``).
    world: str = DEFAULT_WORLD
    save_attempts: str | None = None  # a file to write the episode's attempts to, for a replay

    @property
    def attempts_file(self) -> str:
        """The name of this trial's attempts file in a sweep's directory of them (``in_world``):
        ``<object>_<uncertainty>_<method>_<trial>.jsonl``, unique within a study or a calibration."""
        return f"{self.object}_{self.uncertainty}_{self.method}_{self.trial}.jsonl"


def in_world(trials: list[Trial], world: str = DEFAULT_WORLD, save_attempts=None) -> list[Trial]:
    """``trials`` made in the sweep's ``world``: ``pybullet`` or ``mujoco`` as it is, ``replay:DIR``
    each trial replaying ``DIR/<trial.attempts_file>``; with a ``save_attempts`` directory, each
    trial writes its attempts to ``save_attempts/<trial.attempts_file>`` (the file a replay of
    that trial reads). The world's kind and a replay's files are not checked here (``check_sweep_world``)."""
    import dataclasses

    kind, colon, rest = world.partition(":")
    out = []
    for t in trials:
        spec = f"replay:{Path(rest) / t.attempts_file}" if kind == "replay" and colon else world
        saved = None if save_attempts is None else str(Path(save_attempts) / t.attempts_file)
        out.append(dataclasses.replace(t, world=spec, save_attempts=saved))
    return out


def check_sweep_world(spec: str, trials: list[Trial] | None = None) -> str:
    """A sweep's world spec, returned as given: ``pybullet``, ``mujoco`` (with the mujoco package)
    or ``replay:DIR``, a directory holding every trial's attempts file (``Trial.attempts_file``;
    checked for ``trials``, if given). ``ValueError``, ``FileNotFoundError`` or
    ``ModuleNotFoundError`` naming the problem otherwise."""
    from probgrasp.sim.worlds import WORLD_SPECS, parse_world

    kind, colon, rest = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    if kind != "replay":
        parse_world(spec)
        return spec
    if not rest:
        raise ValueError(f"world {spec!r}: a sweep's replay needs the directory of its trials' attempts files, replay:DIR")
    directory = Path(rest)
    if not directory.is_dir():
        raise FileNotFoundError(f"world {spec!r}: no directory at {directory} (a sweep replays a directory of attempts files, one per "
                                f"trial, as --save-attempts DIR writes them; known worlds: {WORLD_SPECS})")
    missing = [t.attempts_file for t in trials or () if not (directory / t.attempts_file).is_file()]
    if missing:
        raise FileNotFoundError(f"world {spec!r}: {len(missing)} of the {len(trials)} trials have no attempts file in {directory} "
                                f"(first: {missing[0]}); record them with --save-attempts {directory} and the same settings")
    return spec


def derive_seed(*parts) -> int:
    """A stable 31-bit seed from any parts (crc32 of their text)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


_LOADED: dict = {}


def _likelihood(object_name: str, models_dir: str | None = None):
    """The object's likelihood (models from ``models_dir`` first, then the shipped ones), loaded
    once per process and checkpoint: loading and the first predictions' set-up cost more than a
    quick episode (they hold no episode state)."""
    from probgrasp.belief import as_likelihood
    from probgrasp.gp.checkpoint import checkpoint_path, load_models

    path = checkpoint_path(object_name, models_dir)
    stamp = path.stat().st_mtime_ns if path.exists() else None
    calibration = path.parent / "likelihood.json"
    key = (object_name, str(path), stamp, calibration.stat().st_mtime_ns if calibration.exists() else None)
    if key not in _LOADED:
        _LOADED[key] = as_likelihood(load_models(object_name, models_dir=models_dir))
    return _LOADED[key]


def _object_likelihood(objects: tuple[str, ...], models_dir: str | None = None):
    """The identity's likelihood over ``objects``, from the per-object cache."""
    from probgrasp.identity import ObjectLikelihood

    return ObjectLikelihood([_likelihood(name, models_dir) for name in objects])


def run_trial(trial: Trial) -> dict:
    """Run one trial; returns its episode dict with the trial's settings."""
    import torch

    from probgrasp import model as gm
    from probgrasp.episode import ModelsWorldWarning, run_episode
    from probgrasp.planning.planners import parse_method
    from probgrasp.priors import get_prior, unknown_object

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        prior = get_prior(trial.uncertainty)
        drawn = gm.sample_prior(prior, 1, seed=trial.pose_seed)
        true_pose = [float(drawn[k][0]) for k in ("x", "y", "theta")]
        if trial.objects:
            prior, models = unknown_object(list(trial.objects), pose=prior), _object_likelihood(trial.objects, trial.models_dir)
        else:
            models = _likelihood(trial.object, trial.models_dir)
        # The sweep's sizes, unless the method's spec sets its own (``lookahead@num_samples=4``).
        sizes = {"num_grasps": trial.num_grasps, "num_samples": trial.num_samples}
        spec_options = parse_method(trial.method)[1]
        with warnings.catch_warnings():
            # The sweep said it once, before its trials ran (``run_trials``): not again in every trial.
            warnings.simplefilter("ignore", ModelsWorldWarning)
            episode = run_episode(prior, trial.object, trial.method, true_pose=true_pose, attempts=trial.attempts, seed=trial.seed,
                                  recording=trial.recording, motion=trial.motion, num_particles=trial.num_particles,
                                  planner_options={k: v for k, v in sizes.items() if k not in spec_options},
                                  models=models, models_dir=trial.models_dir, stop_on_success=trial.stop_on_success,
                                  calibration=trial.calibration, world=trial.world, save_attempts=trial.save_attempts)
    finally:
        torch.set_num_threads(threads)
    return {"trial": asdict(trial), **episode.to_dict()}


def _exit_on_signal(signum, frame) -> None:
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def sigterm_as_exit():
    """While active, SIGTERM (a ``kill``, a scheduler stopping the job) raises ``SystemExit``
    like Ctrl-C raises ``KeyboardInterrupt``, so cleanup runs: an episode's recorder drops its
    partial file. Only the main thread can take signals; elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies (a SIGKILLed sweep leaves no worker
    running, and none renames a recording into place after the run is gone)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:  # the parent died before the request took effect
        raise SystemExit(128 + signal.SIGTERM)


def _init_worker(initializer=None, initargs: tuple = ()) -> None:
    import torch

    torch.set_num_threads(1)
    # The pool terminates its workers with SIGTERM (when the sweep fails or is killed), and so
    # does the kernel when the sweep's process dies.
    signal.signal(signal.SIGTERM, _exit_on_signal)
    _die_with_parent()
    if initializer is not None:
        initializer(*initargs)


def _call(item: tuple) -> tuple[int, object]:
    fn, index, job = item
    return index, fn(job)


def map_jobs(fn, jobs: Sequence, workers: int = 1, desc: str = "jobs", unit: str = "job", progress: bool = True,
             initializer=None, initargs: tuple = (), chunksize: int = 1, on_result=None) -> list:
    """``[fn(job) for job in jobs]``, in job order, on ``workers`` spawned processes (spawn, not
    fork: PyBullet clients and torch threads do not survive a fork) or here for one; each worker
    runs with one torch thread and calls ``initializer(*initargs)`` first. ``fn`` and
    ``initializer`` must be module-level functions. ``on_result(index, result)`` is called here
    as each job finishes (in the order they finish)."""
    results: list = [None] * len(jobs)

    def finished(i: int, result) -> None:
        results[i] = result
        if on_result is not None:
            on_result(i, result)
        bar.update()

    with tqdm(total=len(jobs), desc=desc, disable=not progress, unit=unit) as bar:
        if workers <= 1:
            if initializer is not None:
                initializer(*initargs)
            for i, job in enumerate(jobs):
                finished(i, fn(job))
            return results
        with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(initializer, initargs)) as pool:
            for i, result in pool.imap_unordered(_call, [(fn, i, job) for i, job in enumerate(jobs)], chunksize=chunksize):
                finished(i, result)
            # Let idle workers exit on their own: the pool's exit would SIGTERM them, which the
            # workers turn into SystemExit (for cleanup mid-trial) and report as noise.
            pool.close()
            pool.join()
    return results


def run_trials(trials: list[Trial], workers: int = 2, backend: str = "local", address: str | None = None,
               progress: bool = True, journal: Path | None = None) -> list[dict]:
    """Run ``trials``; results in input order. ``backend="ray"`` starts a local Ray on demand
    (``num_cpus=workers``) or joins the cluster at ``address``. With a ``journal`` file, every
    finished trial is appended to it at once (``Journal``) and the trials already in it are not
    run again: a killed sweep rerun on the same journal gives the results an uninterrupted one
    would."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if not all(isinstance(t, Trial) for t in trials):
        raise TypeError(f"trials must be a list of Trial, got {[type(t).__name__ for t in trials if not isinstance(t, Trial)][:3]}")
    warn_models_worlds(trials)
    book = Journal(journal) if journal is not None else None
    done = book.load() if book is not None else {}
    results = [done.get(trial_key(t)) for t in trials]
    todo = [i for i, r in enumerate(results) if r is None]

    def record(k: int, result: dict) -> None:
        results[todo[k]] = result
        if book is not None:
            book.append(trial_key(trials[todo[k]]), result)

    with sigterm_as_exit():
        pending = [trials[i] for i in todo]
        if backend == "ray":
            _run_on_ray(pending, workers, address, progress, record)
        else:
            map_jobs(run_trial, pending, workers, "episodes", "episode", progress, on_result=record)
    return results


def warn_models_worlds(trials: list[Trial]) -> None:
    """A ``ModelsWorldWarning`` for each object whose models (their sidecar's world) were learned in
    another world than its trials run in (``probgrasp.episode.models_world_mismatch``)."""
    from probgrasp.episode import ModelsWorldWarning, models_world_mismatch
    from probgrasp.gp.checkpoint import checkpoint_path, sidecar_path
    from probgrasp.gp.models import learned_world

    wanted = dict.fromkeys((t.world.partition(":")[0], t.models_dir, obj) for t in trials for obj in t.objects or (t.object,))
    worlds: dict[tuple, dict[str, str]] = {}
    for kind, models_dir, obj in wanted:
        if kind == "replay":
            continue  # a recording's world is not known
        try:
            sidecar = json.loads(sidecar_path(checkpoint_path(obj, models_dir)).read_text())
        except (OSError, ValueError):
            continue  # the trial itself says what is wrong with its models
        worlds.setdefault((kind, models_dir), {})[obj] = learned_world(sidecar)
    for (kind, _), learned in worlds.items():
        note = models_world_mismatch(learned, kind)
        if note is not None:
            warnings.warn(note, ModelsWorldWarning, stacklevel=3)


JOURNAL = "journal.jsonl"  # a sweep's journal in its output directory


def apply_preset(args, presets: dict, defaults) -> None:
    """Set the values of the preset ``args.preset`` names (``presets[args.preset]``) on ``args``
    where the command line left an option at its default (``defaults``: the parser's namespace
    for the required options alone): an option given explicitly wins over the preset."""
    if args.preset:
        for key, value in presets[args.preset].items():
            if getattr(args, key) == getattr(defaults, key):
                setattr(args, key, value)


def unfinished(out: Path) -> bool:
    """Whether ``out`` holds the journal of a sweep that did not finish."""
    return (Path(out) / JOURNAL).is_file()


@contextlib.contextmanager
def sweep_output(out: Path, resume: bool = False, attempts_dir=None):
    """The journal of a sweep writing into ``out``, with ``out`` locked for it (``output_lock``):
    an unfinished run's journal is refused unless ``resume``, stale ``.partial`` recordings of a
    killed run are removed (and the temporary files of attempts logs it left in ``attempts_dir``,
    its ``--save-attempts``), and the journal goes once the sweep's results are written (the
    ``with`` block ends without an error)."""
    from probgrasp.io import output_lock

    out = Path(out)
    with output_lock(out):
        journal = out / JOURNAL
        if journal.exists() and not resume:
            raise RuntimeError(f"{out} holds the journal of an unfinished run ({journal.name}): rerun with --resume to continue "
                               f"it, or choose another output directory")
        for stale in out.rglob(".*.partial"):
            stale.unlink()
        if attempts_dir is not None and Path(attempts_dir).is_dir():
            for stale in Path(attempts_dir).glob(".*.jsonl.*.tmp"):  # an AttemptLog's, cut short
                stale.unlink()
        yield journal
        journal.unlink(missing_ok=True)


# Fields added since journals were first written, with the defaults that leave a trial's key as it was.
_KEY_DEFAULTS = {"world": "pybullet", "save_attempts": None}


def trial_key(trial: Trial) -> str:
    """A trial's identity in a journal: its settings, as canonical JSON; a field of
    ``_KEY_DEFAULTS`` at its default is left out, so a journal written before it existed resumes."""
    settings = {k: v for k, v in asdict(trial).items() if k not in _KEY_DEFAULTS or v != _KEY_DEFAULTS[k]}
    return json.dumps(settings, sort_keys=True)


class Journal:
    """A sweep's finished trials, one JSON line each (``{"trial": key, "result": ...}``), appended
    and flushed to disk as each finishes; a line cut short by a kill is ignored on loading."""

    def __init__(self, path):
        self.path = Path(path)

    def load(self) -> dict[str, dict]:
        out = {}
        if self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue  # the torn last line of a killed run
                out[entry["trial"]] = entry["result"]
        return out

    def append(self, key: str, result: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps({"trial": key, "result": result}) + "\n")
            f.flush()
            os.fsync(f.fileno())


def _run_on_ray(trials: list[Trial], workers: int, address: str | None, progress: bool, record) -> None:
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("the ray backend needs the 'distributed' extra: pip install -e '.[distributed]'") from e
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_trial)
    pending = {remote.remote(t): i for i, t in enumerate(trials)}
    try:
        with tqdm(total=len(trials), desc="episodes", disable=not progress, unit="episode") as bar:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    record(pending.pop(ref), ray.get(ref))
                    bar.update()
    finally:
        if started_here:
            ray.shutdown()


# -- simulated grasps ---------------------------------------------------------------------------
_WORLD = None  # this worker's world


def _open_world(object_name: str, seed: int, joint_noise_std: float, world: str = DEFAULT_WORLD) -> None:
    global _WORLD
    if world == "mujoco":
        from probgrasp.sim.mujoco_world import MuJoCoWorld

        _WORLD = MuJoCoWorld(object_name, seed=seed, joint_noise_std=joint_noise_std)
    else:
        from probgrasp.sim.world import GraspWorld

        _WORLD = GraspWorld(object_name, seed=seed, joint_noise_std=joint_noise_std)


def _execute(job: tuple) -> object:
    from probgrasp.pose import Pose2D

    grasp, pose = job
    return _WORLD.execute(grasp, Pose2D(*pose))


SIMULATORS = ("pybullet", "mujoco")  # the worlds that can make any grasp asked of them (a replay cannot)


def simulate_grasps(object_name: str, jobs: Sequence, workers: int = 1, seed: int = 0, joint_noise_std: float = 0.0,
                    progress: bool = True, desc: str = "grasps", world: str = DEFAULT_WORLD) -> list:
    """``GraspResult`` s of ``(grasp, (x, y, theta))`` jobs, in job order, one world per worker
    process: a ``GraspWorld`` (``world="pybullet"``) or a ``MuJoCoWorld`` (``"mujoco"``). Every
    worker's world gets ``seed``, which matters only for encoder noise: with the default
    ``joint_noise_std = 0`` the results do not depend on the worker count (tested)."""
    if world not in SIMULATORS:
        raise ValueError(f"simulated grasps need a simulator, one of {', '.join(SIMULATORS)}; got world {world!r}")
    from probgrasp.sim.worlds import parse_world

    parse_world(world)  # mujoco without its package: say so here, not in every worker
    jobs = [(g, tuple(float(v) for v in pose)) for g, pose in jobs]
    return map_jobs(_execute, jobs, workers, desc, "grasp", progress, _open_world, (object_name, seed, joint_noise_std, world), chunksize=4)
