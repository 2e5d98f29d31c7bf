"""The MuJoCo world: the same attempt as the PyBullet world, its readings in the same frames and
units, its objects built as PyBullet builds them, and an episode run on it end to end. (The
``World`` conformance checks run on it in ``tests/test_worlds.py``.)"""

import math
from pathlib import Path

import numpy as np
import pytest
from simulators import needs_pybullet

from probgrasp.episode import run_episode
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import large_uncertainty
from probgrasp.sim import meshes, objects
from probgrasp.sim.custom import create_object

pytest.importorskip("mujoco", reason="the mujoco package is not installed (pip install probgrasp[mujoco])")

from probgrasp.sim.mujoco_world import MuJoCoWorld  # noqa: E402  (after the skip)

POSE = (0.0, 0.01, 0.0)
HOLD = Grasp(0.0, 0.0, 0.0)  # centred side grasp: holds in both worlds
ON_THE_TABLE = Grasp(0.0, 0.0, 1.0, "top")  # the open fingers reach the table before the palm reaches the box


@pytest.fixture
def registry(monkeypatch, tmp_path):
    monkeypatch.setattr(objects, "_USER_OBJECTS", {})
    monkeypatch.setenv("PROBGRASP_MODELS_DIR", str(tmp_path / "default-models"))


def test_the_conformance_attempts_hold_touch_and_miss():
    """The attempts ``tests/test_worlds.py`` gives every world do in MuJoCo what they do in
    PyBullet: a hold, an off-centre touch that fails, a miss."""
    attempts = [HOLD, Grasp(0.0, 0.05, 0.0, "top"), Grasp(0.0, 0.3, 0.0)]
    with MuJoCoWorld("box") as world:
        results = [world.execute(g, Pose2D(*POSE), allow_miss=True) for g in attempts]
    assert [r.stable for r in results] == [True, False, False]
    assert [r.touched for r in results] == [True, True, False]
    assert [r.approach_stop for r in results] == ["object", "object", "reached"]
    assert results[2].approach_depth == pytest.approx(0.30) and results[2].epsilon == 0.0


@needs_pybullet
@pytest.mark.parametrize("grasp", [HOLD, ON_THE_TABLE], ids=["side", "top-onto-the-table"])
def test_readings_are_the_pybullet_worlds_in_frame_and_unit(grasp):
    """Where the physics hardly matters (where the approach stops, where the palm is, where the
    proximal links stop on the box's faces, which links touch), both worlds read the same."""
    from probgrasp.sim.world import GraspWorld

    with GraspWorld("box") as pb, MuJoCoWorld("box") as mj:
        a, b = pb.execute(grasp, Pose2D(*POSE)), mj.execute(grasp, Pose2D(*POSE))
    assert b.approach_stop == a.approach_stop and b.stable == a.stable
    assert b.approach_depth == pytest.approx(a.approach_depth, abs=2e-3)
    assert b.palm_pose[:3] == pytest.approx(a.palm_pose[:3], abs=3e-3)
    assert abs(np.dot(b.palm_pose[3:], a.palm_pose[3:])) > 0.9999  # the same orientation, xyzw
    assert b.joint_angles[0::2] == pytest.approx(a.joint_angles[0::2], abs=0.05)  # proximal joints
    assert b.pad_contacts == a.pad_contacts


def test_contacts_are_world_points_with_normals_into_the_object():
    with MuJoCoWorld("box") as world:
        result = world.execute(HOLD, Pose2D(*POSE))
    contacts = result.contacts
    assert len(contacts["links"]) >= 3 and set(contacts["links"]) <= set(("palm", "f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist"))
    centre = np.array([POSE[0], POSE[1], objects.OBJECTS["box"].height / 2])
    for point, normal, force in zip(contacts["points"], contacts["normals"], contacts["forces"]):
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        assert np.dot(centre - np.array(point), normal) > 0.0  # into the box
        # On its surface, the box a few millimetres from where it was placed (the palm's touch pushed it).
        assert np.all(np.abs(np.array(point) - centre) <= np.array([0.035, 0.025, 0.07]) + 5e-3)
        assert force >= 0.0
    assert sum(contacts["forces"]) > 1.0  # newtons: the gentle closing still presses


