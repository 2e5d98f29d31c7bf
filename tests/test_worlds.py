"""Worlds: every world passes the conformance checks (``tests/world_conformance.py``); the replay
world serves recorded attempts only to the grasps that were made, and an episode replayed from
the attempts it recorded ends with the same belief."""

import dataclasses
import importlib.util
import json
import math
from pathlib import Path

import pytest

import world_conformance as conformance
from simulators import HAS_PYBULLET, SIMULATOR, needs_mujoco, needs_pybullet
from probgrasp.episode import run_episode
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import large_uncertainty
from probgrasp.sim.attempts import AttemptLog, attempt_record, read_attempts
from probgrasp.sim.replay import ReplayMismatch, ReplayWorld
from probgrasp.sim.worlds import open_world, parse_world

POSE = (0.0, 0.01, 0.0)
# A side grasp that holds, an off-centre top grasp that touches and fails, a grasp that misses (beyond
# the box's reach, executed as a miss).
ATTEMPTS = [(Grasp(0.0, 0.0, 0.0), POSE), (Grasp(0.0, 0.05, 0.0, "top"), POSE), (Grasp(0.0, 0.3, 0.0), POSE)]
SMALL = dict(num_particles=120, planner_options={"num_grasps": 30, "num_samples": 4})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The ``ATTEMPTS`` made in a simulator (PyBullet where installed): their results, and files of
    them with and without the true poses."""
    folder = tmp_path_factory.mktemp("attempts")
    with open_world(SIMULATOR, "box", seed=0) as world:
        results = conformance.run(world, ATTEMPTS)
    files = {}
    for name, pose_known in (("known", True), ("unknown", False)):
        with AttemptLog(folder / f"{name}.jsonl") as log:
            for result in results:
                log.write(result, pose_known=pose_known)
        files[name] = log.path
    return results, files


@pytest.fixture(scope="module", params=[pytest.param("pybullet", marks=needs_pybullet), pytest.param("mujoco", marks=needs_mujoco), "replay",
                                        "replay-without-poses"])
def case(request, recorded):
    _, files = recorded
    make = {"pybullet": lambda: open_world("pybullet", "box", seed=0), "mujoco": lambda: open_world("mujoco", "box", seed=0),
            "replay": lambda: ReplayWorld(files["known"]), "replay-without-poses": lambda: ReplayWorld(files["unknown"])}[request.param]
    return conformance.WorldCase(request.param, "box", make, ATTEMPTS)


@pytest.mark.parametrize("check", conformance.CHECKS, ids=[c.__name__ for c in conformance.CHECKS])
def test_world_conforms(case, check):
    check(case)


def test_the_cases_attempts_hold_miss_and_touch(recorded):
    """The conformance cases exercise a hold, an off-centre touch and a miss."""
    results, _ = recorded
    assert [r.stable for r in results] == [True, False, False]
    assert results[1].touched and not results[2].touched


# -- the file of attempts ---------------------------------------------------------------------------


def test_a_file_holds_one_json_line_per_attempt_and_reads_back_equal(recorded):
    results, files = recorded
    lines = files["known"].read_text().splitlines()
    assert len(lines) == len(results)
    first = json.loads(lines[0])
    assert first["object"] == "box" and first["grasp"] == ATTEMPTS[0][0].to_dict() and "trajectory" not in first
    assert [a.result for a in read_attempts(files["known"])] == results  # JSON floats round-trip exactly
    unknown = read_attempts(files["unknown"])
    assert json.loads(files["unknown"].read_text().splitlines()[0])["object_pose"] is None
    assert not any(a.pose_known for a in unknown)
    assert [a.result.joint_angles for a in unknown] == [r.joint_angles for r in results]


def write_lines(path, lines):
    path.write_text("".join((line if isinstance(line, str) else json.dumps(line)) + "\n" for line in lines))
    return path


@pytest.mark.parametrize("edit, error, match", [
    (lambda lines: lines[:1] + ["{not json"], ValueError, "line 2: not valid JSON"),
    (lambda lines: [{**lines[0], "pad_contacts": ["yes"] * 7}], TypeError, "line 1: GraspResult.pad_contacts entry must be true or false"),
    (lambda lines: [{**lines[0], "joint_angles": [0.1] * 5}], ValueError, "line 1: GraspResult.joint_angles must have 6 entries"),
    (lambda lines: [{k: v for k, v in lines[0].items() if k != "stable"}], ValueError, r"line 1: GraspResult fields missing: \['stable'\]"),
    (lambda lines: [lines[0], {**lines[1], "object": "mug"}], ValueError, "line 2: an attempt of the 'mug'; .* of the 'box'"),
    (lambda lines: [[1, 2, 3]], ValueError, "line 1: an attempt must be a JSON object"),
    (lambda lines: ["", "  "], ValueError, "holds no attempts"),
])
def test_a_bad_file_is_refused_naming_the_line(recorded, tmp_path, edit, error, match):
    _, files = recorded
    lines = [json.loads(line) for line in files["known"].read_text().splitlines()]
    path = write_lines(tmp_path / "bad.jsonl", edit(lines))
    with pytest.raises(error, match=match):
        ReplayWorld(path)


def test_a_missing_file_is_refused():
    with pytest.raises(FileNotFoundError, match="no attempts file at /no/such.jsonl"):
        ReplayWorld("/no/such.jsonl")


def test_an_attempt_log_is_put_in_place_whole_or_not_at_all(recorded, tmp_path):
    results, _ = recorded
    path = tmp_path / "log.jsonl"
    with pytest.raises(KeyboardInterrupt):
        with AttemptLog(path) as log:
            log.write(results[0])
            raise KeyboardInterrupt
    assert not path.exists() and list(tmp_path.iterdir()) == []  # nothing half-written, no temporary left
    with AttemptLog(path) as log:
        log.write(results[0])
        assert not path.exists()  # in place only once closed
        with pytest.raises(ValueError, match="one object per file"):
            log.write(dataclasses.replace(results[1], object="mug"))
        with pytest.raises(TypeError, match="an attempt is a GraspResult"):
            log.write(results[1].to_dict())
    assert len(path.read_text().splitlines()) == 1 and log.num_attempts == 1
    with pytest.raises(RuntimeError, match="closed"):
        log.write(results[1])
    with pytest.raises(ValueError, match="is a directory"):
        AttemptLog(tmp_path)


def test_attempt_record_drops_the_trajectory_and_an_unknown_pose(recorded):
    results, _ = recorded
    traced = dataclasses.replace(results[0], trajectory=[{"t": 0.0}])
    assert "trajectory" not in attempt_record(traced)
    assert attempt_record(traced)["object_pose"] == list(POSE) and attempt_record(traced, pose_known=False)["object_pose"] is None


# -- matching ------------------------------------------------------------------------------------


def test_replay_serves_the_attempts_in_order_and_only_those(recorded):
    results, files = recorded
    with ReplayWorld(files["known"], object="box") as world:
        assert world.recorded_pose == list(POSE)
        with pytest.raises(ReplayMismatch, match=r"attempt 1 of .* made the grasp .* cannot be replayed"):
            world.execute(ATTEMPTS[1][0], Pose2D(*POSE))  # the second attempt's grasp, asked first
        assert conformance.run(world, ATTEMPTS) == results  # the refused call served nothing
        with pytest.raises(ReplayMismatch, match="holds 3 attempts, all served"):
            world.execute(*ATTEMPTS[0])


@pytest.mark.parametrize("change, served", [
    ({"x": 0.5e-6}, True), ({"psi": 0.8e-6}, True),  # within the tolerances
    ({"x": 2e-6}, False), ({"y": -1e-3}, False), ({"psi": 2e-6}, False), ({"spread": 0.1}, False), ({"approach": "top"}, False),
])
def test_a_grasp_is_matched_within_the_tolerances(recorded, change, served):
    _, files = recorded
    recorded_grasp = ATTEMPTS[0][0].to_dict()
    grasp = Grasp(**{**recorded_grasp, **{k: (recorded_grasp[k] + v if not isinstance(v, str) else v) for k, v in change.items()}})
    world = ReplayWorld(files["known"])
    if served:
        assert world.execute(grasp, Pose2D(*POSE)).grasp == recorded_grasp
    else:
        with pytest.raises(ReplayMismatch, match="cannot be replayed"):
            world.execute(grasp, Pose2D(*POSE))
        assert world.num_served == 0


def test_a_recorded_pose_must_be_the_one_given_an_unrecorded_one_is_filled_in(recorded):
    _, files = recorded
    elsewhere = (0.02, 0.01, 0.0)
    with pytest.raises(ReplayMismatch, match=r"attempt 1 .* object at \(0.0000, 0.0100, 0.0000\), not at \(0.0200"):
        ReplayWorld(files["known"]).execute(ATTEMPTS[0][0], Pose2D(*elsewhere))
    assert ReplayWorld(files["known"]).check_object_pose((0.0, 0.01, 2 * math.pi)) == pytest.approx((0.0, 0.01, 0.0))  # wrapped
    without = ReplayWorld(files["unknown"])
    assert without.recorded_pose is None
    assert without.execute(ATTEMPTS[0][0], Pose2D(*elsewhere)).object_pose == pytest.approx(list(elsewhere))


def test_a_replay_of_another_object_or_bad_tolerances_is_refused(recorded):
    _, files = recorded
    with pytest.raises(ValueError, match="records attempts on the 'box', not the 'mug'"):
        ReplayWorld(files["known"], object="mug")
    for bad in (-1.0, math.nan, "0.1"):
        with pytest.raises(ValueError, match="position_tolerance must be a finite number >= 0"):
            ReplayWorld(files["known"], position_tolerance=bad)


def test_world_specs(recorded):
    _, files = recorded
    assert parse_world(SIMULATOR) == (SIMULATOR, None)
    assert parse_world(f"replay:{files['known']}") == ("replay", files["known"])
    for spec, error, match in (("gazebo", ValueError, "unknown world 'gazebo'; known: pybullet, mujoco, replay:PATH"),
                               ("pybullet:x", ValueError, "unknown world"), ("mujoco:x", ValueError, "unknown world"),
                               ("replay:", ValueError, "needs the attempts file"),
                               ("replay:/no/such.jsonl", FileNotFoundError, "no attempts file at /no/such.jsonl"),
                               (3, ValueError, "a world is a World or one of")):
        with pytest.raises(error, match=match):
            parse_world(spec)
    with open_world(f"replay:{files['known']}", "box") as world:
        assert isinstance(world, ReplayWorld)
    if HAS_PYBULLET:
        from probgrasp.sim.world import GraspWorld

        with open_world("pybullet", "box", seed=4) as world:
            assert isinstance(world, GraspWorld) and world.seed == 4


@needs_mujoco
def test_the_mujoco_world_by_name():
    from probgrasp.sim.mujoco_world import MuJoCoWorld

    assert parse_world("mujoco") == ("mujoco", None)
    with open_world("mujoco", "cylinder", seed=3) as world:
        assert isinstance(world, MuJoCoWorld) and world.seed == 3 and world.object_name == "cylinder"


def without_mujoco(monkeypatch):
    """This process as if the mujoco package were not installed."""
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mujoco" else find_spec(name, *a))


def test_the_mujoco_world_without_mujoco_says_how_to_install_it(monkeypatch, capsys):
    import probgrasp.gp.checkpoint as checkpoint
    from probgrasp.cli import main

    without_mujoco(monkeypatch)
    with pytest.raises(ModuleNotFoundError, match=r"needs the mujoco package, which is not installed: pip install probgrasp\[mujoco\]"):
        parse_world("mujoco")
    monkeypatch.setattr(checkpoint, "load_models", lambda *a, **k: pytest.fail("models loaded before the world was checked"))
    with pytest.raises(ModuleNotFoundError, match=r"pip install probgrasp\[mujoco\]"):
        run_episode(large_uncertainty(), "box", "stability", world="mujoco")
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--world", "mujoco"])
    assert exit_.value.code == 2 and "argument --world: world 'mujoco' needs the mujoco package" in capsys.readouterr().err


def without_pybullet(monkeypatch):
    """This process as if the pybullet package were not installed (and not yet imported)."""
    import sys

    import probgrasp.sim

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pybullet" else find_spec(name, *a))
    monkeypatch.setitem(sys.modules, "pybullet", None)  # importing it fails as a missing module does
    for name in ("probgrasp.sim.bullet", "probgrasp.sim.world"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    for name in ("bullet", "world"):
        monkeypatch.delattr(probgrasp.sim, name, raising=False)


def test_the_pybullet_world_without_pybullet_says_what_to_use_instead(monkeypatch, capsys, tmp_path):
    from probgrasp.cli import main
    from probgrasp.sim import meshes
    from probgrasp.sim.custom import create_object

    without_pybullet(monkeypatch)
    use = r"needs the pybullet package, which is not installed .*: use --world mujoco \(pip install probgrasp\[mujoco\]\)"
    with pytest.raises(ModuleNotFoundError, match=use):
        parse_world("pybullet")
    with pytest.raises(ModuleNotFoundError, match=use):
        from probgrasp.sim import GraspWorld  # noqa: F401
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--world", "pybullet"])
    assert exit_.value.code == 2 and "argument --world: world 'pybullet' needs the pybullet package" in capsys.readouterr().err
    with pytest.raises(ModuleNotFoundError, match=r"is concave: probgrasp splits .* V-HACD, and pybullet is not installed"):
        meshes.decompose(tmp_path / "duck.obj", tmp_path / "parts.obj", tmp_path / "vhacd.log")
    with pytest.raises(ModuleNotFoundError, match=r"describing the URDF object .* measures it in PyBullet, and pybullet is not"):
        create_object("thing", Path(__file__).parents[1] / "models" / "objects" / "mug.urdf", tmp_path / "thing")


# -- episodes ------------------------------------------------------------------------------------


def belief_rows(path):
    """Particles' planar positions and weights after the prior and each attempt, from an
    episode's recording."""
    from probgrasp.record import read_recording

    particles = read_recording(path)["world/belief/particles"]
    rows = [(p, w) for p, w in zip(particles["Points3D:positions"], particles["weight"]) if w is not None]
    return [[v for q in p for v in q[:2]] for p, _ in rows], [w for _, w in rows]


