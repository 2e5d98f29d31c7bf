"""The commands' inputs that used to get through to work (or to a raw traceback after it): each
is now an ``error: ...`` naming the option, exit status 2, before anything is run or written."""

import importlib

import pytest

from probgrasp.cli import main
from probgrasp.record import is_recording, view
from probgrasp.sim.installed import DEFAULT_WORLD

EXPERIMENTS = ("belief_accuracy", "benchmark_belief", "benchmark_planning", "benchmark_sim", "calibration", "compare_worlds", "identity",
               "model_accuracy")


def refused(capsys, main_, argv, option) -> str:
    """``main_(argv)`` exits with status 2 naming ``option``, printing nothing to stdout."""
    with pytest.raises(SystemExit) as exit_:
        main_(argv)
    out, err = capsys.readouterr()
    assert exit_.value.code == 2 and option in err and out == "", err
    return err


def experiment(module):
    return importlib.import_module(f"experiments.{module}").main


@pytest.mark.parametrize("seed", ["-1", str(2**32), str(2**70), "1.5"])
@pytest.mark.parametrize("command", [["demo"], ["grasp"], ["calibrate", "box"], ["study", "--out", "OUT"]])
def test_a_seed_outside_32_bits_is_refused_before_the_header(tmp_path, capsys, command, seed):
    argv = [tmp_path.joinpath("out").as_posix() if a == "OUT" else a for a in command]
    if command[0] != "study":
        argv += ["--out", str(tmp_path / "out")]
    refused(capsys, main, argv + ["--seed", seed], "--seed")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("module", ["belief_accuracy", "benchmark_sim", "calibration", "identity", "model_accuracy"])
def test_experiment_seeds_are_checked(tmp_path, capsys, module):
    extra = ["--object", "box"] if module == "model_accuracy" else []
    refused(capsys, experiment(module), extra + ["--seed", "-1", "--out", str(tmp_path / "out")], "--seed")


@pytest.mark.parametrize("argv", [["demo"], ["grasp"], ["calibrate", "box", "--seed", "0"], ["study", "--out", "OUT"]])
def test_a_models_directory_to_read_that_does_not_exist_is_refused(tmp_path, capsys, argv):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    refused(capsys, main, argv + ["--models-dir", str(tmp_path / "no-such-dir")], "--models-dir")
    refused(capsys, experiment("calibration"), ["--models-dir", str(tmp_path / "no-such-dir"), "--out", str(tmp_path / "o")], "--models-dir")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def _out_cases(tmp_path):
    (tmp_path / "file").write_text("keep")
    return {"under a file": (str(tmp_path / "file" / "out"), "is a file"), "in /proc": ("/proc/probgrasp-out", "cannot be written")}


@pytest.mark.parametrize("where", ["under a file", "in /proc"])
@pytest.mark.parametrize("argv", [["demo"], ["grasp"], ["calibrate", "box", "--seed", "0"], ["study"], ["study", "--merge", "x.json"],
                                  ["build-models", "--object", "box", "--models-dir"], ["train", "--mesh", "M", "--name", "n", "--models-dir"]])
def test_an_output_directory_that_cannot_be_written_is_refused_first(tmp_path, capsys, argv, where):
    path, message = _out_cases(tmp_path)[where]
    argv = [str(tmp_path / "file") if a == "M" else a for a in argv]
    option = "--models-dir" if argv[-1] == "--models-dir" else "--out"
    err = refused(capsys, main, argv + ([path] if option == "--models-dir" else ["--out", path]), option)
    assert message in err and (tmp_path / "file").read_text() == "keep"


@pytest.mark.parametrize("where", ["under a file", "in /proc"])
@pytest.mark.parametrize("module", EXPERIMENTS)
def test_experiment_output_directories_that_cannot_be_written_are_refused(tmp_path, capsys, module, where):
    path, message = _out_cases(tmp_path)[where]
    extra = ["--object", "box"] if module == "model_accuracy" else []
    assert message in refused(capsys, experiment(module), extra + ["--out", path], "--out")


def test_train_refuses_a_mesh_that_is_not_obj_and_leaves_no_directory(tmp_path, capsys):
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("v a b c\nv 1 2 3\n")
    err = refused(capsys, main, ["train", "--mesh", str(garbage), "--name", "junk", "--models-dir", str(tmp_path / "models")], "--mesh")
    assert "line 1" in err and "not valid OBJ" in err and not (tmp_path / "models").exists()
    from probgrasp.sim.custom import create_object

    with pytest.raises(ValueError, match="not valid OBJ"):
        create_object("junk", garbage, tmp_path / "models" / "junk")
    assert not (tmp_path / "models").exists()


