"""The hand's MJCF: in sync with its generator, and the same hand as the URDF (joints, limits,
efforts, masses, and every pad and fingertip frame at the same place for the same joint angles)."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch

from probgrasp.kinematics import HandKinematics
from probgrasp.sim import hand, mjcf

mujoco = pytest.importorskip("mujoco", reason="the mujoco package is not installed (pip install probgrasp[mujoco])")


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(mjcf.HAND_MJCF))


@pytest.fixture(scope="module")
def urdf():
    return ET.parse(hand.HAND_URDF).getroot()


def test_committed_mjcf_matches_generator():
    assert mjcf.HAND_MJCF.read_text() == mjcf.build_mjcf(), "regenerate with `python -m probgrasp.sim.mjcf`"


def test_joints_limits_and_motors_are_the_urdfs(model, urdf):
    revolute = {j.get("name"): j for j in urdf.findall("joint") if j.get("type") == "revolute"}
    names = {model.joint(i).name for i in range(model.njnt)}
    assert names == set(revolute) == set(hand.FLEX_JOINTS + hand.SPREAD_JOINTS)
    for name, joint in revolute.items():
        j = model.joint(name)
        assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(j.axis, [float(v) for v in joint.find("axis").get("xyz").split()])
        limit = joint.find("limit")
        np.testing.assert_allclose(j.range, [float(limit.get("lower")), float(limit.get("upper"))])
        effort = float(limit.get("effort"))
        assert model.actuator(name).trnid[0] == j.id
        np.testing.assert_allclose(model.actuator(name).forcerange, [-effort, effort])
        assert model.body(j.bodyid[0]).name == joint.find("child").get("link")
        assert model.body(model.body_parentid[j.bodyid[0]]).name == joint.find("parent").get("link")


def test_links_weigh_what_the_urdfs_weigh(model, urdf):
    frames = set(hand.PAD_FRAMES + hand.TIP_FRAMES + ("grasp_centre",))
    masses = {link.get("name"): float(link.find("inertial/mass").get("value")) for link in urdf.findall("link") if link.get("name") not in frames}
    assert {model.body(b).name: float(model.body_mass[b]) for b in range(1, model.nbody)} == pytest.approx(masses)
    assert {model.site(s).name for s in range(model.nsite)} == frames  # the URDF's massless links are sites


def test_frames_are_where_the_urdf_puts_them_at_any_joint_angles(model):
    """Forward kinematics of the URDF (pytorch-kinematics) and of the MJCF (``mj_kinematics``) at
    random joint angles, including the open hand and the joints' limits."""
    rng = np.random.default_rng(0)
    B = 6
    spread = np.concatenate([[0.0, np.pi], rng.uniform(0, np.pi, B - 2)])
    limits = [hand.PROXIMAL_LIMIT, hand.DISTAL_LIMIT] * 3
    flex = np.vstack([np.zeros(6), limits, np.column_stack([rng.uniform(0, limit, B - 2) for limit in limits])])
    names = hand.PAD_FRAMES + hand.TIP_FRAMES
    kin = HandKinematics()
    expected = kin.frame_positions(kin.from_readings(torch.tensor(spread), torch.tensor(flex)), names).numpy()
    data = mujoco.MjData(model)
    for b in range(B):
        for name in hand.SPREAD_JOINTS:
            data.qpos[model.joint(name).qposadr[0]] = spread[b]
        for k, name in enumerate(hand.FLEX_JOINTS):
            data.qpos[model.joint(name).qposadr[0]] = flex[b, k]
        mujoco.mj_kinematics(model, data)
        got = np.array([data.site(name).xpos for name in names])
        np.testing.assert_allclose(got, expected[b], atol=1e-6)
    assert np.ptp(expected[:, -1, :], axis=0).max() > 0.05  # the configurations do move the fingertips