def without_timings(episode) -> list[dict]:
    return [{k: v for k, v in a.items() if k != "timings"} for a in episode.to_dict()["attempts"]]


@pytest.mark.parametrize("motion", ["static", "physical"])
def test_an_episode_replayed_from_its_attempts_ends_with_the_same_belief(tmp_path, motion):
    """The key property: the readings recorded by a live episode, replayed through
    ``run_episode`` with the same seed, prior and method, give the same planner choices and the
    same belief after every attempt (particles and weights), to floating-point tolerance."""
    args = dict(true_pose=(0.012, -0.008, 0.5), attempts=3, seed=5, motion=motion, stop_on_success=False, **SMALL)
    attempts = tmp_path / "attempts.jsonl"
    live = run_episode(large_uncertainty(), "box", "informative", recording=tmp_path / "live.rrd", save_attempts=attempts, **args)
    assert len(read_attempts(attempts)) == live.attempts_used
    replayed = run_episode(large_uncertainty(), "box", "informative", recording=tmp_path / "replay.rrd", world=f"replay:{attempts}", **args)
    assert without_timings(replayed) == without_timings(live)  # grasps, readings, belief summaries, pose errors
    (live_points, live_weights), (replay_points, replay_weights) = belief_rows(tmp_path / "live.rrd"), belief_rows(tmp_path / "replay.rrd")
    assert len(live_weights) == live.attempts_used + 1 and len(live_weights[0]) == 120
    for a, b in zip(live_points, replay_points):
        assert a == pytest.approx(b, abs=1e-6)
    for a, b in zip(live_weights, replay_weights):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-15)
    assert live_points[0] != live_points[-1]  # the attempts did move the belief (resampled: its weights may be uniform again)


