import math

import pytest
import torch

from probgrasp.pose import Grasp, Pose2D, relative_pose, wrap_angle


def test_wrap_angle_range_and_seam():
    angles = torch.tensor([0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 7.0, -7.0], dtype=torch.float64)
    wrapped = wrap_angle(angles)
    assert torch.all(wrapped > -math.pi) and torch.all(wrapped <= math.pi)
    # -pi maps to +pi: the interval is (-pi, pi].
    assert wrapped[2].item() == pytest.approx(math.pi)
    assert wrapped[4].item() == pytest.approx(math.pi)
    assert wrapped[5].item() == pytest.approx(0.0, abs=1e-12)
    assert wrapped[6].item() == pytest.approx(7.0 - 2 * math.pi)
    assert wrapped[7].item() == pytest.approx(-7.0 + 2 * math.pi)
    # Wrapping preserves the angle: same sine and cosine.
    assert torch.allclose(torch.sin(wrapped), torch.sin(angles)) and torch.allclose(torch.cos(wrapped), torch.cos(angles))


def test_compose_closed_form():
    a = Pose2D(1.0, 2.0, math.pi / 2)
    b = Pose2D(0.5, -0.25, math.pi / 4)
    c = a.compose(b)
    # R(pi/2) (0.5, -0.25) = (0.25, 0.5)
    assert c.as_tensor().tolist() == pytest.approx([1.25, 2.5, 3 * math.pi / 4])


def test_compose_wraps_across_pi():
    c = Pose2D(0.0, 0.0, 3.0).compose(Pose2D(0.0, 0.0, 0.5))
    assert c.theta.item() == pytest.approx(3.5 - 2 * math.pi)


def test_inverse_gives_identity_and_relative_pose():
    torch.manual_seed(0)
    poses = Pose2D.from_tensor(torch.randn(50, 3, dtype=torch.float64) * torch.tensor([1.0, 1.0, 3.0], dtype=torch.float64))
    ident = poses.compose(poses.inverse())
    assert torch.allclose(ident.as_tensor(), torch.zeros(50, 3, dtype=torch.float64), atol=1e-12)
    other = Pose2D.from_tensor(torch.randn(50, 3, dtype=torch.float64))
    rel = relative_pose(poses, other)
    assert torch.allclose(poses.compose(rel).as_tensor(), other.as_tensor(), atol=1e-12)
    assert torch.allclose(rel.as_tensor(), poses.inverse().compose(other).as_tensor(), atol=1e-12)


def test_relative_pose_closed_form():
    frame = Pose2D(1.0, 1.0, math.pi / 2)
    pose = Pose2D(1.0, 2.0, math.pi)
    rel = pose.relative_to(frame)
    # One metre along the frame's +x (world +y), rotated by pi/2.
    assert rel.as_tensor().tolist() == pytest.approx([1.0, 0.0, math.pi / 2], abs=1e-12)


def test_broadcast_grasps_against_particles():
    grasps = Pose2D(torch.tensor([[0.0], [1.0]]), torch.zeros(2, 1), torch.zeros(2, 1))
    particles = Pose2D(torch.linspace(0, 1, 5), torch.zeros(5), torch.zeros(5))
    rel = relative_pose(grasps, particles)
    assert rel.shape == (2, 5)
    assert torch.allclose(rel.x[1], torch.linspace(0, 1, 5) - 1.0)


def test_transform_points():
    pose = Pose2D(1.0, 0.0, math.pi / 2)
    pts = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(pose.transform_points(pts), torch.tensor([[1.0, 1.0], [0.0, 0.0]], dtype=torch.float64))


def test_from_tensor_rejects_bad_shape():
    with pytest.raises(ValueError, match="x, y, theta"):
        Pose2D.from_tensor(torch.zeros(4, 2))


def test_grasp_relative_is_zero_when_centred():
    grasp = Grasp(0.3, -0.2, 1.0)
    r = grasp.relative(Pose2D(0.3, -0.2, 1.0))
    assert torch.allclose(r.as_tensor(), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    r = grasp.relative(Pose2D(0.3 + math.cos(1.0) * 0.05, -0.2 + math.sin(1.0) * 0.05, 1.0))
    assert r.as_tensor().tolist() == pytest.approx([0.05, 0.0, 0.0], abs=1e-12)


def test_grasp_from_relative_round_trip():
    obj = Pose2D(0.1, 0.2, 2.5)
    grasp = Grasp.from_relative(obj, Pose2D(-0.01, 0.02, math.pi / 2), spread=0.3)
    r = grasp.relative(obj)
    # G^-1 O is the inverse of the grasp's pose in the object frame.
    expected = Pose2D(-0.01, 0.02, math.pi / 2).inverse()
    assert r.as_tensor().tolist() == pytest.approx(expected.as_tensor().tolist(), abs=1e-12)
    assert Grasp.from_dict(grasp.to_dict()) == grasp


@pytest.mark.parametrize("kwargs, match", [
    (dict(x=float("nan"), y=0.0, psi=0.0), "finite"),
    (dict(x=0.0, y=float("inf"), psi=0.0), "finite"),
    (dict(x=0.0, y=0.0, psi=0.0, approach="diagonal"), "unknown approach"),
])
def test_grasp_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Grasp(**kwargs)


def test_as_pose2d_takes_every_pose_form_and_names_bad_ones():
    from probgrasp.pose import as_pose2d

    want = [0.045, 0.012, 0.28]
    for value in (Pose2D(*want), want, tuple(want), torch.tensor(want), {"x": 0.045, "y": 0.012, "theta": 0.28}):
        assert as_pose2d(value).tolist() == pytest.approx(want)
    for bad, error in (([1.0, 2.0], ValueError), ("abc", TypeError), ([math.nan, 0.0, 0.0], ValueError), ({"x": 1.0}, ValueError),
                       ([True, 0.0, 0.0], TypeError), (Pose2D(torch.zeros(2), 0.0, 0.0), ValueError), (None, TypeError)):
        with pytest.raises(error, match="true_pose"):
            as_pose2d(bad, "true_pose")
