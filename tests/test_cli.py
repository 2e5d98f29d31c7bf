"""The command line: commands, help, and arguments checked before any work."""

import subprocess
import sys
from pathlib import Path

import pytest
from simulators import needs_pybullet

from probgrasp.cli import main

COMMANDS = ("train", "build-models", "calibrate", "demo", "grasp", "view", "study")
# A file the mesh argument accepts (an existing URDF), outside the tests' empty working directories.
SOME_URDF = str(Path(__file__).resolve().parents[1] / "models" / "hand" / "bh8.urdf")


def _error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: probgrasp {command}")
    if command != "view":
        assert "--models-dir" in text


def test_top_level_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert all(c in text for c in COMMANDS)


def test_unknown_option_is_reported_as_such(capsys):
    assert "unrecognized arguments: --flag" in _error(capsys, ["--flag"])
    err = _error(capsys, ["demo", "--flag", "1"])
    assert "probgrasp demo: error: unrecognized arguments: --flag 1" in err
    assert "choose a command" in _error(capsys, [])


@pytest.mark.parametrize("argv, message", [
    (["demo", "--particles", "0"], "argument --particles: must be a positive integer, got 0"),
    (["demo", "--attempts", "0"], "argument --attempts: must be a positive integer, got 0"),
    (["demo", "--attempts", "-2"], "argument --attempts: must be a positive integer, got -2"),
    (["demo", "--particles", "many"], "argument --particles: must be a positive integer, got 'many'"),
    (["demo", "--object", "teapot"], "argument --object: unknown object 'teapot'"),
    (["grasp", "--object", "teapot"], "argument --object: unknown object 'teapot'"),
    (["train", "--grasps", "-5", "--mesh", "absent.obj", "--name", "x"], "argument --grasps: must be a positive integer, got -5"),
    (["train", "--iterations", "0", "--mesh", SOME_URDF, "--name", "x"], "argument --iterations: must be a positive integer, got 0"),
    (["train", "--mesh", "absent.obj", "--name", "x"], "argument --mesh: no file at absent.obj"),
    (["train"], "the following arguments are required: --mesh, --name"),
    (["train", "--mesh", SOME_URDF, "--name", "x", "--object", "box"], "unrecognized arguments: --object box"),  # no train --object: build-models
    (["train", "--mesh", SOME_URDF, "--name", "x", "--types", "side,under"], "unknown grasp types under"),
    (["build-models"], "one of the arguments recipe --object is required"),
    (["build-models", "absent.toml"], "argument recipe: no file at absent.toml"),
    (["build-models", "--object", "teapot"], "argument --object: no shipped recipe for 'teapot'"),
    (["build-models", "--object", "box", "--workers", "0"], "argument --workers: must be a positive integer, got 0"),
    (["calibrate", "box"], "the following arguments are required: --seed"),
    (["calibrate", "box", "--seed", "-1"], "argument --seed: must be an int in [0, 2**32 - 1], got '-1'"),
    (["calibrate", "teapot", "--seed", "1"], "unknown object 'teapot'"),
    (["calibrate", "teapot", "--seed", "1"], "probgrasp calibrate: error: argument object: unknown object 'teapot'"),
    (["study", "--out", "x", "--trials", "0"], "argument --trials: must be a positive integer, got 0"),
    (["study", "--out", "x", "--methods", "informative,psychic"], "argument --methods: unknown method 'psychic'"),
    (["study", "--out", "x", "--methods", "stability,informative@tau=x"], "argument --methods: method 'informative@tau=x': option tau must be a number"),
    (["study", "--out", "x", "--methods", "stability,stability"], "argument --methods: 'stability,stability' names an entry twice"),
    (["study", "--out", "x", "--uncertainty", "huge"], "argument --uncertainty: unknown huge; known: small, large, very_large"),
    (["study", "--out", "x", "--world", "gazebo"], "argument --world: unknown world 'gazebo'; known: pybullet, mujoco, replay:PATH"),
    (["study", "--out", "x", "--world", "replay:absent"], "argument --world: world 'replay:absent': no directory at absent"),
    (["train", "--mesh", SOME_URDF, "--name", "x", "--world", "gazebo"], "argument --world: unknown world 'gazebo' for building models; known: pybullet, mujoco"),
    (["train", "--mesh", SOME_URDF, "--name", "x", "--world", "replay:a.jsonl"], "argument --world: unknown world 'replay:a.jsonl' for building models"),
    (["calibrate", "box", "--seed", "1", "--world", "gazebo"], "argument --world: unknown world 'gazebo'; known: pybullet, mujoco, replay:PATH"),
    (["calibrate", "box", "--seed", "1", "--world", "replay:absent"], "argument --world: world 'replay:absent': no directory at absent"),
    (["view", "absent.rrd"], "argument file: no file at absent.rrd"),
])
def test_bad_arguments_are_clear_errors(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PROBGRASP_MODELS_DIR", str(tmp_path / "models"))
    assert message in _error(capsys, argv)
    assert list(tmp_path.iterdir()) == []  # nothing written, not even an empty output directory


def test_output_path_that_is_a_file_is_refused(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("")
    for argv in (["demo", "--out", str(taken)], ["grasp", "--out", str(taken)], ["study", "--out", str(taken)],
                 ["train", "--mesh", SOME_URDF, "--name", "x", "--models-dir", str(taken)],
                 ["build-models", "--object", "box", "--models-dir", str(taken)], ["calibrate", "box", "--seed", "1", "--out", str(taken)],
                 ["calibrate", "box", "--seed", "1", "--models-dir", str(taken)]):
        assert f"{taken} is a file, not a directory" in _error(capsys, argv)


def test_mesh_needs_a_valid_name(tmp_path, capsys):
    mesh = tmp_path / "part.obj"
    mesh.write_text("v 0 0 0\n")
    assert "the following arguments are required: --name" in _error(capsys, ["train", "--mesh", str(mesh)])
    assert "shipped object" in _error(capsys, ["train", "--mesh", str(mesh), "--name", "box"])
    assert "argument --name" in _error(capsys, ["train", "--mesh", str(mesh), "--name", "a b"])


def test_missing_checkpoint_fails_before_writing(tmp_path, capsys):
    models = tmp_path / "models" / "box"
    models.mkdir(parents=True)
    (models / "models.pt").write_bytes(b"not a checkpoint")
    out = tmp_path / "out"
    assert main(["demo", "--object", "box", "--models-dir", str(tmp_path / "models"), "--out", str(out)]) == 1
    assert "probgrasp demo: error: checkpoint sidecar" in capsys.readouterr().err
    assert not out.exists()


@needs_pybullet
def test_commands_do_not_print_the_pybullet_banner(tmp_path):
    run = subprocess.run([sys.executable, "-m", "probgrasp.cli", "grasp", "--object", "box", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "stable (shake test)" in run.stdout
    assert "pybullet build time" not in run.stdout + run.stderr