def test_a_replay_with_another_planner_is_refused_and_saves_nothing(tmp_path):
    args = dict(true_pose=(0.012, -0.008, 0.5), attempts=2, seed=5, **SMALL)
    attempts = tmp_path / "attempts.jsonl"
    run_episode(large_uncertainty(), "box", "stability", save_attempts=attempts, **args)
    again = tmp_path / "again.jsonl"
    with pytest.raises(ReplayMismatch, match="a planner that chooses another grasp than the one made cannot be replayed"):
        run_episode(large_uncertainty(), "box", "random", world=f"replay:{attempts}", save_attempts=again, **args)
    assert not again.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["attempts.jsonl"]
    with pytest.raises(ReplayMismatch, match="pass the recording's pose as the episode's true pose"):
        run_episode(large_uncertainty(), "box", "stability", world=ReplayWorld(attempts), **{**args, "true_pose": (0.0, 0.0, 0.0)})
    world = ReplayWorld(attempts)  # an instance: the episode uses it and leaves it open
    episode = run_episode(large_uncertainty(), "box", "stability", world=world, **{**args, "true_pose": world.recorded_pose})
    assert world.num_served == episode.attempts_used and world._open


@pytest.mark.parametrize("world, error, match", [
    ("gazebo", ValueError, "unknown world 'gazebo'"),
    ("replay:/no/such.jsonl", FileNotFoundError, "no attempts file"),
    (object(), TypeError, "world must be a World or a spec string"),
])
def test_run_episode_refuses_a_bad_world_before_any_work(world, error, match, monkeypatch):
    import probgrasp.gp.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "load_models", lambda *a, **k: pytest.fail("models loaded before the world was checked"))
    with pytest.raises(error, match=match):
        run_episode(large_uncertainty(), "box", "stability", world=world)


