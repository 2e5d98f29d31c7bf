"""One sequential-grasping episode: plan -> execute -> sense -> update, until a grasp holds.

This is the one place where a world (``probgrasp.sim.protocol.World``: the simulator, a replay of
recorded attempts, a real hand) and the belief meet. The same loop serves the
study (stop at the first grasp that holds), the calibration against the simulator and the
recipe's episodes (``stop_on_success=False``: every attempt is made, and ``calibration=True``
records the belief's CDF at the truth after each).
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import pyro
import torch

from probgrasp import checks
from probgrasp import model as gm
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.inference.summaries import posterior_cdf
from probgrasp.identity import OBJECT_SITE, ObjectLikelihood, ObjectModels
from probgrasp.io import write_json
from probgrasp.planning import make_planner
from probgrasp.planning.expected import stable_prob
from probgrasp.pose import GraspSet, Pose2D, as_pose2d, wrap_symmetric
from probgrasp.sim.installed import DEFAULT_WORLD

MOTIONS = ("static", "physical")
# Physical mode's transition model: documented process noise added to every particle after an
# attempt that may have pushed the object (world frame std, metres and radians).
PROCESS_NOISE = (0.004, 0.004, 0.04)
TRACE_EVERY = 12  # simulation steps between recorded frames (20 per simulated second)


@dataclass
class AttemptRecord:
    grasp: dict
    mode: str
    expected_stability: float
    # The planner's expected posterior entropy of this grasp's readings, and the realised one:
    # the discrete entropy after reweighting by the readings sensed (joints, pads, approach stop;
    # not the shake outcome, like the prediction), on the same particles, before any resampling.
    expected_entropy: float
    realised_entropy: float
    joint_angles: list[float]
    pad_contacts: list[bool]
    stable: bool
    epsilon: float
    # After this attempt's update: mean, covariance, ESS, the paper's discrete entropy of the
    # weights (log N again after every resampling) and the k-NN differential entropy of the
    # particles (which keeps falling as the belief concentrates).
    belief: dict
    pose_error: dict  # {"position": m, "angle": rad} of the belief mean after the update
    true_pose: list[float]
    object_pose_after: list[float]
    timings: dict
    approach_shortfall: float = 0.0  # where the guarded approach stopped, metres short of the grasp point
    approach_stop: str = "object"  # why it stopped (GraspResult.approach_stop)
    # A planner that revalues its choice: the expected entropy under the readings that chose the
    # grasp (``expected_entropy`` is then from independent readings); None otherwise.
    chosen_entropy: float | None = None
    # The stability model's P(stable) of this grasp at the true pose (what expected_stability
    # would be for a belief that knew the pose): beside it and ``stable``, the belief's prediction
    # of its own success is checked (the study's ``stability_reliability``).
    true_stability: float | None = None
    touched: bool = True  # some pad touched the object
    update: dict | None = None  # what the belief's update did (ESS before resampling, resampled, recovered)
    # With calibration=True: the belief's CDF at the true pose after this update, per axis
    # (theta modulo the object's symmetry, cut opposite the belief's circular mean; none for a body
    # of revolution), and x and y read along this grasp's axes (``probgrasp.inference.summaries.posterior_cdf``).
    pit: dict | None = None
    hand_pit: dict | None = None


@dataclass
class Episode:
    object: str
    method: str
    seed: int
    true_pose: list[float]
    motion: str
    num_particles: int
    attempts: list[AttemptRecord] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return any(a.stable for a in self.attempts)

    @property
    def attempts_used(self) -> int:
        return len(self.attempts)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["success"] = self.success
        data["attempts_used"] = self.attempts_used
        return data

    def save(self, path: Path) -> Path:
        return write_json(path, self.to_dict())


class ModelsWorldWarning(UserWarning):
    """An episode in another world than its models were learned in: the belief weighs this world's
    readings with another world's sensor model (models are per world)."""


def models_world_mismatch(worlds: dict[str, str], world_kind: str | None) -> str | None:
    """The note for models learned in ``worlds`` (``{object: world}``) used in a world of kind
    ``world_kind`` (``"pybullet"``, ``"mujoco"``; a replay's or a real hand's is not known: None),
    or None when they agree."""
    other = {obj: w for obj, w in worlds.items() if world_kind is not None and w != world_kind}
    if not other:
        return None
    learned = ", ".join(f"the {obj}'s in {w}" for obj, w in other.items())
    return (f"the grasps are made in {world_kind}, the models were learned elsewhere ({learned}): the belief weighs "
            f"{world_kind}'s readings with another world's sensor model; for {world_kind}, build models with a recipe whose "
            f'world is "{world_kind}"')


