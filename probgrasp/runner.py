"""Parallel sweeps of episodes: worker processes by default, Ray tasks when asked.

Every trial is self-contained: its seed fixes the true pose, the belief, the planner and the
simulator, and it runs with one torch thread, so a sweep gives the same results on every
backend and worker count.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import threading
import zlib
from dataclasses import asdict, dataclass

from tqdm.auto import tqdm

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


def derive_seed(*parts) -> int:
    """A stable 31-bit seed from any parts (crc32 of their text)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


_LOADED: dict = {}


def _models(object_name: str, models_dir: str | None = None):
    """The object's models (from ``models_dir`` first, then the shipped ones) with their
    likelihood, loaded once per process and checkpoint: loading them and the first predictions'
    set-up cost more than a quick episode (they hold no episode state)."""
    from probgrasp.belief import as_likelihood
    from probgrasp.gp.checkpoint import checkpoint_path, load_models

    path = checkpoint_path(object_name, models_dir)
    stamp = path.stat().st_mtime_ns if path.exists() else None
    calibration = path.parent / "likelihood.json"
    key = (object_name, str(path), stamp, calibration.stat().st_mtime_ns if calibration.exists() else None)
    if key not in _LOADED:
        _LOADED[key] = as_likelihood(load_models(object_name, models_dir=models_dir))
    return _LOADED[key]


def run_trial(trial: Trial) -> dict:
    """Run one trial; returns its episode dict with the trial's settings."""
    import torch

    from probgrasp import model as gm
    from probgrasp.episode import run_episode
    from probgrasp.planning.planners import parse_method
    from probgrasp.priors import get_prior

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        prior = get_prior(trial.uncertainty)
        drawn = gm.sample_prior(prior, 1, seed=trial.pose_seed)
        true_pose = [float(drawn[k][0]) for k in ("x", "y", "theta")]
        # The sweep's sizes, unless the method's spec sets its own (``lookahead@num_samples=4``).
        sizes = {"num_grasps": trial.num_grasps, "num_samples": trial.num_samples}
        spec_options = parse_method(trial.method)[1]
        episode = run_episode(prior, trial.object, trial.method, true_pose=true_pose, attempts=trial.attempts, seed=trial.seed,
                              recording=trial.recording, motion=trial.motion, num_particles=trial.num_particles,
                              planner_options={k: v for k, v in sizes.items() if k not in spec_options},
                              models=_models(trial.object, trial.models_dir), models_dir=trial.models_dir,
                              stop_on_success=trial.stop_on_success, calibration=trial.calibration)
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


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    # The pool terminates its workers with SIGTERM (when the sweep fails or is killed).
    signal.signal(signal.SIGTERM, _exit_on_signal)


def run_trials(trials: list[Trial], workers: int = 2, backend: str = "local", address: str | None = None,
               progress: bool = True) -> list[dict]:
    """Run ``trials``; results in input order. ``backend="ray"`` starts a local Ray on demand
    (``num_cpus=workers``) or joins the cluster at ``address``."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if not all(isinstance(t, Trial) for t in trials):
        raise TypeError(f"trials must be a list of Trial, got {[type(t).__name__ for t in trials if not isinstance(t, Trial)][:3]}")
    with sigterm_as_exit():
        return _run_trials(trials, workers, backend, address, progress)


def _run_trials(trials: list[Trial], workers: int, backend: str, address: str | None, progress: bool) -> list[dict]:
    bar = tqdm(total=len(trials), desc="episodes", disable=not progress, unit="episode")
    results: list[dict | None] = [None] * len(trials)
    if backend == "ray":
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
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    results[pending.pop(ref)] = ray.get(ref)
                    bar.update()
        finally:
            if started_here:
                ray.shutdown()
    elif workers <= 1:
        for i, t in enumerate(trials):
            results[i] = run_trial(t)
            bar.update()
    else:
        with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
            for i, result in pool.imap_unordered(_indexed, list(enumerate(trials))):
                results[i] = result
                bar.update()
            # Let idle workers exit on their own: the pool's exit would SIGTERM them, which the
            # workers turn into SystemExit (for cleanup mid-trial) and report as noise.
            pool.close()
            pool.join()
    bar.close()
    return results


def _indexed(item: tuple[int, Trial]) -> tuple[int, dict]:
    index, trial = item
    return index, run_trial(trial)
