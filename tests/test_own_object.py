"""A researcher's own object: meshes, descriptions, canonical grasps, and a mesh whose models are
built by the default recipe and grasped end to end from the command line."""

import json
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from simulators import PYBULLET_REASON

pybullet_data = pytest.importorskip("pybullet_data", reason=PYBULLET_REASON)

from probgrasp import Grasp, Pose2D, run_episode
from probgrasp.cli import main as cli_main
from probgrasp.gp.checkpoint import FORMAT_VERSION, load_models, object_fingerprint
from probgrasp.likelihood import Calibration, likelihood_for
from probgrasp.canonical import SIDE_DIRECTIONS, TOP_DIRECTIONS, canonical_from_axes, canonical_from_data
from probgrasp.planning.candidates import canonical_grasps
from probgrasp.priors import large_uncertainty
from probgrasp.recipe import spec
from probgrasp.sim import GraspWorld, meshes, objects
from probgrasp.sim.custom import create_object
from probgrasp.sim.objects import OBJECTS, get_object, read_object

DUCK = Path(pybullet_data.getDataPath()) / "duck.obj"  # concave, y up, in decimetres-ish units

CUBE_V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
# Outward-facing triangles of the unit cube (vertex index = 4x + 2y + z).
CUBE_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4],
                   [1, 5, 7], [1, 7, 3]])


@pytest.fixture
def registry(monkeypatch, tmp_path):
    """A fresh process's view: no user object registered, an empty default models directory."""
    monkeypatch.setattr(objects, "_USER_OBJECTS", {})
    monkeypatch.setenv("PROBGRASP_MODELS_DIR", str(tmp_path / "default-models"))


def _write_stl(path: Path, vertices, faces, binary: bool) -> Path:
    tris = vertices[faces]
    if binary:
        body = b"".join(struct.pack("<12fH", 0, 0, 0, *t.ravel(), 0) for t in tris)
        path.write_bytes(b"\0" * 80 + struct.pack("<I", len(tris)) + body)
    else:
        lines = ["solid cube"] + ["facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {a} {b} {c}\n" for a, b, c in t) + "endloop\nendfacet"
                                  for t in tris] + ["endsolid cube"]
        path.write_text("\n".join(lines))
    return path


@pytest.mark.parametrize("binary", [True, False])
def test_stl_reads_as_a_closed_convex_solid(tmp_path, binary):
    vertices, faces = meshes.read_mesh(_write_stl(tmp_path / "cube.stl", CUBE_V, CUBE_F, binary))
    assert vertices.shape == (8, 3) and faces.shape == (12, 3)
    volume, centroid = meshes.volume_and_centroid(vertices, faces)
    assert volume == pytest.approx(1.0) and centroid == pytest.approx([0.5, 0.5, 0.5])
    assert meshes.is_convex(vertices, faces)


def test_obj_polygons_and_negative_indices(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("o a\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_V)
                    + "f -8/1/1 -7/1/1 -5/1/1 -6/1/1\nf 5 7 8 6\nf 1 5 6 2\nf 3 4 8 7\nf 1 3 7 5\nf 2 6 8 4\n")
    vertices, faces = meshes.read_mesh(path)
    assert faces.shape == (12, 3) and faces.min() == 0 and faces.max() == 7
    assert abs(meshes.volume_and_centroid(vertices, faces)[0]) == pytest.approx(1.0)


def test_concave_mesh_is_not_convex():
    vertices, faces = meshes.read_mesh(DUCK)
    assert not meshes.is_convex(vertices, faces)


def test_mesh_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no mesh file"):
        meshes.read_mesh(tmp_path / "absent.obj")
    (tmp_path / "part.ply").write_text("ply")
    with pytest.raises(ValueError, match="neither OBJ nor STL"):
        meshes.read_mesh(tmp_path / "part.ply")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="not a solid"):
        meshes.read_mesh(tmp_path / "flat.obj")