def learned_worlds(models) -> dict[str, str]:
    """``{object: world}`` of the learned models behind ``models`` (``LearnedGraspModels``, a
    likelihood of them, ``ObjectModels`` or ``ObjectLikelihood``); models that do not say are left out."""
    if isinstance(models, ObjectLikelihood):
        models = models.models
    parts = models.models if isinstance(models, ObjectModels) else [models if hasattr(models, "metadata") else getattr(models, "models", None)]
    return {m.object_name: m.world for m in parts if isinstance(getattr(m, "world", None), str)}


def seed_everything(seed: int) -> None:
    """torch, numpy and Python's RNGs (through Pyro) from one seed (``checks.MAX_SEED``: numpy's
    legacy generator takes 32 bits)."""
    pyro.set_rng_seed(seed)


def pose_error(belief_mean: torch.Tensor, true_pose, symmetry: int = 1) -> dict:
    """Position (m) and angle (rad) error of the belief mean; the angle modulo the object's
    rotational symmetry (``probgrasp.pose.wrap_symmetric``: 0 for a fully symmetric object)."""
    truth = torch.as_tensor(true_pose, dtype=torch.float64)
    return {"position": float((belief_mean[:2] - truth[:2]).norm()),
            "angle": float(abs(wrap_symmetric(belief_mean[2] - truth[2], symmetry)))}