def test_run_episode_refuses_a_world_of_another_object(recorded):
    _, files = recorded
    with pytest.raises(ValueError, match="the world holds the 'box', not the 'mug'"):
        run_episode(large_uncertainty(), "mug", "stability", world=ReplayWorld(files["known"]))


# -- the command line ----------------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--world", "gazebo"], "argument --world: unknown world 'gazebo'; known: pybullet, mujoco, replay:PATH"),
    (["--world", "replay:/no/such.jsonl"], "argument --world: world 'replay:/no/such.jsonl': no attempts file at /no/such.jsonl"),
    (["--world", "replay:"], "argument --world: world 'replay:': a replay needs the attempts file"),
])
def test_demo_refuses_a_bad_world(argv, message, capsys):
    from probgrasp.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["demo", *argv])
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_demo_saves_its_attempts_and_replays_them(tmp_path, capsys):
    from probgrasp.cli import main

    common = ["demo", "--object", "box", "--method", "stability@num_grasps=30", "--particles", "100", "--attempts", "2", "--seed", "2"]
    attempts = tmp_path / "attempts.jsonl"
    assert main([*common, "--out", str(tmp_path / "live"), "--save-attempts", str(attempts)]) == 0
    assert f"wrote {attempts}" in capsys.readouterr().out
    assert main([*common, "--out", str(tmp_path / "replay"), "--world", f"replay:{attempts}"]) == 0
    assert "world replay:" in capsys.readouterr().out
    live, replayed = (json.loads((tmp_path / run / "episode.json").read_text()) for run in ("live", "replay"))
    assert [{k: v for k, v in a.items() if k != "timings"} for a in replayed["attempts"]] == \
        [{k: v for k, v in a.items() if k != "timings"} for a in live["attempts"]]
    assert main([*common[:2], "mug", *common[3:], "--out", str(tmp_path / "mug"), "--world", f"replay:{attempts}"]) == 1
    assert "records attempts on the 'box', not the 'mug'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*common, "--save-attempts", str(tmp_path)])
    assert "argument --save-attempts: " in capsys.readouterr().err


