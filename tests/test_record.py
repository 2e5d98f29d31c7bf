"""Episode recordings: what is logged reads back, numbers included (no simulator, no viewer)."""

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from probgrasp import record
from probgrasp.kinematics import HandKinematics
from probgrasp.record import EpisodeRecorder, read_recording, view
from probgrasp.sim import hand
from probgrasp.sim.objects import get_object
from probgrasp.sim.result import GraspResult

NUM_PARTICLES = 50
TRUE_POSES = [np.array([0.01, -0.02, 0.3]), np.array([0.015, -0.01, 0.5])]
SCALARS = [
    {"entropy": 2.5, "expected_stability": 0.4, "ess": 31.0, "pose_error_position": 0.02, "pose_error_angle": 0.3},
    {"entropy": 1.25, "expected_stability": 0.7, "ess": 12.5, "pose_error_position": 0.005, "pose_error_angle": 0.1},
]


def make_result() -> GraspResult:
    """A plausible side grasp of the box; the palm faces +y (its z axis along world +y)."""
    half_turn_about_x = Rotation.from_euler("x", -90, degrees=True).as_quat()  # xyzw
    return GraspResult(
        object="box",
        grasp={"x": 0.0, "y": 0.0, "psi": math.pi / 2, "approach": "side", "spread": 0.25},
        object_pose=[0.01, -0.02, 0.3],
        joint_angles=[0.9, 0.45, 0.85, 0.42, 1.0, 0.5],
        pad_contacts=[False, True, False, True, False, True, False],
        contacts={
            "links": ["f1_prox", "f2_prox", "f3_dist"],
            "points": [[0.04, 0.01, 0.07], [0.04, -0.03, 0.07], [-0.03, -0.01, 0.08]],
            "normals": [[-1.0, 0.0, 0.0], [-0.8, 0.6, 0.0], [1.0, 0.0, 0.0]],
            "forces": [3.0, 2.5, 40.0],  # the last one's arrow is capped
        },
        epsilon=0.04,
        stable=True,
        object_pose_after=[0.01, -0.02, 0.3],
        object_upright_after=True,
        approach_depth=0.2,
        palm_pose=[0.01, -0.13, 0.07, *half_turn_about_x.tolist()],
        num_steps=900,
    )


def make_belief(seed: int):
    g = torch.Generator().manual_seed(seed)
    particles = torch.randn(NUM_PARTICLES, 3, generator=g, dtype=torch.float64) * torch.tensor([0.01, 0.01, 0.2])
    weights = torch.rand(NUM_PARTICLES, generator=g, dtype=torch.float64)
    return particles, weights / weights.sum()


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "episode.rrd"
    beliefs = [make_belief(0), make_belief(1)]
    result = make_result()
    with EpisodeRecorder(path, "box") as rec:
        for attempt, (particles, weights) in enumerate(beliefs):
            mean = (weights[:, None] * particles).sum(0)
            rec.log_attempt(attempt, TRUE_POSES[attempt], particles, weights, mean, result if attempt == 1 else None, SCALARS[attempt])
    return {"path": path, "data": read_recording(path), "beliefs": beliefs, "result": result}


def temporal_rows(entity: dict) -> dict:
    """The rows of an entity logged on the attempt timeline, keyed by attempt."""
    return {a: k for k, a in enumerate(entity["attempt"]) if a is not None} if "attempt" in entity else {}


def test_entities_exist(episode):
    data = episode["data"]
    expected = ["world", "world/table", "world/object", "world/object/geometry", "world/belief/particles", "world/belief/mean", "world/hand/palm", "world/hand/contacts"]
    expected += [f"world/hand/palm/{link}" for link in hand.PAD_LINKS[1:]]
    expected += [f"plots/{key}" for key in SCALARS[0]]
    missing = [name for name in expected if name not in data]
    assert not missing, f"missing entities {missing}; got {sorted(data)}"


def test_static_coordinate_convention_and_table(episode):
    world = episode["data"]["world"]
    assert world["static"] == [True]
    assert world["ViewCoordinates:xyz"] == [[[3, 5, 1]]]  # X right, Y forward, Z up: right-handed, Z up
    table = episode["data"]["world/table"]
    assert table["static"] == [True]
    centre, half = np.array(table["Boxes3D:centers"][0][0]), np.array(table["Boxes3D:half_sizes"][0][0])
    np.testing.assert_allclose(centre[2] + half[2], 0.0, atol=1e-7)  # top at z = 0
    np.testing.assert_allclose(half[:2], [0.5, 0.5])