def test_convex_mesh_object_is_described_measured_and_relocatable(tmp_path, registry):
    stl = _write_stl(tmp_path / "brick.stl", CUBE_V * [60, 40, 120], CUBE_F, binary=True)  # millimetres
    spec = create_object("brick", stl, tmp_path / "models" / "brick", scale=0.001, mass=0.2, friction=0.8, symmetry=2)
    assert spec.symmetry == 2
    assert spec.size == pytest.approx((math.hypot(0.03, 0.02), math.hypot(0.03, 0.02), 0.12))
    assert spec.grasp_height == pytest.approx(0.06) and spec.char_length == pytest.approx(0.06)
    assert spec.center_of_mass == pytest.approx((0.0, 0.0, 0.06))
    assert spec.collision_file == spec.mesh_file  # convex: no decomposition
    assert len(spec.canonical_grasps) == 10 and {a for _, a in spec.canonical_grasps} == {"side", "top"}
    sidecar = json.loads((tmp_path / "models" / "brick" / "object.json").read_text())
    assert sidecar["mesh_file"] == "visual.obj" and sidecar["mass"] == 0.2 and sidecar["friction"] == 0.8
    assert sidecar["source"]["path"] == str(stl) and sidecar["source"]["convex"] is True and sidecar["source"]["principal_axis"] == 0.0
    # Moving the directory keeps the description and the fingerprint (the files' hash, not their place).
    moved = shutil.copytree(tmp_path / "models", tmp_path / "elsewhere")
    again = read_object(moved / "brick" / "object.json")
    assert again.mesh_file == str((moved / "brick" / "visual.obj").resolve())
    assert object_fingerprint(again) == object_fingerprint(spec)
    heavier = create_object("brick", stl, tmp_path / "heavy" / "brick", scale=0.001, mass=0.5)
    assert object_fingerprint(heavier) != object_fingerprint(spec)
    # It is simulated like a shipped object; the box-shaped brick is held by a centred side grasp.
    with GraspWorld("brick") as world:
        result = world.execute(Grasp(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    assert result.object == "brick" and result.stable


def test_create_object_refuses_bad_input(tmp_path, registry):
    with pytest.raises(ValueError, match="shipped object"):
        create_object("mug", DUCK, tmp_path / "mug")
    with pytest.raises(ValueError, match="object name"):
        create_object("my duck", DUCK, tmp_path / "d")
    with pytest.raises(ValueError, match="scale must be a positive"):
        create_object("duck", DUCK, tmp_path / "d", scale=0.0)
    with pytest.raises(ValueError, match="mass must be a positive"):
        create_object("duck", DUCK, tmp_path / "d", mass=-1.0)
    with pytest.raises(ValueError, match="symmetry must be a non-negative int"):
        create_object("duck", DUCK, tmp_path / "d", symmetry=-1)
    with pytest.raises(ValueError, match="up must be one of"):
        create_object("duck", DUCK, tmp_path / "d", up="w")
    with pytest.raises(ValueError, match="try --scale"):  # about 1.6 m tall at scale 1
        create_object("duck", DUCK, tmp_path / "d", up="y")
    with pytest.raises(ValueError, match="unknown object 'duck'"):
        get_object("duck")


def test_urdf_object_stands_on_the_table(tmp_path, registry):
    spec = create_object("duck_urdf", Path(pybullet_data.getDataPath()) / "duck_vhacd.urdf", tmp_path / "duck_urdf")
    assert spec.mesh_urdf.endswith("duck_vhacd.urdf") and spec.origin_height > 0 and spec.files_sha256
    with GraspWorld("duck_urdf") as world:
        result = world.execute(Grasp(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    assert len(result.joint_angles) == 6


def test_shipped_objects_keep_their_canonical_grasps():
    default = [(psi, "side") for psi in SIDE_DIRECTIONS] + [(psi, "top") for psi in TOP_DIRECTIONS]
    for name in OBJECTS:
        assert OBJECTS[name].canonical_grasps is None
        assert canonical_grasps(("side", "top"), name) == default
    assert canonical_grasps(("side", "top")) == default


def test_canonical_grasps_follow_the_principal_axes_and_the_stable_data():
    axes = canonical_from_axes(0.3)
    assert [psi for psi, a in axes if a == "side"][0] == pytest.approx(0.3) and len(axes) == 10
    rng = np.random.default_rng(0)
    theta = rng.uniform(-math.pi, math.pi, 400)
    relative = np.stack([np.zeros(400), np.zeros(400), theta], 1)
    held = np.abs(np.angle(np.exp(1j * (-theta - 0.69)))) < 0.15  # only grasps from psi = 0.69 hold, between two axes
    refined = canonical_from_data(axes, {"side": relative}, {"side": held})
    side = [psi for psi, a in refined if a == "side"]
    assert len(side) == 9 and abs(math.remainder(side[0] - 0.69, 2 * math.pi)) < 0.2  # the stable direction, added, first
    assert [g for g in refined if g[1] == "top"] == [g for g in axes if g[1] == "top"]  # no data: kept as they were


@pytest.mark.slow
def test_a_mesh_never_seen_is_trained_and_grasped_from_the_command_line(tmp_path, registry, capsys):
    models_dir = tmp_path / "my-models"
    # The default recipe at a tiny size: 60 grasps per type in round 1, 2 episodes per planner and
    # level in every round of episodes, 40 particles.
    assert cli_main(["train", "--mesh", str(DUCK), "--name", "duck", "--scale", "0.05", "--up", "y", "--mass", "0.2", "--friction", "0.7",
                     "--grasps", "60", "--iterations", "10", "--num-inducing", "8", "--episodes", "2", "--particles", "40", "--workers", "1",
                     "--models-dir", str(models_dir), "--quiet"]) == 0
    folder = models_dir / "duck"
    assert {"object.json", "visual.obj", "collision.obj", "recipe.toml", "data_side.npz", "data_top.npz",
            "models.pt", "models.json", "likelihood.json", "calibration_report.json", "calibration_report.md"} <= {p.name for p in folder.iterdir()}
    description = json.loads((folder / "object.json").read_text())
    assert description["name"] == "duck" and description["shape"] == "mesh"
    assert description["mass"] == 0.2 and description["friction"] == 0.7 and description["collision_file"] == "collision.obj"
    assert description["source"]["convex"] is False and description["source"]["scale"] == 0.05
    assert sum(line.startswith("o ") for line in (folder / "collision.obj").read_text().splitlines()) > 1  # V-HACD parts
    assert 0.05 < description["size"][2] < 0.1 and description["footprint_radius"] < 0.06
    assert len(description["canonical_grasps"]) >= 10
    recipe = spec.load(folder / "recipe.toml")
    assert recipe.object == "duck" and recipe.data.grasps == 60 and recipe.models.types == ("side", "top") and recipe.episodes.particles == 40
    assert recipe.planned.episodes == recipe.fit.episodes == recipe.report.episodes == 2
    sidecar = json.loads((folder / "models.json").read_text())
    assert sidecar["object"] == "duck" and sidecar["format_version"] == FORMAT_VERSION
    # Round 1's simulated grasps, then round 2's: the attempts of the planners' episodes
    # (planned_<type>.npz, absent for a type no planner chose in so few episodes).
    assert any((folder / f"planned_{kind}.npz").is_file() for kind in ("side", "top"))
    for kind in ("side", "top"):
        first = len(np.load(folder / f"data_{kind}.npz")["relative"])
        planned = len(np.load(folder / f"planned_{kind}.npz")["relative"]) if (folder / f"planned_{kind}.npz").is_file() else 0
        assert first == 60 and sidecar["data"][kind]["size"] == first + planned
    calibration = Calibration.load(folder / "likelihood.json")
    assert calibration.checkpoint_sha256 == sidecar["checkpoint_sha256"] and calibration.recipe_sha256 == recipe.sha256
    assert set(calibration.types) == {"side", "top"}
    report = json.loads((folder / "calibration_report.json").read_text())
    assert report["object"] == "duck" and report["recipe_sha256"] == recipe.sha256 and report["rows"]
    assert (folder / "calibration_report.md").read_text().startswith("# Calibration report: duck")

    objects._USER_OBJECTS.clear()  # as in a new process: found through the models directory alone
    models = load_models("duck", models_dir=models_dir)
    assert models.object_name == "duck" and models.grasp_types == ("side", "top")
    assert likelihood_for(models).calibration == calibration  # the record beside the checkpoint is the belief's
    assert get_object("duck").canonical_grasps == tuple((p, a) for p, a in description["canonical_grasps"])

    objects._USER_OBJECTS.clear()
    episode = run_episode(large_uncertainty(), object="duck", models_dir=models_dir, attempts=2, seed=1, num_particles=100,
                          planner_options={"num_grasps": 30, "num_samples": 4}, recording=tmp_path / "duck.rrd")
    assert episode.object == "duck" and 1 <= episode.attempts_used <= 2
    assert all(len(a.joint_angles) == 6 and math.isfinite(a.expected_stability) for a in episode.attempts)
    assert (tmp_path / "duck.rrd").stat().st_size > 0

    objects._USER_OBJECTS.clear()
    out = tmp_path / "demo"
    assert cli_main(["demo", "--object", "duck", "--models-dir", str(models_dir), "--particles", "100", "--attempts", "1",
                     "--out", str(out)]) == 0
    saved = json.loads((out / "episode.json").read_text())
    assert saved["object"] == "duck" and len(saved["attempts"]) == 1
    assert "probgrasp demo: the duck" in capsys.readouterr().out

    # The study runs on it too: its trials run in spawned workers, which find the object
    # through the models directory (passed on in the environment).
    objects._USER_OBJECTS.clear()
    study = tmp_path / "study"
    assert cli_main(["study", "--objects", "duck", "--uncertainty", "large", "--methods", "informative", "--trials", "2", "--attempts", "1",
                     "--particles", "100", "--grasps", "30", "--samples", "4", "--record-trials", "0", "--workers", "2",
                     "--models-dir", str(models_dir), "--out", str(study), "--quiet"]) == 0
    results = json.loads((study / "results.json").read_text())
    assert [(r["object"], r["trials"]) for r in results["rows"]] == [("duck", 2)]