# -- the guide ------------------------------------------------------------------------------------


def test_the_real_hand_guide_runs(tmp_path, monkeypatch, recorded):
    """Every Python block of docs/guide/real-hand.md, in order, in one namespace; the hand's
    skeleton then passes the conformance checks on a driver that replays the simulator's attempts."""
    import re
    from pathlib import Path

    page = Path(__file__).resolve().parents[1] / "docs" / "guide" / "real-hand.md"
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    assert len(blocks) == 3
    monkeypatch.chdir(tmp_path)
    namespace = {}
    for block in blocks:
        exec(compile(block, str(page), "exec"), namespace)
    assert namespace["world"].num_served == namespace["replayed"].attempts_used >= 1 and (tmp_path / "attempts.jsonl").is_file()

    results, _ = recorded
    fields = ("object", "grasp", "object_pose", "trajectory")

    class Driver:  # what a real driver would measure: here, the simulator's readings of the same attempts
        def __init__(self):
            self.readings = iter([{k: v for k, v in r.to_dict().items() if k not in fields} for r in results])

        def attempt(self, grasp):
            return next(self.readings)

    case = conformance.WorldCase("skeleton", "box", lambda: namespace["MyHandWorld"](Driver(), "box"), ATTEMPTS)
    for check in conformance.CHECKS:
        check(case)