def test_attempt_timeline(episode):
    assert episode["data"]["timelines"]["attempt"] == [0, 1]
    assert sorted(temporal_rows(episode["data"]["world/belief/particles"])) == [0, 1]


def test_particles_and_weights_round_trip(episode):
    entity = episode["data"]["world/belief/particles"]
    row = temporal_rows(entity)[1]
    particles, weights = (t.numpy() for t in episode["beliefs"][1])
    positions = np.array(entity["Points3D:positions"][row])
    assert positions.shape == (NUM_PARTICLES, 3)
    np.testing.assert_allclose(positions[:, :2], particles[:, :2], atol=1e-7)  # stored as float32
    np.testing.assert_allclose(positions[:, 2], record.PARTICLE_Z, atol=1e-7)
    np.testing.assert_array_equal(entity["weight"][row], weights)  # float64, exact
    colors = entity["Points3D:colors"][row]
    assert len(colors) == NUM_PARTICLES
    assert colors[int(weights.argmax())] == 0xFDE725FF  # viridis at the top: the heaviest is yellow
    assert len(set(colors)) > 10
    # attempt 0 holds attempt 0's belief, not attempt 1's
    np.testing.assert_array_equal(entity["weight"][temporal_rows(entity)[0]], episode["beliefs"][0][1].numpy())


def test_belief_mean_point_and_heading(episode):
    entity = episode["data"]["world/belief/mean"]
    row = temporal_rows(entity)[1]
    particles, weights = episode["beliefs"][1]
    mean = (weights[:, None] * particles).sum(0).numpy()
    np.testing.assert_allclose(entity["Points3D:positions"][row][0][:2], mean[:2], atol=1e-7)
    vector = np.array(entity["Arrows3D:vectors"][row][0])
    np.testing.assert_allclose(math.atan2(vector[1], vector[0]), mean[2], atol=1e-6)


def test_scalars_per_attempt(episode):
    data = episode["data"]
    for key in SCALARS[0]:
        entity = data[f"plots/{key}"]
        rows = temporal_rows(entity)
        assert sorted(rows) == [0, 1]
        for attempt in (0, 1):
            assert entity["Scalars:scalars"][rows[attempt]] == pytest.approx([SCALARS[attempt][key]])


def test_object_pose_and_geometry(episode):
    entity = episode["data"]["world/object"]
    row = temporal_rows(entity)[1]
    x, y, theta = TRUE_POSES[1]
    np.testing.assert_allclose(entity["Transform3D:translation"][row][0], [x, y, 0.0], atol=1e-7)
    rotation = entity["Transform3D:rotation_axis_angle"][row][0]
    np.testing.assert_allclose(rotation["axis"], [0, 0, 1])
    assert rotation["angle"] == pytest.approx(theta, abs=1e-6)
    assert entity["object"][entity["static"].index(True)] == ["box"]
    geometry = episode["data"]["world/object/geometry"]
    assert geometry["static"] == [True]
    size = np.array(get_object("box").size)
    np.testing.assert_allclose(geometry["Boxes3D:half_sizes"][0][0], size / 2, atol=1e-7)
    np.testing.assert_allclose(geometry["Boxes3D:centers"][0][0], [0, 0, size[2] / 2], atol=1e-7)


