"""Packaging: the wheel carries the shipped assets, and an installed probgrasp runs anywhere."""

import json
import os
import shutil
import site
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from probgrasp import paths, priors
from probgrasp.gp.checkpoint import FORMAT_VERSION, CheckpointError, checkpoint_path, load_models, object_fingerprint
from probgrasp.likelihood import CALIBRATION_FILE, likelihood_for
from probgrasp.recipe import spec
from probgrasp.sim import hand

REPO = Path(__file__).resolve().parents[1]
SHIPPED = ("box", "cylinder", "mug")


def test_package_list_names_every_package_and_asset_folder():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    code = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "probgrasp").rglob("__init__.py")}
    assets = {f"probgrasp._models.{p.name}" for p in (REPO / "models").iterdir() if p.is_dir() and not p.name.startswith((".", "_"))}
    missing = (code | assets | {"probgrasp._models"}) - listed
    assert not missing, f"add {sorted(missing)} to [tool.setuptools] packages in pyproject.toml"
    assert config["package-dir"] == {"probgrasp._models": "models"}


def test_checkout_finds_the_shipped_assets():
    assert paths.shipped_models_dir() == REPO / "models"
    assert hand.HAND_URDF == REPO / "models" / "hand" / "bh8.urdf" and hand.HAND_URDF.is_file()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_objects_keep_their_fingerprints(name):
    # The fields user objects added (files, centre of mass, canonical grasps...) sit at their
    # defaults for the shipped objects and stay out of the fingerprint.
    sidecar = json.loads((REPO / "models" / name / "models.json").read_text())
    assert object_fingerprint(name) == sidecar["object_fingerprint"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoints_load_as_the_fallback(name, tmp_path, monkeypatch):
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path))  # an empty user directory: the shipped ones are the fallback
    assert checkpoint_path(name) == REPO / "models" / name / "models.pt"
    models = load_models(name)
    assert models.object_name == name and models.grasp_types == ("side", "top")
    assert models.metadata["format_version"] == FORMAT_VERSION


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_objects_carry_their_recipe_and_the_likelihood_record_fitted_for_their_checkpoint(name, tmp_path, monkeypatch):
    # A shipped object is built by its recipe (probgrasp build-models --object NAME), which writes
    # the likelihood's calibration record beside the checkpoint; the two must belong together.
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path))
    recipe = spec.load(REPO / "models" / name / "recipe.toml")
    assert recipe.object == name
    assert (REPO / "models" / name / CALIBRATION_FILE).is_file(), f"models/{name} has no {CALIBRATION_FILE}: rebuild it with `probgrasp build-models --object {name}`"
    models = load_models(name)
    calibration = likelihood_for(models).calibration
    assert calibration.checkpoint_sha256 == models.metadata["checkpoint_sha256"]
    assert calibration.recipe_sha256 == recipe.sha256
    assert set(calibration.types) == set(models.grasp_types)


def test_user_models_dir_order_and_refusals(tmp_path, monkeypatch):
    monkeypatch.delenv(paths.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert paths.user_models_dir() == (tmp_path / "xdg" / "probgrasp" / "models").resolve()
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path / "env"))
    assert paths.user_models_dir() == (tmp_path / "env").resolve()
    assert paths.user_models_dir(tmp_path / "given") == (tmp_path / "given").resolve()
    assert paths.search_dirs(tmp_path / "given") == [(tmp_path / "given").resolve(), REPO / "models"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        paths.user_models_dir(tmp_path / "file")
    with pytest.raises(ValueError, match="inside site-packages"):
        paths.user_models_dir(Path(site.getsitepackages()[0]) / "mine")
    with pytest.raises(TypeError, match="models_dir"):
        paths.user_models_dir(3)


def test_a_user_checkpoint_comes_before_the_shipped_one(tmp_path):
    (tmp_path / "box").mkdir()
    (tmp_path / "box" / "models.pt").write_bytes(b"mine")  # read first: its (missing) sidecar is the error
    assert checkpoint_path("box", models_dir=tmp_path) == (tmp_path / "box" / "models.pt").resolve()
    with pytest.raises(CheckpointError, match=f"sidecar {tmp_path.resolve()}/box/models.json"):
        load_models("box", models_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match=f"looked in {tmp_path.resolve()}"):
        load_models("teapot", models_dir=tmp_path)


def test_missing_models_errors_name_commands_that_exist(tmp_path):
    with pytest.raises(FileNotFoundError) as missing:
        load_models("teapot", models_dir=tmp_path)
    with pytest.raises(ValueError) as unknown:
        priors.unknown_object(["teapot"], models_dir=tmp_path)
    for message in (str(missing.value), str(unknown.value)):
        assert "train_models" not in message and "train --object" not in message, message
        assert "probgrasp train --mesh" in message or "probgrasp build-models" in message, message


def _source_tree(dest: Path) -> Path:
    """What a fresh clone holds for building: the package, the assets, the project files."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.tmp")
    for name in ("probgrasp", "models"):
        shutil.copytree(REPO / name, dest / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, dest / name)
    return dest


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_runs_the_demo_from_anywhere(tmp_path):
    source = _source_tree(tmp_path / "src")
    wheels = tmp_path / "wheels"
    # No build isolation: the build backend (setuptools) comes from this environment, offline.
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w", str(wheels), str(source)],
                   check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = wheels.glob("probgrasp-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for asset in ["hand/bh8.urdf"] + [f"{o}/{f}" for o in SHIPPED for f in ("models.pt", "models.json", "data_side.npz", "data_top.npz",
                                                                            "recipe.toml", CALIBRATION_FILE)]:
        assert f"probgrasp/_models/{asset}" in names
    code = {str(p.relative_to(REPO)) for p in (REPO / "probgrasp").rglob("*.py")}
    assert code <= names, f"missing from the wheel: {sorted(code - names)}"

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], check=True,
                             capture_output=True, text=True).stdout.strip()
    # torch and the other dependencies from this environment, without downloading them again
    # (a .pth line adds a directory but does not run that directory's own .pth files, so this
    # environment's editable probgrasp stays invisible there).
    Path(purelib, "_parent_env.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-build-isolation", "--quiet", str(wheel)],
                   check=True, capture_output=True)

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", paths.ENV_VAR)}
    env[paths.ENV_VAR] = str(tmp_path / "user-models")  # empty: the shipped models are the fallback
    located = subprocess.run([str(python), "-c", "import probgrasp, probgrasp.paths as p; print(probgrasp.__file__); print(p.shipped_models_dir())"],
                             check=True, capture_output=True, text=True, cwd=elsewhere, env=env).stdout.split()
    assert located[0].startswith(purelib) and located[1] == str(Path(purelib) / "probgrasp" / "_models")
    out = elsewhere / "demo"
    run = subprocess.run([str(venv / "bin" / "probgrasp"), "demo", "--particles", "50", "--attempts", "1", "--out", str(out)],
                         capture_output=True, text=True, cwd=elsewhere, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "pybullet build time" not in run.stdout + run.stderr
    episode = json.loads((out / "episode.json").read_text())
    assert episode["object"] == "mug" and len(episode["attempts"]) == 1
    assert (out / "episode.rrd").stat().st_size > 0