# -- sweeps in a world ----------------------------------------------------------------------------


def comparable_episodes(episodes: list[dict]) -> list[dict]:
    """A sweep's episodes without their timings and the two fields that say where a trial's
    attempts came from and went (``world``, ``save_attempts``)."""
    drop = ("world", "save_attempts")
    return [{**e, "trial": {k: v for k, v in e["trial"].items() if k not in drop},
             "attempts": [{k: v for k, v in a.items() if k != "timings"} for a in e["attempts"]]} for e in episodes]


def test_a_study_recorded_with_save_attempts_replays_to_the_same_episodes(tmp_path):
    from probgrasp.runner import Trial
    from probgrasp.study import main as study_main

    tiny = ["--preset", "tiny", "--trials", "1", "--record-trials", "0", "--workers", "1", "--bootstrap", "50", "--quiet"]
    attempts = tmp_path / "attempts"
    live = study_main([*tiny, "--out", str(tmp_path / "live"), "--save-attempts", str(attempts)])
    names = sorted(p.name for p in attempts.iterdir())
    assert names == sorted(Trial("box", "large", m, 0, 0, 0, 2).attempts_file for m in ("stability", "informative"))
    assert names == ["box_large_informative_0.jsonl", "box_large_stability_0.jsonl"]
    replayed = study_main([*tiny, "--out", str(tmp_path / "replay"), "--world", f"replay:{attempts}"])
    assert replayed["config"]["world"] == f"replay:{attempts}" and live["config"]["world"] == SIMULATOR
    live_episodes, replayed_episodes = (json.loads((tmp_path / run / "episodes.json").read_text()) for run in ("live", "replay"))
    assert replayed_episodes[0]["trial"]["world"] == f"replay:{attempts / names[1]}"
    assert comparable_episodes(replayed_episodes) == comparable_episodes(live_episodes)
    assert replayed["rows"] == live["rows"] and replayed["comparisons"] == live["comparisons"]


def test_a_calibration_recorded_with_save_attempts_replays_to_the_same_episodes(tmp_path):
    from experiments import calibration

    tiny = ["--preset", "tiny", "--poses", "1", "--quiet"]
    attempts = tmp_path / "attempts"
    live = calibration.main([*tiny, "--out", str(tmp_path / "live"), "--save-attempts", str(attempts)])
    assert sorted(p.name for p in attempts.iterdir()) == ["box_large_stability_0.jsonl"]
    replayed = calibration.main([*tiny, "--out", str(tmp_path / "replay"), "--world", f"replay:{attempts}"])
    assert replayed["config"]["world"] == f"replay:{attempts}"
    assert comparable_episodes(replayed["episodes"]) == comparable_episodes(live["episodes"])
    assert len(live["episodes"][0]["attempts"]) == 2 and replayed["rows"] == live["rows"]


