"""The hand model: URDF in sync with its generator, pytorch-kinematics agrees with PyBullet."""

import numpy as np
import pytest
import torch
from simulators import PYBULLET_REASON

p = pytest.importorskip("pybullet", reason=PYBULLET_REASON)

from probgrasp.kinematics import HandKinematics
from probgrasp.sim import hand


def test_committed_urdf_matches_generator():
    assert hand.HAND_URDF.read_text() == hand.build_urdf(), "regenerate with `python -m probgrasp.sim.hand`"


def test_hand_mass_and_limits_are_bh8_like():
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(hand.HAND_URDF), physicsClientId=client)
        total = sum(p.getDynamicsInfo(body, j, physicsClientId=client)[0] for j in range(-1, p.getNumJoints(body, physicsClientId=client)))
        assert 1.0 < total < 1.5
        names = {p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
        assert set(hand.FLEX_JOINTS + hand.SPREAD_JOINTS) <= set(names)
        info = p.getJointInfo(body, names["f3_j1"], physicsClientId=client)
        assert info[9] == pytest.approx(hand.PROXIMAL_LIMIT, rel=1e-5)
    finally:
        p.disconnect(client)


def test_forward_kinematics_matches_pybullet():
    kin = HandKinematics()
    rng = np.random.default_rng(0)
    B = 5
    spread = rng.uniform(0, np.pi, B)
    flex = np.column_stack([rng.uniform(0, lim, B) for lim in [hand.PROXIMAL_LIMIT, hand.DISTAL_LIMIT] * 3])
    names = hand.PAD_FRAMES + hand.TIP_FRAMES
    ours = kin.frame_positions(kin.from_readings(torch.tensor(spread), torch.tensor(flex)), names).numpy()
    assert ours.shape == (B, len(names), 3)

    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(hand.HAND_URDF), useFixedBase=True, physicsClientId=client)
        joints = {p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
        links = {p.getJointInfo(body, j, physicsClientId=client)[12].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
        for b in range(B):
            for name in hand.SPREAD_JOINTS:
                p.resetJointState(body, joints[name], spread[b], physicsClientId=client)
            for k, name in enumerate(hand.FLEX_JOINTS):
                p.resetJointState(body, joints[name], flex[b, k], physicsClientId=client)
            for f, frame in enumerate(names):
                if frame == "palm_pad":
                    expected = [0, 0, hand.PALM_SIZE[2] / 2]
                else:
                    expected = p.getLinkState(body, links[frame], computeForwardKinematics=True, physicsClientId=client)[4]
                np.testing.assert_allclose(ours[b, f], expected, atol=1e-5)
    finally:
        p.disconnect(client)


def test_fingers_close_towards_the_grasp_centre():
    kin = HandKinematics()
    open_ = kin.frame_positions(kin.from_readings(torch.zeros(1), torch.zeros(1, 6)), hand.TIP_FRAMES)[0]
    closed = kin.frame_positions(kin.from_readings(torch.zeros(1), torch.tensor([[0.5, 0.17] * 3])), hand.TIP_FRAMES)[0]
    assert torch.all(closed[:, 0].abs() < open_[:, 0].abs())


def test_from_readings_rejects_wrong_width():
    with pytest.raises(ValueError, match="6 flexion angles"):
        HandKinematics().from_readings(torch.zeros(2), torch.zeros(2, 5))