def _cube(path, size):
    corners = [(x, y, z) for x in (0, size) for y in (0, size) for z in (0, size)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners) + "".join(f"f {a} {b} {c} {d}\n" for a, b, c, d in faces))
    return path


def test_a_description_or_build_that_fails_removes_the_directory_it_created(tmp_path, monkeypatch, capsys):
    from probgrasp.sim.custom import create_object

    with pytest.raises(ValueError, match="cm tall"):  # measured after its files were written
        create_object("tower", _cube(tmp_path / "tower.obj", 1.0), tmp_path / "models" / "tower")
    assert not (tmp_path / "models" / "tower").exists()
    import probgrasp.recipe.build

    def fail(*args, **kwargs):
        raise ValueError("the build failed")

    monkeypatch.setattr(probgrasp.recipe.build, "build", fail)
    models = tmp_path / "models"
    assert main(["train", "--mesh", str(_cube(tmp_path / "cube.obj", 0.06)), "--name", "cube", "--models-dir", str(models), "--quiet"]) == 1
    assert "the build failed" in capsys.readouterr().err and list(models.iterdir()) == []
    (models / "kept").mkdir()  # a directory that was there before is left alone
    assert main(["train", "--mesh", str(tmp_path / "cube.obj"), "--name", "kept", "--models-dir", str(models), "--quiet"]) == 1
    assert (models / "kept" / "object.json").is_file()


def test_train_world_is_the_recipes_it_builds(tmp_path, monkeypatch, capsys):
    import probgrasp.recipe.build

    built = []
    monkeypatch.setattr(probgrasp.recipe.build, "build", lambda recipe, *a, **k: built.append(recipe))
    mesh = _cube(tmp_path / "cube.obj", 0.06)
    for world in ("mujoco", None):
        name = f"cube_{world}"
        argv = ["train", "--mesh", str(mesh), "--name", name, "--models-dir", str(tmp_path / "models"), "--quiet"]
        assert main(argv + (["--world", world] if world else [])) == 0
    assert [r.world for r in built] == ["mujoco", DEFAULT_WORLD] and 'world = "mujoco"' in built[0].text  # pybullet where installed


def test_view_refuses_a_file_that_is_not_a_recording(tmp_path, capsys):
    text = tmp_path / "notes.rrd"
    text.write_text("hello")
    assert "not a rerun recording" in refused(capsys, main, ["view", str(text), "--web"], "argument file")
    assert not is_recording(text) and view(text, web=True) == 1
    assert "not a rerun recording" in capsys.readouterr().err
    from probgrasp.record import EpisodeRecorder

    with EpisodeRecorder(tmp_path / "episode.rrd", "box"):
        pass
    assert is_recording(tmp_path / "episode.rrd")


def test_the_documented_ranges_are_the_enforced_ones():
    import math
    from pathlib import Path

    from probgrasp import checks, priors
    from probgrasp.gp import prediction
    from probgrasp.pose import MAX_PSI
    from probgrasp.sim import procedure

    text = " ".join((Path(__file__).resolve().parents[1] / "docs" / "guide" / "validation.md").read_text().split())
    low, high = prediction.APPROACH_SHORTFALL_RANGE
    documented = [f"`psi` within `[-{MAX_PSI:g}, {MAX_PSI:g}]` rad", "an int in `[0, 2**32 - 1]`",
                  f"`GraspWorld(joint_noise_std=...)` is within `[0, {procedure.MAX_JOINT_NOISE_STD:g}]` rad",
                  "each joint angle within `[-pi, pi]`" if prediction.JOINT_RANGE == (-math.pi, math.pi) else "JOINT_RANGE changed",
                  f"within `[{low:g}, {high:g}]` m",
                  f"`sigma_xy` in `(0, {priors.MAX_SIGMA_XY:g}]` m and `kappa` in `[0, {priors.MAX_KAPPA:.0e}]`".replace("e+", "e"),
                  f"and 0 or at least `{priors.MIN_KAPPA:g}`",
                  "`informative@tau=...` in `[0, 1]`"]
    assert checks.MAX_SEED == 2**32 - 1
    assert [d for d in documented if d not in text] == []