@pytest.mark.parametrize("world, message", [
    ("gazebo", "argument --world: unknown world 'gazebo'; known: pybullet, mujoco, replay:PATH"),
    ("replay:", "argument --world: world 'replay:': a sweep's replay needs the directory of its trials' attempts files"),
    ("replay:/no/such", "argument --world: world 'replay:/no/such': no directory at /no/such"),
    ("replay:EMPTY", "of the 2 trials have no attempts file in"),
])
@pytest.mark.parametrize("command", ["study", "calibration"])
def test_a_sweep_refuses_a_bad_world_before_any_work(tmp_path, capsys, monkeypatch, command, world, message):
    import probgrasp.runner as runner
    from experiments import calibration
    from probgrasp.study import main as study_main

    (tmp_path / "empty").mkdir()
    world = world.replace("EMPTY", str(tmp_path / "empty"))
    monkeypatch.setattr(runner, "run_trial", lambda trial: pytest.fail("a trial ran before the world was checked"))
    main = study_main if command == "study" else calibration.main
    argv = ["--preset", "tiny", "--quiet", "--out", str(tmp_path / "out"), "--world", world]
    with pytest.raises(SystemExit) as exit_:
        main(argv + (["--trials", "1"] if command == "study" else ["--methods", "stability,informative", "--poses", "1"]))
    assert exit_.value.code == 2 and message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_trial_in_the_default_world_keeps_the_key_of_journals_written_before(tmp_path):
    from probgrasp.runner import Journal, Trial, in_world, run_trials, trial_key

    trial = Trial("box", "large", "stability", 0, 1, 2, 1, 120, 30, 4, world="pybullet")  # the default where PyBullet is installed
    before = {k: v for k, v in dataclasses.asdict(trial).items() if k not in ("world", "save_attempts")}  # the fields a journal had
    assert trial_key(trial) == json.dumps(before, sort_keys=True)
    journal = tmp_path / "journal.jsonl"
    Journal(journal).append(json.dumps(before, sort_keys=True), {"from": "the journal"})
    assert run_trials([trial], workers=1, progress=False, journal=journal) == [{"from": "the journal"}]  # resumed, not run
    mujoco, saved = in_world([trial], "mujoco")[0], in_world([trial], save_attempts=tmp_path)[0]
    assert mujoco.world == "mujoco" and trial_key(mujoco) != trial_key(trial) and '"world": "mujoco"' in trial_key(mujoco)
    assert saved.save_attempts == str(tmp_path / "box_large_stability_0.jsonl") and trial_key(saved) != trial_key(trial)
    replayed = in_world([trial], f"replay:{tmp_path}")[0]
    assert replayed.world == f"replay:{tmp_path / 'box_large_stability_0.jsonl'}"


@pytest.mark.parametrize("command", ["study", "calibration"])
def test_a_sweep_refuses_a_save_attempts_directory_it_cannot_write(tmp_path, capsys, command):
    from experiments import calibration
    from probgrasp.study import main as study_main

    (tmp_path / "file").write_text("keep")
    with pytest.raises(SystemExit) as exit_:
        (study_main if command == "study" else calibration.main)(
            ["--preset", "tiny", "--quiet", "--out", str(tmp_path / "out"), "--save-attempts", str(tmp_path / "file" / "attempts")])
    assert exit_.value.code == 2 and "argument --save-attempts: " in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_demo_notes_models_of_another_world(tmp_path, capsys, monkeypatch):
    from probgrasp.cli import main
    from probgrasp.gp.checkpoint import load_models

    models = load_models("box")
    assert models.world == "pybullet"  # the shipped sidecar's recipe names it
    elsewhere = "mujoco" if SIMULATOR == "pybullet" else "pybullet"
    models.metadata = {**models.metadata, "world": elsewhere}  # as if learned in the other simulator
    monkeypatch.setattr("probgrasp.gp.checkpoint.load_models", lambda *a, **k: models)
    argv = ["demo", "--object", "box", "--method", "stability@num_grasps=20", "--particles", "60", "--attempts", "1"]  # the default world
    assert main([*argv, "--out", str(tmp_path / "other")]) == 0
    out = capsys.readouterr().out
    assert f"note: the grasps are made in {SIMULATOR}, the models were learned elsewhere (the box's in {elsewhere})" in out
    models.metadata = {**models.metadata, "world": SIMULATOR}
    assert main([*argv, "--out", str(tmp_path / "same")]) == 0
    assert "note:" not in capsys.readouterr().out


