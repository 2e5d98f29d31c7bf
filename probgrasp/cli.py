"""The ``probgrasp`` command line: ``build-models``, ``train``, ``calibrate``, ``demo``, ``grasp``, ``view`` and ``study``.

Arguments are checked before any work starts (a bad count, an output path that is a file, an
unknown object or option: ``error: ...`` and exit status 2); a failure while running (a missing
or corrupt checkpoint, say) prints ``probgrasp CMD: error: ...`` and exits with status 1.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import warnings
from pathlib import Path

from probgrasp.paths import ENV_VAR
from probgrasp.sim.installed import DEFAULT_WORLD

MODELS_DIR_HELP = f"user models directory, read before the shipped models (default: ${ENV_VAR}, else ~/.local/share/probgrasp/models)"


def _number(convert, what: str, positive: bool):
    """An argparse type: ``convert`` the text (int or float), finite, above 0 (``positive``) or
    at least 0; the error names what was expected and what was given."""
    expected = f"a {'positive' if positive else 'non-negative'} {what}"

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {expected}, got {text!r}") from None
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            raise argparse.ArgumentTypeError(f"must be {expected}, got {text}")
        return value

    return parse


positive_int = _number(int, "integer", positive=True)
non_negative_int = _number(int, "integer", positive=False)
positive_float = _number(float, "finite number", positive=True)
non_negative_float = _number(float, "finite number", positive=False)


def seed(text: str) -> int:
    """A seed: an int in ``[0, 2**32 - 1]`` (``probgrasp.checks.seed``)."""
    from probgrasp import checks

    try:
        return checks.seed(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an int in [0, 2**32 - 1], got {text!r}") from None


def directory(text: str) -> Path:
    """A directory to write into: an existing directory or one that can be created, on a
    writable file system (``probgrasp.io.check_output_dir``); not created here."""
    from probgrasp.io import check_output_dir

    try:
        return check_output_dir(text, "directory")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def existing_directory(text: str) -> Path:
    """A directory to read from, which must exist (a missing models directory would otherwise
    fall back to the shipped models unnoticed)."""
    path = Path(text).expanduser()
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a directory" if path.exists() else f"no directory at {text}")
    return path


def method_spec(text: str) -> str:
    """A planner name or ``NAME@OPTION=VALUE[@...]`` (``probgrasp.planning.parse_method``), its
    options in range; returned as given."""
    from probgrasp.planning.planners import make_planner

    try:
        make_planner(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def world_spec(text: str) -> str:
    """A world: ``pybullet``, ``mujoco`` (with the mujoco package) or ``replay:PATH`` with a file at
    PATH (``probgrasp.sim.worlds``); returned as given."""
    from probgrasp.sim.worlds import parse_world

    try:
        parse_world(text)
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def simulator_spec(text: str) -> str:
    """A simulated world a recipe can build in: ``pybullet`` or ``mujoco`` (with the mujoco package)."""
    from probgrasp.recipe.spec import WORLDS

    if text not in WORLDS:
        raise argparse.ArgumentTypeError(f"unknown world {text!r} for building models; known: {', '.join(WORLDS)} (a recipe simulates "
                                         f"the grasps it asks for: a replay cannot serve them)")
    return world_spec(text)


def sweep_world_spec(text: str) -> str:
    """A sweep's world: ``pybullet``, ``mujoco`` or ``replay:DIR``, a directory of attempts files,
    one per trial (``probgrasp.runner.check_sweep_world``); returned as given."""
    from probgrasp.runner import check_sweep_world

    try:
        return check_sweep_world(text)
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def output_file(text: str) -> Path:
    """A file to write: absent or a file, not a directory, in a directory that can be written
    (``probgrasp.io.check_output_dir``); nothing is created here."""
    from probgrasp.io import check_output_dir

    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
    try:
        check_output_dir(path.parent, "the directory of")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return path


def existing_file(text: str) -> Path:
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no file at {text}")
    return path


def recording_file(text: str) -> Path:
    """An existing rerun recording (``probgrasp.record.is_recording``)."""
    from probgrasp.record import is_recording

    path = existing_file(text)
    if not is_recording(path):
        raise argparse.ArgumentTypeError(f"{text} is not a rerun recording (.rrd); `probgrasp demo` writes one to OUT/episode.rrd")
    return path


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _check_object(parser: argparse.ArgumentParser, name: str, models_dir, argument: str = "--object") -> None:
    from probgrasp.sim.objects import get_object

    try:
        get_object(name, models_dir=models_dir)
    except ValueError as e:
        parser.error(f"argument {argument}: {e}")


# --- commands -------------------------------------------------------------------------------


def _grasp(args) -> int:
    from probgrasp.pose import Grasp, Pose2D
    from probgrasp.sim import hand
    from probgrasp.sim.worlds import open_world

    grasp = Grasp(args.x, args.y, args.psi, approach=args.approach, spread=args.spread)
    pose = Pose2D(args.object_x, args.object_y, args.object_theta)
    with open_world(args.world, args.object, seed=args.seed) as world:
        result = world.execute(grasp, pose)
    print(f"{args.object} at (x={args.object_x:+.3f} m, y={args.object_y:+.3f} m, theta={math.degrees(args.object_theta):+.1f} deg); "
          f"{args.approach} grasp at (x={args.x:+.3f}, y={args.y:+.3f}) approaching along psi={math.degrees(args.psi):+.1f} deg")
    print("joint angles (deg):  " + "  ".join(f"{n}={math.degrees(a):6.1f}" for n, a in zip(hand.FLEX_JOINTS, result.joint_angles)))
    print("pads touching:       " + (", ".join(n for n, t in zip(hand.PAD_LINKS, result.pad_contacts) if t) or "none"))
    print(f"contact points:      {len(result.contacts['points'])} (total normal force {sum(result.contacts['forces']):.1f} N)")
    print(f"epsilon:             {result.epsilon:.4f}")
    print(f"stable (shake test): {result.stable}")
    print("object after:        ({:+.3f}, {:+.3f}, {:+.1f} deg)".format(*result.object_pose_after[:2], math.degrees(result.object_pose_after[2])))
    if args.out:
        from probgrasp.io import write_json

        print(f"wrote {write_json(args.out / 'grasp.json', result.to_dict())}")
    return 0


def _demo(args) -> int:
    from tqdm.auto import tqdm

    from probgrasp.episode import run_episode
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.priors import get_prior

    models = load_models(args.object, models_dir=args.models_dir)  # fails before anything is written
    world, true_pose = args.world, None
    if args.world.startswith("replay:"):
        from probgrasp.sim.replay import ReplayWorld

        world = ReplayWorld(args.world.partition(":")[2], object=args.object)  # every line checked before anything is written
        true_pose = world.recorded_pose
    recording = args.out / "episode.rrd"  # the recorder creates OUT
    print(f"probgrasp demo: the {args.object}, {args.uncertainty} uncertainty, {args.method} planner, seed {args.seed}, world {args.world}")
    from probgrasp.episode import ModelsWorldWarning, models_world_mismatch

    note = models_world_mismatch({args.object: models.world}, None if args.world.startswith("replay:") else args.world)
    if note is not None:
        print(f"note: {note}")
    if args.world.startswith("replay:") and true_pose is None:
        print("the recording holds no true pose: the one drawn from the prior is not the object's, and neither are the pose errors")
    header = f"{'attempt':>7}  {'mode':7}  {'E[stable]':>9}  {'E[H]':>6}  {'stable':>6}  {'epsilon':>7}  {'H(w)':>6}  {'H(kNN)':>7}  {'ESS':>6}  {'pos err':>8}  {'ang err':>7}"
    lines = []
    bar = tqdm(total=args.attempts, desc="attempts", unit="attempt", leave=False)

    def report(t, a):
        lines.append(f"{t + 1:7d}  {a.mode:7}  {a.expected_stability:9.3f}  {a.expected_entropy:6.2f}  {str(a.stable):>6}  {a.epsilon:7.3f}  "
                     f"{a.belief['entropy']:6.2f}  {a.belief['differential_entropy']:7.2f}  {a.belief['ess']:6.0f}  {1000 * a.pose_error['position']:6.1f}mm  "
                     f"{math.degrees(a.pose_error['angle']):5.1f}deg")
        bar.update()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelsWorldWarning)  # noted above
        episode = run_episode(get_prior(args.uncertainty), args.object, args.method, attempts=args.attempts, seed=args.seed,
                              recording=recording, num_particles=args.particles, models=models, progress=report,
                              models_dir=args.models_dir, world=world, true_pose=true_pose, save_attempts=args.save_attempts)
    bar.close()
    print(header)
    print("\n".join(lines))
    outcome = f"held on attempt {episode.attempts_used}" if episode.success else f"no grasp held in {episode.attempts_used} attempts"
    print(f"true pose ({episode.true_pose[0]:+.3f}, {episode.true_pose[1]:+.3f}, {math.degrees(episode.true_pose[2]):+.1f} deg): {outcome}")
    path = episode.save(args.out / "episode.json")
    print(f"wrote {path} and {recording} (open it with `probgrasp view {recording}`)")
    if args.save_attempts is not None:
        print(f"wrote {args.save_attempts} (replay it with `probgrasp demo --world replay:{args.save_attempts}` and the same options)")
    return 0


def _build_models(args) -> int:
    from probgrasp.paths import shipped_models_dir, user_models_dir
    from probgrasp.recipe.build import build
    from probgrasp.recipe.spec import load

    path = args.recipe if args.recipe is not None else shipped_models_dir() / args.object / "recipe.toml"
    recipe = load(path)
    root = user_models_dir(args.models_dir)
    build(recipe, root, workers=args.workers, progress=not args.quiet)
    print(f"next: probgrasp demo --object {recipe.object} --models-dir {root}")
    return 0


def _train(args) -> int:
    from probgrasp.paths import user_models_dir
    from probgrasp.recipe.build import build
    from probgrasp.recipe.spec import default_recipe
    from probgrasp.sim.custom import create_object

    root = user_models_dir(args.models_dir)
    target = root / args.name
    created = not target.exists()
    try:
        create_object(args.name, args.mesh, target, scale=args.scale, mass=args.mass, friction=args.friction, up=args.up,
                      symmetry=args.symmetry)
        print(f"described {args.mesh} as {args.name!r} in {target / 'object.json'}")
        recipe = default_recipe(args.name, grasps=args.grasps, types=tuple(args.types.split(",")), iterations=args.iterations,
                                num_inducing=args.num_inducing, episodes=args.episodes, particles=args.particles, world=args.world)
        if not args.quiet:
            print(f"building its models with the default recipe ({target / 'recipe.toml'}, world {args.world}): simulated grasps, two rounds of GP fits, "
                  f"episodes for the likelihood's calibration and a calibration report; about 15-25 minutes on 2 cores", flush=True)
        build(recipe, root, workers=args.workers, progress=not args.quiet)
    except BaseException:
        if created:  # a failed or interrupted run leaves no half-built object behind (the build does not resume)
            shutil.rmtree(target, ignore_errors=True)
        raise
    print(f"calibration report: {root / args.name / 'calibration_report.md'}")
    print(f"next: probgrasp demo --object {args.name} --models-dir {root}")
    return 0


def _calibrate(args) -> int:
    from probgrasp.paths import user_models_dir
    from probgrasp.recipe.build import rerun_report

    path = rerun_report(args.object, user_models_dir(args.models_dir) if args.models_dir is not None else None, args.seed, args.out,
                        episodes=args.episodes, workers=args.workers, progress=not args.quiet, world=args.world,
                        save_attempts=args.save_attempts)
    print(f"wrote {path}")
    return 0


def _view(args) -> int:
    from probgrasp.record import view

    return view(args.file, web=args.web)


def _study(args) -> int:
    from probgrasp.study import merge, run

    if args.merge is not None:
        merge(args.merge, args.out, args.quiet)
    else:
        run(args)
    return 0


# --- the parser -----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from probgrasp.planning.planners import PLANNERS
    from probgrasp.priors import PRIORS

    parser = argparse.ArgumentParser(prog="probgrasp", description="Sensor-based grasp planning under object-pose uncertainty.",
                                     epilog="`probgrasp COMMAND --help` describes each command's options.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    parser.commands = {}  # name -> its parser, for errors reported in the command's own words

    def command(name: str, help: str, description: str):
        parser.commands[name] = commands.add_parser(name, help=help, description=description, formatter_class=_Formatter)
        return parser.commands[name]

    build_models = command("build-models", "build an object's models from its recipe",
                           "Build an object's models end to end from a recipe file (probgrasp.recipe.spec): simulated grasps,\n"
                           "GP fits on two rounds of data, the likelihood's calibration on simulated episodes and a calibration\n"
                           "report. Writes MODELS_DIR/NAME/: recipe.toml, data_<type>.npz, planned_<type>.npz, models.pt and\n"
                           "models.json, likelihood.json, calibration_report.json and .md. A shipped object's recipe is\n"
                           "models/NAME/recipe.toml (--object NAME); in a checkout, --models-dir models rebuilds the shipped files.")
    what = build_models.add_mutually_exclusive_group(required=True)
    what.add_argument("recipe", nargs="?", type=existing_file, help="a recipe file (TOML)")
    what.add_argument("--object", help="a shipped object's recipe")
    build_models.add_argument("--workers", type=positive_int, default=2, help="simulation and episode processes")
    build_models.add_argument("--models-dir", type=directory, default=None, help="where to write NAME/ (default: $" + ENV_VAR
                              + ", else ~/.local/share/probgrasp/models)")
    build_models.add_argument("--quiet", action="store_true")
    build_models.set_defaults(func=_build_models)

    train = command("train", "describe your own mesh or URDF and build its models",
                    "Describe your own object (a mesh or URDF: --mesh PATH --name NAME) and build its models with the\n"
                    "default recipe (probgrasp.recipe.spec.default_recipe): MODELS_DIR/NAME/ holds object.json, the\n"
                    "recipe, data, models, the likelihood's calibration and the calibration report (coverage of the\n"
                    "50% and 90% intervals of x, y and theta, on poses and seeds no fit saw). About 15-25 minutes on 2\n"
                    "cores; a run that fails or is interrupted removes the MODELS_DIR/NAME/ it created. Then:\n"
                    "probgrasp demo --object NAME --models-dir MODELS_DIR.")
    train.add_argument("--mesh", type=existing_file, required=True, help="an OBJ or STL mesh (decomposed into convex parts if concave) or a URDF")
    train.add_argument("--name", required=True, help="the new object's name")
    train.add_argument("--scale", type=positive_float, default=1.0, help="mesh units to metres (0.001 for millimetres)")
    train.add_argument("--up", default="z", choices=["z", "y", "x", "-z", "-y", "-x"], help="the mesh axis that points up")
    train.add_argument("--symmetry", type=non_negative_int, default=1,
                       help="rotational symmetry order about the vertical (1 none, 2 like a box, 0 a body of revolution)")
    train.add_argument("--mass", type=positive_float, default=0.3, help="kg")
    train.add_argument("--friction", type=non_negative_float, default=0.6, help="lateral friction coefficient")
    train.add_argument("--grasps", type=positive_int, default=None, help="simulated grasps per grasp type in round 1 (default: the default recipe's)")
    train.add_argument("--types", default="side,top", help="grasp types to model")
    train.add_argument("--iterations", type=positive_int, default=None, help="optimiser steps per GP (default: the default recipe's)")
    train.add_argument("--num-inducing", type=positive_int, default=None, help="inducing points per GP (default: the default recipe's)")
    train.add_argument("--episodes", type=positive_int, default=None,
                       help="episodes per planner and level in every round of episodes (default: the default recipe's)")
    train.add_argument("--particles", type=positive_int, default=None, help="belief particles in the recipe's episodes (default: the default recipe's)")
    train.add_argument("--world", type=simulator_spec, default=DEFAULT_WORLD,
                       help="where the recipe simulates its grasps: pybullet or mujoco (pip install probgrasp[mujoco]); the models "
                            "are this world's, and the recipe and the sidecar say so (default: pybullet where installed, else mujoco)")
    train.add_argument("--workers", type=positive_int, default=2, help="simulation and episode processes")
    train.add_argument("--models-dir", type=directory, default=None, help="where to write NAME/ (default: $" + ENV_VAR
                       + ", else ~/.local/share/probgrasp/models)")
    train.add_argument("--quiet", action="store_true")
    train.set_defaults(func=_train)

    calibrate = command("calibrate", "rerun an object's calibration report on another seed",
                        "Rerun the calibration report of an object's models (the recipe's report round) on another seed:\n"
                        "coverage of the 50% and 90% intervals after each attempt, with binomial intervals.")
    calibrate.add_argument("object", help="a shipped object or one built into MODELS_DIR")
    calibrate.add_argument("--seed", type=seed, required=True, help="the report's seed (not the recipe's: a replication)")
    calibrate.add_argument("--episodes", type=positive_int, default=None, help="per planner and level (default: the recipe's)")
    calibrate.add_argument("--out", type=directory, default=Path("logs/calibrate"), help="output directory")
    calibrate.add_argument("--workers", type=positive_int, default=2)
    calibrate.add_argument("--world", type=sweep_world_spec, default=None, metavar="SPEC",
                           help="where the grasps are made: pybullet, mujoco or replay:DIR (a directory of attempts files, one per "
                                "episode, as --save-attempts DIR writes them); default: the world the models' recipe names")
    calibrate.add_argument("--save-attempts", type=directory, default=None, metavar="DIR",
                           help="write every episode's attempts to DIR/OBJECT_UNCERTAINTY_METHOD_EPISODE.jsonl, for --world replay:DIR")
    calibrate.add_argument("--models-dir", type=existing_directory, default=None, help=MODELS_DIR_HELP)
    calibrate.add_argument("--quiet", action="store_true")
    calibrate.set_defaults(func=_calibrate)

    demo = command("demo", "one sequential-grasping episode", "One sequential-grasping episode on an object's learned models: a table of\n"
                   "every attempt, OUT/episode.json and the recording OUT/episode.rrd. --world replay:PATH replays the\n"
                   "attempts of a file that --save-attempts PATH wrote (or a real hand's, docs/guide/real-hand.md).")
    demo.add_argument("--object", default="mug", help="a shipped object (box, cylinder, mug) or one trained with `probgrasp train`")
    demo.add_argument("--method", default="informative", type=method_spec,
                      help=f"planner ({', '.join(PLANNERS)}), optionally with options: NAME@OPTION=VALUE, e.g. informative@tau=0.3")
    demo.add_argument("--uncertainty", default="large", choices=list(PRIORS), help="prior over the object's pose")
    demo.add_argument("--attempts", type=positive_int, default=5, help="at most this many grasp attempts")
    demo.add_argument("--particles", type=positive_int, default=1000, help="belief particles")
    demo.add_argument("--seed", type=seed, default=0, help="an int in [0, 2**32 - 1]")
    demo.add_argument("--out", type=directory, default=Path("logs/demo"), help="output directory")
    demo.add_argument("--models-dir", type=existing_directory, default=None, help=MODELS_DIR_HELP)
    demo.add_argument("--world", type=world_spec, default=DEFAULT_WORLD,
                      help="where the grasps are made: pybullet (simulated), mujoco (simulated in MuJoCo: pip install "
                           "probgrasp[mujoco]; the shipped models were learned in PyBullet), or replay:PATH (the attempts recorded "
                           "in PATH, answered only to the grasps that were made); default: pybullet where installed, else mujoco")
    demo.add_argument("--save-attempts", type=output_file, default=None, metavar="PATH",
                      help="write every attempt's result to PATH, one JSON line each, for --world replay:PATH")
    demo.set_defaults(func=_demo)

    grasp = command("grasp", "simulate one grasp and print its sensor readings",
                    "Simulate one grasp of an object at a given pose and print the hand's readings; OUT/grasp.json.")
    grasp.add_argument("--object", default="box", help="a shipped object or one trained with `probgrasp train`")
    grasp.add_argument("--object-x", type=float, default=0.0, help="object pose on the table (m)")
    grasp.add_argument("--object-y", type=float, default=0.01, help="(m)")
    grasp.add_argument("--object-theta", type=float, default=0.0, help="(radians)")
    grasp.add_argument("--x", type=float, default=0.0, help="grasp point (m)")
    grasp.add_argument("--y", type=float, default=0.0, help="(m)")
    grasp.add_argument("--psi", type=float, default=0.0, help="approach direction (radians)")
    grasp.add_argument("--approach", default="side", choices=["side", "top"])
    grasp.add_argument("--spread", type=float, default=0.0, help="finger spread (radians)")
    grasp.add_argument("--seed", type=seed, default=0, help="an int in [0, 2**32 - 1]")
    grasp.add_argument("--world", type=simulator_spec, default=DEFAULT_WORLD,
                       help="the simulator: pybullet or mujoco (default: pybullet where installed, else mujoco)")
    grasp.add_argument("--out", type=directory, default=Path("logs/grasp"), help="output directory")
    grasp.add_argument("--models-dir", type=existing_directory, default=None, help=MODELS_DIR_HELP)
    grasp.set_defaults(func=_grasp)

    view = command("view", "open a recording (.rrd) in the rerun viewer", "Open a recording in the rerun viewer (needs a display, or --web).")
    view.add_argument("file", type=recording_file, help="an .rrd file")
    view.add_argument("--web", action="store_true", help="serve the web viewer instead of opening a window")
    view.set_defaults(func=_view)

    from probgrasp.study import add_arguments

    study = command("study", "the sequential-grasping study (every method on the same true poses)",
                    "The paper's study: success by attempt for every planner, object and uncertainty level;\n"
                    "OUT/results.json, episodes.json, results.md, success.png, entropy.png, recordings/.")
    add_arguments(study)
    study.set_defaults(func=_study)
    return parser


def _check(parser: argparse.ArgumentParser, args) -> None:
    """What argparse cannot check alone, before any work."""
    sub = parser.commands[args.command]
    if args.command == "train":
        from probgrasp.sim.objects import check_object_name

        try:
            check_object_name(args.name)
        except ValueError as e:
            sub.error(f"argument --name: {e}")
        if args.mesh.suffix.lower() not in (".obj", ".stl", ".urdf"):
            sub.error(f"argument --mesh: {args.mesh} is neither OBJ, STL nor URDF")
        if args.mesh.suffix.lower() != ".urdf":
            from probgrasp.sim.meshes import read_mesh

            try:
                read_mesh(args.mesh)
            except ValueError as e:
                sub.error(f"argument --mesh: {e}")
        unknown = [t for t in args.types.split(",") if t not in ("side", "top")]
        if unknown:
            sub.error(f"argument --types: unknown grasp types {', '.join(unknown)}; known: side, top")
    if args.command == "build-models" and args.object is not None:
        from probgrasp.paths import shipped_models_dir

        if not (shipped_models_dir() / args.object / "recipe.toml").is_file():
            sub.error(f"argument --object: no shipped recipe for {args.object!r} (models/{args.object}/recipe.toml); give a recipe file")
    if args.command == "calibrate":
        _check_object(sub, args.object, args.models_dir, argument="object")
    if args.command in ("demo", "grasp"):
        _check_object(sub, args.object, args.models_dir)
    if args.command == "study":
        from probgrasp.study import check_arguments, check_output, merge_inputs

        if args.merge is None:
            check_arguments(sub, args)
        else:
            check_output(sub, args.out)
            try:
                merge_inputs(args.merge)
            except ValueError as e:
                sub.error(f"argument --merge: {e}")
    if getattr(args, "models_dir", None) is not None:
        from probgrasp.paths import user_models_dir

        try:
            user_models_dir(args.models_dir)
        except ValueError as e:
            sub.error(f"argument --models-dir: {e}")


def main(argv=None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        (parser.commands[args.command] if args.command else parser).error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.command is None:
        parser.error("choose a command: " + ", ".join(parser.commands))
    args.argv = None if argv is None else list(argv)
    from probgrasp.gp.checkpoint import CheckpointError
    _check(parser, args)
    try:
        return args.func(args)
    except (FileNotFoundError, ModuleNotFoundError, ValueError, CheckpointError) as e:  # a RecipeError is a ValueError
        print(f"probgrasp {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