def test_seeded_encoder_noise_and_the_trace():
    with MuJoCoWorld("box", seed=1, joint_noise_std=0.05) as noisy, MuJoCoWorld("box", seed=1, joint_noise_std=0.05) as again, \
            MuJoCoWorld("box") as exact:
        a = noisy.execute(HOLD, Pose2D(*POSE), trace_every=20)
        b = again.execute(HOLD, Pose2D(*POSE))
        c = exact.execute(HOLD, Pose2D(*POSE))
    assert a.joint_angles == b.joint_angles != c.joint_angles
    assert max(abs(x - y) for x, y in zip(a.joint_angles, c.joint_angles)) < 0.25
    assert [f["t"] for f in a.trajectory] == pytest.approx([20 * k / 240 for k in range(1, len(a.trajectory) + 1)])
    first = a.trajectory[0]  # settling, before the hand arrives
    assert first["object"][:3] == pytest.approx([*POSE[:2], 0.0], abs=2e-3) and len(first["palm"]) == 7 and len(first["joints"]) == 6
    with pytest.raises(ValueError, match="joint_noise_std"):
        MuJoCoWorld("box", joint_noise_std=1.0)
    with pytest.raises(ValueError, match="unknown object 'anvil'"):
        MuJoCoWorld("anvil")


def test_objects_are_built_as_pybullet_builds_them(tmp_path, registry):
    """Primitives as MuJoCo's own; the mug (a URDF) and a user mesh as the convex hulls of their
    collision parts, the masses adding up to the object's."""
    import mujoco

    def object_geoms(world):
        m = world.model
        return [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body("object").id]

    with MuJoCoWorld("box") as world:
        (box,) = object_geoms(world)
        assert world.model.geom_size[box] == pytest.approx([0.035, 0.025, 0.07])
    mug_parts = meshes.read_obj_parts(Path(objects.DATA_PATH) / "objects" / "mug_col.obj")
    with MuJoCoWorld("mug") as world:
        geoms = object_geoms(world)
        assert len(geoms) == len(mug_parts) == 6  # the body and the handle's pieces: the handle's hole is open
        assert all(world.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in geoms)
        assert world.model.body_mass[world.model.body("object").id] == pytest.approx(0.25)
    cube = tmp_path / "brick.obj"
    meshes.write_obj(cube, np.array([[x, y, z] for x in (0, 60) for y in (0, 40) for z in (0, 120)], dtype=float),
                     np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4],
                               [1, 5, 7], [1, 7, 3]]))
    create_object("brick", cube, tmp_path / "models" / "brick", scale=0.001, mass=0.2)
    with MuJoCoWorld("brick") as world:
        assert len(object_geoms(world)) == 1 and world.model.body_mass[world.model.body("object").id] == pytest.approx(0.2)
        result = world.execute(HOLD, Pose2D(0.0, 0.0, 0.0))
    assert result.touched and result.stable  # as in PyBullet (its palm reaches the grasp point just touching the face)


def test_a_urdf_object_of_several_links_is_refused(tmp_path, registry):
    urdf = tmp_path / "two.urdf"
    urdf.write_text('<robot name="two"><link name="a"><collision><geometry><box size="0.05 0.05 0.05"/></geometry></collision></link>'
                    '<link name="b"/><joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>')
    spec = objects.ObjectSpec("two", "mesh", (0.04, 0.04, 0.05), mass=0.1, friction=0.6, grasp_height=0.05, char_length=0.025,
                              footprint_radius=0.04, mesh_urdf=str(urdf))
    with pytest.raises(NotImplementedError, match="URDF objects of one link"):
        MuJoCoWorld(spec)


def test_an_episode_runs_on_the_mujoco_world():
    from probgrasp.episode import ModelsWorldWarning

    world = MuJoCoWorld("box", seed=5)
    with pytest.warns(ModelsWorldWarning, match="the grasps are made in mujoco, the models were learned elsewhere .the box's in pybullet"):
        episode = run_episode(large_uncertainty(), "box", "stability", world=world, true_pose=(0.012, -0.008, 0.5), attempts=2, seed=5,
                              stop_on_success=False, num_particles=120, planner_options={"num_grasps": 30})
    assert episode.attempts_used == 2
    for attempt in episode.to_dict()["attempts"]:
        assert len(attempt["joint_angles"]) == 6 and all(math.isfinite(v) for v in attempt["joint_angles"])
    assert world.model is not None  # an instance is the caller's: the episode leaves it open
    world.close()


@needs_pybullet
def test_the_comparison_of_worlds_tiny_preset(tmp_path):
    import json

    from experiments.compare_worlds import main

    report = main(["--attempts", "2", "--objects", "box", "--out", str(tmp_path)])
    (row,) = json.loads((tmp_path / "compare_worlds.json").read_text())["objects"]
    assert row == report["objects"][0] and row["object"] == "box"
    assert row["seconds_per_attempt"]["mujoco"] > 0 and 0.0 <= row["same_pads"] <= 1.0