@needs_pybullet  # the box's recipe names PyBullet
def test_probgrasp_calibrate_records_its_attempts_and_replays_them(tmp_path, capsys):
    from probgrasp.cli import main

    common = ["calibrate", "box", "--seed", "5", "--episodes", "1", "--workers", "1", "--quiet"]
    attempts = tmp_path / "attempts"
    assert main([*common, "--out", str(tmp_path / "live"), "--save-attempts", str(attempts)]) == 0
    assert sorted(p.name for p in attempts.iterdir()) == ["box_large_stability_0.jsonl"]  # the box's recipe reports on stability at large
    assert main([*common, "--out", str(tmp_path / "replay"), "--world", f"replay:{attempts}"]) == 0
    live, replayed = (json.loads((tmp_path / run / "box" / "calibration_report.json").read_text()) for run in ("live", "replay"))
    assert live["world"] == "pybullet" and replayed["world"] == f"replay:{attempts}"  # the recipe's world, then the replay
    assert replayed["rows"] == live["rows"] and len(live["rows"]) == 9  # x, y, theta after each of the 3 attempts
    (attempts / "box_large_stability_0.jsonl").unlink()
    assert main([*common, "--out", str(tmp_path / "missing"), "--world", f"replay:{attempts}"]) == 1
    assert "1 of the 1 trials have no attempts file" in capsys.readouterr().err


@needs_mujoco
@needs_pybullet  # compared with PyBullet's
def test_a_study_on_mujoco_makes_its_grasps_there_and_warns_once_of_the_models_world(tmp_path):
    import warnings

    from probgrasp.episode import ModelsWorldWarning
    from probgrasp.study import main as study_main

    tiny = ["--preset", "tiny", "--methods", "stability", "--trials", "1", "--record-trials", "0", "--workers", "1", "--bootstrap", "50",
            "--quiet"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mujoco = study_main([*tiny, "--out", str(tmp_path / "mujoco"), "--world", "mujoco"])
    said = [w for w in caught if issubclass(w.category, ModelsWorldWarning)]
    assert len(said) == 1 and "the grasps are made in mujoco" in str(said[0].message)  # once for the sweep, not per trial
    study_main([*tiny, "--out", str(tmp_path / "pybullet")])
    (live,), (other,) = (json.loads((tmp_path / run / "episodes.json").read_text()) for run in ("mujoco", "pybullet"))
    assert mujoco["config"]["world"] == live["trial"]["world"] == "mujoco" and other["trial"]["world"] == "pybullet"
    assert live["true_pose"] == other["true_pose"]  # the same problem, in another simulator
    assert live["attempts"][0]["joint_angles"] != other["attempts"][0]["joint_angles"]


def test_a_sweep_removes_the_attempts_logs_a_killed_run_left_half_written(tmp_path):
    from probgrasp.runner import sweep_output
    from probgrasp.sim.attempts import AttemptLog

    attempts = tmp_path / "attempts"
    cut = AttemptLog(attempts / "box_large_stability_0.jsonl")  # a trial killed mid-episode: its temporary file stays
    cut._file.close()
    kept = attempts / "box_large_stability_1.jsonl"
    kept.write_text("{}\n")
    assert len(list(attempts.glob(".*.tmp"))) == 1
    with sweep_output(tmp_path / "out", attempts_dir=attempts):
        pass
    assert sorted(p.name for p in attempts.iterdir()) == [kept.name]
