"""The grasp world: outcomes, readings, invariance, determinism and input checks (box)."""

import math

import numpy as np
import pytest
from simulators import PYBULLET_REASON

pytest.importorskip("pybullet", reason=PYBULLET_REASON)

from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim import hand
from probgrasp.sim.world import GraspResult, GraspWorld

CENTRED = Grasp(0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def world():
    with GraspWorld("box", seed=0) as w:
        yield w


@pytest.fixture(scope="module")
def centred(world):
    return world.execute(CENTRED, Pose2D(0.0, 0.0, 0.0))


def flex(result, name):
    return result.joint_angles[hand.FLEX_JOINTS.index(name)]


def test_centred_side_grasp_holds(centred):
    assert centred.stable
    assert centred.epsilon > 0.0
    assert all(centred.pad_contacts[hand.PAD_LINKS.index(link)] for link in ("f1_prox", "f2_prox", "f3_prox"))
    # Lifted in the hand: the object ends up above the table.
    assert centred.object_upright_after


def test_sideways_beyond_reach_misses(world):
    result = world.execute(CENTRED, Pose2D(0.0, 0.15, 0.0))
    assert not result.stable
    assert not any(result.pad_contacts)
    assert result.epsilon == 0.0
    limits = np.array([hand.PROXIMAL_LIMIT, hand.DISTAL_LIMIT] * 3)
    assert np.all(np.abs(np.array(result.joint_angles) - limits) < 0.15), result.joint_angles
    # Nothing touched it, so the object did not move.
    assert result.object_pose_after == pytest.approx([0.0, 0.15, 0.0], abs=1e-3)


def test_small_offset_that_touches_gives_different_readings(world, centred):
    result = world.execute(CENTRED, Pose2D(0.0, 0.02, 0.0))
    assert any(result.pad_contacts)
    assert np.max(np.abs(np.array(result.joint_angles) - np.array(centred.joint_angles))) > 0.1


def test_readings_change_smoothly_and_in_the_expected_direction(world):
    # Moving the object towards fingers 1 and 2 (+x of the palm, world +y for psi = 0) leaves
    # finger 3 further to travel and fingers 1 and 2 less.
    offsets = [-0.008, -0.004, 0.0, 0.004, 0.008]
    results = [world.execute(CENTRED, Pose2D(0.0, dy, 0.0)) for dy in offsets]
    f3 = np.array([flex(r, "f3_j1") for r in results])
    f1 = np.array([flex(r, "f1_j1") for r in results])
    assert np.all(np.diff(f3) > 0) and np.all(np.diff(f1) < 0), (f3, f1)
    # Smooth: 4 mm moves a proximal joint by a few degrees, not a jump.
    assert np.max(np.abs(np.diff(f3))) < 0.15 and np.max(np.abs(np.diff(f1))) < 0.15
    assert all(r.stable for r in results)


def test_same_relative_pose_at_two_world_placements(world):
    g1, o1 = Grasp(0.0, 0.0, 0.0), Pose2D(0.01, 0.005, 0.1)
    g2 = Grasp(0.2, -0.1, 1.0)
    o2 = g2.pose.compose(g1.relative(o1))
    a, b = world.execute(g1, o1), world.execute(g2, o2)
    assert a.stable == b.stable
    assert a.pad_contacts == b.pad_contacts
    assert np.max(np.abs(np.array(a.joint_angles) - np.array(b.joint_angles))) < 0.02
    assert (a.epsilon > 0) == (b.epsilon > 0)


def test_deterministic_for_a_seed(centred):
    with GraspWorld("box", seed=0) as other:
        again = other.execute(CENTRED, Pose2D(0.0, 0.0, 0.0))
    assert again.to_dict() == centred.to_dict()


def test_tracing_does_not_change_the_physics(world, centred):
    traced = world.execute(CENTRED, Pose2D(0.0, 0.0, 0.0), trace_every=10)
    assert {**traced.to_dict(), "trajectory": []} == centred.to_dict()
    frames = traced.trajectory
    assert len(frames) == traced.num_steps // 10  # a held grasp steps only through the controller
    # The object starts on the table (frame origin at z = 0) and ends lifted in the hand.
    assert abs(frames[0]["object"][2]) < 2e-3 and frames[-1]["object"][2] > 0.05
    assert [f["t"] for f in frames] == sorted(f["t"] for f in frames)


def test_two_worlds_coexist():
    with GraspWorld("box") as a, GraspWorld("cylinder") as b:
        assert a.client != b.client
        ra = a.execute(CENTRED, Pose2D(0.0, 0.0, 0.0))
        rb = b.execute(CENTRED, Pose2D(0.0, 0.0, 0.0))
        assert ra.object == "box" and rb.object == "cylinder"
        assert ra.stable and rb.stable


def test_encoder_noise_is_seeded():
    def reading(seed):
        with GraspWorld("box", seed=seed, joint_noise_std=0.01) as w:
            return w.execute(CENTRED, Pose2D(0.0, 0.0, 0.0)).joint_angles

    assert reading(3) == reading(3)
    assert reading(3) != reading(4)


def test_result_round_trips_through_json(centred):
    again = GraspResult.from_json(centred.to_json())
    assert again == centred
    assert Grasp.from_dict(again.grasp) == CENTRED


@pytest.mark.parametrize("pose, match", [
    ((float("nan"), 0.0, 0.0), "finite"),  # as a tuple: a Pose2D of plain numbers refuses NaN itself
    ((0.0, float("inf"), 0.0), "finite"),
    ((0.0, 0.0, float("nan")), "finite"),
    (Pose2D(0.7, 0.0, 0.0), "off the table"),
    (Pose2D(0.0, -0.49, 0.0), "off the table"),
])
def test_bad_object_pose_raises(world, pose, match):
    with pytest.raises(ValueError, match=match):
        world.execute(CENTRED, pose)


def test_batched_pose_is_refused(world):
    with pytest.raises(ValueError, match="object_pose must be one pose"):
        world.execute(CENTRED, Pose2D.from_tensor(np.zeros((2, 3))))


def test_unknown_object_lists_known():
    with pytest.raises(ValueError, match="known objects: box, cylinder, mug"):
        GraspWorld("teapot")


def test_top_grasp_on_box_holds(world):
    result = world.execute(Grasp(0.0, 0.0, 0.0, approach="top"), Pose2D(0.0, 0.0, 0.0))
    assert result.stable and result.epsilon > 0


@pytest.mark.parametrize("name", ["cylinder", "mug"])
def test_every_object_can_be_grasped(name):
    # The mug's handle points along its +y: grasp it across the body, from -y.
    psi = math.pi / 2 if name == "mug" else 0.0
    with GraspWorld(name) as w:
        result = w.execute(Grasp(0.0, 0.0, psi), Pose2D(0.0, 0.0, 0.0))
    assert result.stable and result.epsilon > 0


@pytest.mark.parametrize("approach", ["side", "top"])
def test_hand_orientation_matches_hand_rotation_over_the_whole_circle(world, approach):
    import pybullet as p

    from probgrasp.sim.world import hand_rotation

    for psi in np.linspace(-math.pi, math.pi, 17):
        grasp = Grasp(0.0, 0.0, float(psi), approach=approach)
        world._build_scene(0.3, 0.3, 0.0, grasp)  # object out of the way: only the hand's pose matters
        orientation = p.getBasePositionAndOrientation(world.hand, physicsClientId=world.client)[1]
        R = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        assert np.allclose(R, hand_rotation(grasp), atol=1e-6), (approach, psi)


@pytest.mark.parametrize("psi_deg", [0.0, 60.0, 135.0, 180.0, -100.0])
def test_top_grasp_readings_invariant_when_grasp_and_object_rotate_together(psi_deg):
    # The mug has no symmetry; psi in (90, 180] degrees ran at the wrong angle before the
    # quaternion came from scipy.
    with GraspWorld("mug") as w:
        r = Pose2D(0.01, 0.005, 0.4)
        reference = w.execute(Grasp(0.0, 0.0, 0.0, approach="top"), Grasp(0.0, 0.0, 0.0).pose.compose(r))
        grasp = Grasp(0.05, -0.03, math.radians(psi_deg), approach="top")
        rotated = w.execute(grasp, grasp.pose.compose(r))
    assert rotated.pad_contacts == reference.pad_contacts
    assert np.max(np.abs(np.array(rotated.joint_angles) - np.array(reference.joint_angles))) < 0.03
    assert rotated.approach_depth == pytest.approx(reference.approach_depth, abs=2e-3)


def test_a_touch_on_the_way_to_the_pre_grasp_pose_is_a_reading(world):
    # The box sits where the hand's pre-grasp pose would be: a real hand moving there touches it
    # first. The approach starts further back and stops on the box: a shortfall beyond the
    # pre-grasp distance, not an error.
    from probgrasp.sim.world import PREGRASP_DISTANCE

    result = world.execute(CENTRED, Pose2D(-0.33, 0.0, 0.0))
    assert result.approach_stop == "object" and result.approach_shortfall > PREGRASP_DISTANCE
    assert result.touched


def test_a_grasp_beyond_reach_is_refused_or_executed_as_a_miss(world):
    far = Grasp(0.11, 0.05, 1.9)  # the calibration's grasp of a belief 0.26 m from the box
    with pytest.raises(ValueError, match="beyond the hand's reach"):
        world.execute(far, Pose2D(-0.148, 0.036, 0.0))
    result = world.execute(far, Pose2D(-0.148, 0.036, 0.0), allow_miss=True)
    assert not result.stable and not any(result.pad_contacts) and result.epsilon == 0.0
    assert result.object_pose_after == pytest.approx([-0.148, 0.036, 0.0], abs=1e-3)  # untouched