def test_hand_links_compose_to_the_world_fingertip(episode):
    """Palm pose (xyzw) times a link's pose in the palm frame, as read back, puts the tip where FK does."""
    data, result = episode["data"], episode["result"]
    palm = data["world/hand/palm"]
    row = temporal_rows(palm)[1]
    assert sorted(temporal_rows(palm)) == [1]  # attempt 0 had no grasp
    np.testing.assert_allclose(palm["Transform3D:translation"][row][0], result.palm_pose[:3], atol=1e-7)
    np.testing.assert_allclose(palm["Transform3D:quaternion"][row][0], result.palm_pose[3:], atol=1e-7)
    np.testing.assert_allclose(palm["Boxes3D:half_sizes"][row][0], np.array(hand.PALM_SIZE) / 2, atol=1e-7)

    dist = data["world/hand/palm/f1_dist"]
    drow = temporal_rows(dist)[1]
    R_palm_link = np.array(dist["Transform3D:mat3x3"][drow][0]).reshape(3, 3).T  # stored column-major
    t_palm_link = np.array(dist["Transform3D:translation"][drow][0])
    tip_in_link = np.array(dist["Boxes3D:centers"][drow][0]) + [0, 0, np.array(dist["Boxes3D:half_sizes"][drow][0])[2]]
    R_world_palm = Rotation.from_quat(palm["Transform3D:quaternion"][row][0]).as_matrix()
    tip_world = R_world_palm @ (R_palm_link @ tip_in_link + t_palm_link) + np.array(palm["Transform3D:translation"][row][0])

    kin = HandKinematics()
    th = kin.from_readings(torch.tensor([result.grasp["spread"]]), torch.tensor([result.joint_angles]))
    tip_in_palm = kin.frame_positions(th, ["f1_tip"])[0, 0].numpy()
    expected = Rotation.from_quat(result.palm_pose[3:]).apply(tip_in_palm) + result.palm_pose[:3]
    np.testing.assert_allclose(tip_world, expected, atol=1e-5)


def test_contacts_are_world_arrows_scaled_by_force(episode):
    data, contacts = episode["data"], episode["result"].contacts
    assert "world/hand" not in data or "Transform3D:translation" not in data["world/hand"]  # contacts stay in the world frame
    entity = data["world/hand/contacts"]
    row = temporal_rows(entity)[1]
    np.testing.assert_allclose(entity["Arrows3D:origins"][row], contacts["points"], atol=1e-7)
    lengths = np.minimum(np.array(contacts["forces"]) * record.CONTACT_ARROW_PER_NEWTON, record.CONTACT_ARROW_MAX)
    np.testing.assert_allclose(entity["Arrows3D:vectors"][row], np.array(contacts["normals"]) * lengths[:, None], atol=1e-7)
    assert lengths[2] == record.CONTACT_ARROW_MAX
    assert entity["force"][row] == contacts["forces"]
    assert entity["link"][row] == contacts["links"]


def test_hand_is_cleared_when_an_attempt_has_no_grasp(tmp_path):
    path = tmp_path / "cleared.rrd"
    particles, weights = make_belief(2)
    with EpisodeRecorder(path, "cylinder") as rec:
        rec.log_attempt(0, TRUE_POSES[0], particles, weights, TRUE_POSES[0], make_result())
        rec.log_attempt(1, TRUE_POSES[1], particles, weights, TRUE_POSES[1], scalars={"expected_entropy": None, "ess": torch.tensor(7.0)})
    data = read_recording(path)
    assert "plots/expected_entropy" not in data and data["plots/ess"]["Scalars:scalars"] == [[7.0]]
    cleared = data["world/hand"]
    assert cleared["attempt"] == [1] and cleared["Clear:is_recursive"] == [[True]]
    geometry = data["world/object/geometry"]
    assert geometry["Cylinders3D:radii"] == [[pytest.approx(0.035)]]


def test_file_is_written_under_its_name_only_when_closed(tmp_path):
    path = tmp_path / "sub" / "atomic.rrd"
    particles, weights = make_belief(3)
    rec = EpisodeRecorder(path, "mug")
    rec.log_attempt(0, TRUE_POSES[0], particles, weights, TRUE_POSES[0])
    assert not path.exists()
    rec.close()
    rec.close()  # harmless
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:4] == b"RRF2"
    assert sorted(p.name for p in path.parent.iterdir()) == ["atomic.rrd"]  # no partial file left
    assert "world/object/geometry" in read_recording(path)
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_attempt(1, TRUE_POSES[0], particles, weights, TRUE_POSES[0])


def test_mismatched_weights_are_refused(tmp_path):
    particles, weights = make_belief(4)
    with EpisodeRecorder(tmp_path / "bad.rrd", "box") as rec:
        with pytest.raises(ValueError, match="weights"):
            rec.log_attempt(0, TRUE_POSES[0], particles, weights[:-1], TRUE_POSES[0])


def test_view_refuses_cleanly_without_a_display(episode, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")

    def no_viewer(*args, **kwargs):
        raise AssertionError("view started a process without a display")

    monkeypatch.setattr(subprocess, "call", no_viewer)
    assert view(episode["path"]) == 1
    assert "no display" in capsys.readouterr().err
    assert view(episode["path"].with_name("missing.rrd")) == 1
    assert "no recording" in capsys.readouterr().err