def run_episode(prior: Callable, object: str = "box", method: str = "informative", true_pose=None, attempts: int = 5, seed: int = 0,
                recording=None, motion: str = "static", num_particles: int = 1000, models=None, planner_options: dict | None = None,
                belief_config: BeliefConfig | None = None, progress=None, models_dir=None, stop_on_success: bool = True,
                calibration: bool = False, world=DEFAULT_WORLD, save_attempts=None) -> Episode:
    """Run one episode and return its record.

    ``prior``: any callable with ``pyro.sample`` sites ``x``, ``y``, ``theta`` (e.g.
    ``probgrasp.priors.large_uncertainty()``); the true pose is drawn from it unless given
    (``true_pose``: a ``Pose2D``, ``(x, y, theta)`` or a ``(3,)`` tensor).
    ``method``: a planner name (``probgrasp.planning.PLANNERS``) or a method spec with options,
    ``NAME@OPTION=VALUE[@...]`` (``probgrasp.planning.parse_method``: ``"informative@tau=0.3"``);
    an option may be in the spec or in ``planner_options``, not both. ``recording``: a path for an
    ``.rrd`` file, or ``None``. ``motion="static"`` puts the object back after a failed attempt
    (the paper's setting); ``"physical"`` leaves it where physics put it and propagates the
    particles with ``PROCESS_NOISE``. ``progress``: an optional callable ``(attempt, record)``.
    ``models_dir``: the user models directory to load ``object``'s models (and a user object's
    description) from, before the shipped ones (default ``$PROBGRASP_MODELS_DIR``: ``probgrasp.paths``).
    ``stop_on_success=False`` makes every attempt, held or not (a calibration measures the belief,
    not the episode); ``calibration=True`` records the belief's CDF at the truth after each
    attempt (``AttemptRecord.pit``, ``hand_pit``).

    ``world``: where the grasps are executed, a ``probgrasp.sim.protocol.World`` of ``object``
    (the caller's: the episode does not close it) or a spec, ``"pybullet"`` (a ``GraspWorld``
    seeded with ``seed``, the default), ``"mujoco"`` (a ``MuJoCoWorld``) or ``"replay:PATH"`` (``probgrasp.sim.replay.ReplayWorld``:
    the attempts recorded in PATH, served only to the grasps that were made; its true pose is
    ``ReplayWorld.recorded_pose``). ``save_attempts``: a path to write every attempt's result
    to, one JSON line each (``probgrasp.sim.attempts.AttemptLog``), for a later replay.
    Models learned in another world than the one the grasps are made in (``"mujoco"`` with the
    shipped, PyBullet-learned models) give a ``ModelsWorldWarning``.

    A prior over the object's identity (``probgrasp.priors.unknown_object``, with ``objects``):
    ``object`` is the object really there (the world spawns it; it must be one of the prior's),
    the belief starts from the prior's identity, every object's models are loaded
    (``ObjectModels``; or pass them as ``models``) and each attempt record's ``belief`` carries
    ``object_probs``. A true pose drawn from such a prior ignores its drawn object.
    """
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.prediction import Readings
    from probgrasp.planning.planners import PLANNERS, parse_method, planner_options as options_of
    from probgrasp.sim.attempts import AttemptLog
    from probgrasp.sim.objects import OBJECTS, get_object
    from probgrasp.sim.protocol import World
    from probgrasp.sim.worlds import open_world, parse_world

    # Every argument is checked here, before any model is loaded or any grasp simulated.
    if not isinstance(object, str):
        raise ValueError(f"unknown object {object!r}; known: {', '.join(OBJECTS)}")
    get_object(object, models_dir=models_dir)  # shipped, or a user object described in models_dir; else a ValueError
    planner_name, spec_options = parse_method(method)
    if motion not in MOTIONS:
        raise ValueError(f"unknown motion {motion!r}; known: {', '.join(MOTIONS)}")
    for name, value in (("attempts", attempts), ("num_particles", num_particles)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    seed = checks.seed(seed)
    sites = gm.check_prior(prior)
    if true_pose is not None:
        true_pose = as_pose2d(true_pose, "true_pose")
    identity = getattr(prior, "objects", None)
    if identity is None and OBJECT_SITE in sites and not isinstance(models, (ObjectModels, ObjectLikelihood)):
        raise ValueError(f"prior {prior!r} has an {OBJECT_SITE!r} site but no objects list: pass models=ObjectModels(...) of its objects")
    if isinstance(models, (ObjectModels, ObjectLikelihood)):
        identity = identity or models.names
        if tuple(identity) != models.names:
            raise ValueError(f"models are for the objects {list(models.names)}, the prior for {list(identity)}: load them with "
                             f"ObjectModels.load(prior.objects)")
    if identity is not None and object not in identity:
        raise ValueError(f"object {object!r} is not among the prior's objects {list(identity)}")
    if identity is None and models is not None and getattr(models, "object_name", None) != object:
        raise ValueError(f"models are for the {getattr(models, 'object_name', None)!r}, not the {object!r}: load them with "
                         f"load_models({object!r})")
    if identity is not None and PLANNERS[planner_name].oracle:
        raise ValueError(f"the {planner_name} oracle knows one object's pose; the prior is over the object's identity")
    if planner_options is not None and not isinstance(planner_options, dict):
        raise TypeError(f"planner_options must be a dict or None, got {type(planner_options).__name__}")
    options = dict(planner_options or {})
    known = set(options_of(planner_name))
    unknown = sorted(str(k) for k in options if k not in known)
    if unknown:
        raise ValueError(f"unknown planner option(s) {unknown} for the {planner_name} planner; known: {', '.join(sorted(known))} "
                         f"(its seed is the episode's)")
    both = sorted(set(options) & set(spec_options))
    if both:
        raise ValueError(f"method {method!r} sets {', '.join(both)}, given again in planner_options")
    if belief_config is not None and not isinstance(belief_config, BeliefConfig):
        raise TypeError(f"belief_config must be a BeliefConfig or None, got {type(belief_config).__name__}")
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be a callable (attempt, record) or None, got {type(progress).__name__}")
    if isinstance(world, World):
        if world.object_name != object:
            raise ValueError(f"the world holds the {world.object_name!r}, not the {object!r}")
    elif isinstance(world, str):
        parse_world(world)  # a known kind, a replay's file there
    else:
        raise TypeError(f"world must be a World or a spec string, got {type(world).__name__}: {world!r}")
    if save_attempts is not None and Path(save_attempts).is_dir():
        raise ValueError(f"save_attempts {save_attempts} is a directory; give a file name (attempts.jsonl)")
    if recording is not None:
        from probgrasp.record import EpisodeRecorder, check_recording_path

        recording = check_recording_path(recording)

    # Everything from here on runs inside the stack: a world opened from a spec is closed on the way out, after the
    # recorder and the attempts log, which leave first: on an exception (or Ctrl-C, or SIGTERM turned into SystemExit
    # by the runner) they drop their partial files instead of finishing them.
    with contextlib.ExitStack() as stack:
        if isinstance(world, str):
            world = stack.enter_context(open_world(world, object, seed=seed))  # a replay's lines are read and checked here
        seed_everything(seed)
        planner = make_planner(method, seed=seed, **options)
        if models is None:
            models = ObjectModels.load(identity, models_dir=models_dir) if identity is not None else load_models(object, models_dir=models_dir)

        if true_pose is None:
            drawn = gm.sample_prior(prior, 1, seed=seed + 7)
            true_pose = [float(drawn["x"][0]), float(drawn["y"][0]), float(drawn["theta"][0])]
        true_pose = as_pose2d(true_pose, "true_pose").tolist()
        note = models_world_mismatch(learned_worlds(models), getattr(world, "kind", None))
        if note is not None:
            warnings.warn(note, ModelsWorldWarning, stacklevel=2)
        episode = Episode(object, method, seed, true_pose, motion, num_particles)
        current = list(true_pose)
        world.check_object_pose(true_pose)
        log = stack.enter_context(AttemptLog(save_attempts)) if save_attempts is not None else None
        belief = ParticleBelief.from_prior(prior, num_particles, seed=seed, models=models, config=belief_config)
        # The pose error is measured modulo the symmetry of the object really there.
        symmetry = int(models.of(object).symmetry) if identity is not None else belief.symmetry
        label = list(belief.likelihood.names).index(object) if identity is not None else None  # the particles' label of the true object
        recorder = None
        if recording is not None:
            recorder = stack.enter_context(EpisodeRecorder(recording, object))
            recorder.log_attempt(0, true_pose, belief.poses, belief.weights, belief.mean(),
                                 scalars={"entropy": belief.entropy(), "ess": belief.ess,
                                          **_error_scalars(pose_error(belief.mean(), true_pose, symmetry))},
                                 **_identity_logs(belief))
        for t in range(attempts):
            start = time.perf_counter()
            # Only an oracle (the known_pose bound) is told where the object is.
            decision = planner.decide(belief, step=t, true_pose=current) if planner.oracle else planner.decide(belief, step=t)
            planned = time.perf_counter()
            # The planner does not know the true pose: a grasp beyond the object's reach is a miss, and evidence.
            result = world.execute(decision.grasp, Pose2D(*current), trace_every=TRACE_EVERY if recorder is not None else 0,
                                   allow_miss=True)
            executed = time.perf_counter()
            if log is not None:
                log.write(result)
            realised = planner.realised_entropy(belief, decision.grasp, Readings.from_result(result), step=t)
            info = belief.update(decision.grasp, result) if planner.updates_belief else None
            updated = time.perf_counter()
            mean = belief.mean()
            record = AttemptRecord(
                grasp=decision.grasp.to_dict(), mode=decision.mode, expected_stability=decision.expected_stability,
                expected_entropy=decision.expected_entropy, realised_entropy=realised, joint_angles=result.joint_angles, pad_contacts=result.pad_contacts,
                stable=result.stable, epsilon=result.epsilon,
                belief={"mean": mean.tolist(), "covariance": belief.covariance().tolist(), "ess": belief.ess, "entropy": belief.entropy(),
                        "differential_entropy": belief.differential_entropy(), "object_probs": belief.object_probs()},
                pose_error=pose_error(mean, current, symmetry), true_pose=list(current), object_pose_after=result.object_pose_after,
                timings={"plan_s": planned - start, "execute_s": executed - planned, "update_s": updated - executed},
                approach_shortfall=float(result.approach_shortfall), approach_stop=result.approach_stop, touched=bool(result.touched),
                chosen_entropy=decision.chosen_entropy, true_stability=stability_at(belief, decision.grasp, current, label),
                update=None if info is None else {"ess_before_resampling": info.ess_before_resampling, "resampled": info.resampled,
                                                  "recovered": info.recovered, "bridges": info.bridges},
                pit=posterior_cdf(belief, current) if calibration else None,
                hand_pit=posterior_cdf(belief, current, decision.grasp.psi) if calibration else None,
            )
            episode.attempts.append(record)
            if recorder is not None:
                recorder.log_trajectory(t + 1, result)
                recorder.log_attempt(t + 1, current, belief.poses, belief.weights, mean, result=result,
                                     scalars={"entropy": belief.entropy(), "ess": belief.ess, "expected_stability": decision.expected_stability,
                                              "expected_entropy": decision.expected_entropy, **_error_scalars(record.pose_error)},
                                     **_identity_logs(belief))
            if progress is not None:
                progress(t, record)
            if result.stable and stop_on_success:
                break
            if motion == "physical":
                if not result.object_upright_after:
                    break  # toppled: the planar belief no longer describes it
                current = list(result.object_pose_after)
                if planner.updates_belief:
                    belief.propagate(torch.zeros(3, dtype=torch.float64), torch.tensor(PROCESS_NOISE, dtype=torch.float64))
    return episode


def stability_at(belief, grasp, pose, label: int | None = None) -> float:
    """The belief's stability model's P(stable) of ``grasp`` at ``pose`` (of the object with
    particle label ``label`` in a belief over identity)."""
    labels = None if label is None else torch.tensor([label])
    return float(stable_prob(belief.likelihood, GraspSet.from_grasps([grasp]), torch.tensor([pose], dtype=torch.float64), labels)[0, 0])


def _identity_logs(belief) -> dict:
    """The recorder's identity arguments: particles' object names and ``object_probs``."""
    labels = belief.object_labels
    if labels is None:
        return {}
    names = belief.object_names
    return {"particle_objects": [names[k] for k in labels.tolist()], "object_probs": belief.object_probs()}


def _error_scalars(error: dict) -> dict:
    return {"pose_error_position": error["position"], "pose_error_angle": error["angle"]}

