"""Tests for probgrasp.quality (Ferrari-Canny epsilon)."""

import numpy as np
import pytest

from probgrasp.quality import contact_wrenches, epsilon, friction_cone_edges

E = np.eye(3)


def _contact(a: int, s: float, tau: float):
    """Frictionless contact with force s*e_a and torque tau*e_b about the origin, b = a+1 mod 3.

    With c = a+2 mod 3 (so e_c x e_a = e_b), p = -s e_a + s tau e_c gives
    p x (s e_a) = s^2 tau (e_c x e_a) = tau e_b: wrench [s e_a, tau e_b].
    """
    c = (a + 2) % 3
    return -s * E[a] + s * tau * E[c], s * E[a]


def _grasp(contacts):
    p, n = zip(*contacts)
    return np.array(p), np.array(n)


def _rect_grasp(hs):
    """Plane a (force axis a, torque axis a+1) gets the 4 wrenches (+-1, +-h_a): a rectangle."""
    return _grasp([_contact(a, s, t * hs[a]) for a in range(3) for s in (1, -1) for t in (1, -1)])


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _tetra_grasp(radius=0.04):
    """Four contacts on a sphere at tetrahedron vertices, normals pointing to the centre."""
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)
    return radius * v + np.array([0.3, -0.2, 0.1]), -v


def _three_finger(radius=0.05):
    a = 2 * np.pi * np.arange(3) / 3
    u = np.c_[np.cos(a), np.sin(a), np.zeros(3)]
    return radius * u, -u


# ---------------------------------------------------------------------------------------------
# Hand-derived values.
#
# All wrenches below lie in three mutually orthogonal 2-D planes (f_x, tau_y), (f_y, tau_z),
# (f_z, tau_x); in plane i they form a polygon P_i with the origin inside. The hull of the union
# is the free sum P_1 + P_2 + P_3, whose polar body is the product P_1° x P_2° x P_3°. The
# inradius of a body equals 1 / (max norm over its polar), and the farthest point of a product
# of polytopes is a tuple of farthest vertices, so
#     epsilon = 1 / sqrt(sum_i R_i^2),   R_i = max |vertex of P_i°|.
# Rectangle (+-1, +-h): polar is the diamond (+-1, 0), (0, +-1/h): R = max(1, 1/h).
# Triangle (1, 0), (-1, h), (-1, -h): facets x = -1 -> (-1, 0); through (1,0),(-1,h): a.x = 1
# with a = (1, 2/h) (and its mirror): R^2 = 1 + 4/h^2.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "hs, expected",
    [
        ((1.0, 1.0, 1.0), 1 / np.sqrt(3)),  # R_i = 1
        ((2.0, 2.0, 2.0), 1 / np.sqrt(3)),  # force-limited: R_i = max(1, 1/2) = 1
        ((0.5, 0.5, 0.5), 0.5 / np.sqrt(3)),  # torque-limited: R_i = 2
        ((2.0, 0.5, 1.0), 1 / np.sqrt(6)),  # R^2 = 1 + 4 + 1
    ],
)
def test_rectangle_free_sum_closed_form(hs, expected):
    p, n = _rect_grasp(hs)
    w = contact_wrenches(p, n, 0.0, num_edges=3, center=np.zeros(3), char_length=1.0)
    # the construction really yields the intended wrenches: unit force, torque in the next axis
    rows = w[::3]
    for (a, s, t), row in zip([(a, s, t) for a in range(3) for s in (1, -1) for t in (1, -1)], rows):
        want = np.zeros(6)
        want[a] = s
        want[3 + (a + 1) % 3] = t * hs[a]
        np.testing.assert_allclose(row, want, atol=1e-15)
    assert epsilon(p, n, 0.0, center=np.zeros(3), char_length=1.0) == pytest.approx(expected, abs=1e-9)


def test_rectangle_default_char_length():
    # h = 1: contacts at distance sqrt(2) from the centroid (= origin by symmetry), so the
    # default char_length is sqrt(2), torques become +-1/sqrt(2): R = sqrt(2) in every plane,
    # epsilon = 1/sqrt(3 * 2) = 1/sqrt(6).
    p, n = _rect_grasp((1.0, 1.0, 1.0))
    assert epsilon(p, n, 0.0) == pytest.approx(1 / np.sqrt(6), abs=1e-9)
    # and the result is independent of the object's size and of where its frame origin is
    assert epsilon(7.0 * p + [1.0, -2.0, 3.0], n, 0.0) == pytest.approx(1 / np.sqrt(6), abs=1e-9)


def test_triangle_free_sum_closed_form():
    # plane (f_x, tau_y): triangle (1, 0), (-1, +-h) with h = 2 -> R^2 = 1 + 4/h^2 = 2;
    # other planes: unit squares, R^2 = 1 each. epsilon = 1/sqrt(2 + 1 + 1) = 1/2.
    h = 2.0
    contacts = [_contact(0, 1, 0.0), _contact(0, -1, h), _contact(0, -1, -h)]
    contacts += [_contact(a, s, t) for a in (1, 2) for s in (1, -1) for t in (1, -1)]
    p, n = _grasp(contacts)
    assert epsilon(p, n, 0.0, center=np.zeros(3), char_length=1.0) == pytest.approx(0.5, abs=1e-9)
    # doubling char_length halves every torque: h -> 1 (R^2 = 5), squares -> 1/2 (R^2 = 4 each)
    assert epsilon(p, n, 0.0, center=np.zeros(3), char_length=2.0) == pytest.approx(1 / np.sqrt(13), abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Zero cases
# ---------------------------------------------------------------------------------------------


def test_antipodal_frictionless_is_zero():
    p = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    assert epsilon(p, -p, 0.0) == 0.0


@pytest.mark.parametrize("mu", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("k", [8, 32])
def test_antipodal_with_friction_cannot_resist_axial_torque(mu, k):
    # Both contacts lie on the x axis through the centre, so r = p - c is parallel to e_x and
    # every torque r x f has zero x component: no point-contact force (however large mu is)
    # produces a torque about the contact axis. The wrenches span only 5 dimensions.
    p = np.array([[-0.03, 0, 0], [0.03, 0, 0]])
    w = contact_wrenches(p, -p / 0.03, mu, num_edges=k)
    np.testing.assert_allclose(w[:, 3], 0.0, atol=1e-15)
    assert np.linalg.matrix_rank(w) == 5
    assert epsilon(p, -p / 0.03, mu, num_edges=k) == 0.0


def test_all_normals_on_one_side_is_zero():
    # n = (1, cos b, sin b) / sqrt(2): every edge force has f_x >= 1/sqrt(2) - 0.3 > 0, so the
    # hull misses the origin (the wrench set itself is full-dimensional: this exercises the
    # "origin outside" branch, not degeneracy)
    rng = np.random.default_rng(1)
    b = rng.uniform(0, 2 * np.pi, size=8)
    n = np.c_[np.ones(8), np.cos(b), np.sin(b)]
    p = rng.normal(size=(8, 3)) * 0.05
    w = contact_wrenches(p, n, 0.3)
    assert np.linalg.matrix_rank(w) == 6
    assert w[:, 0].min() > 0
    assert epsilon(p, n, 0.3) == 0.0


def test_single_contact_is_zero():
    assert epsilon([[0.0, 0.0, 0.1]], [[0.0, 0.0, -1.0]], 1.0, num_edges=16) == 0.0


def test_planar_and_coincident_contacts_are_zero():
    # eight frictionless contacts in the z = 0 plane with in-plane normals: forces in xy,
    # torques only about z -> rank 3
    a = 2 * np.pi * np.arange(8) / 8
    p = np.c_[np.cos(a), 0.5 * np.sin(a), np.zeros(8)]
    n = -np.c_[np.cos(a + 0.3), np.sin(a + 0.3), np.zeros(8)]
    assert np.linalg.matrix_rank(contact_wrenches(p, n, 0.0)) == 3
    assert epsilon(p, n, 0.0) == 0.0
    # many contacts at one point (with friction): zero torque arm -> rank 3
    n2 = np.random.default_rng(2).normal(size=(10, 3))
    assert epsilon(np.zeros((10, 3)), n2, 0.8) == 0.0


# ---------------------------------------------------------------------------------------------
# Friction, cone discretisation, invariance
# ---------------------------------------------------------------------------------------------


def test_friction_cone_edges_geometry():
    n = np.array([[0.0, 0.0, 2.0], [1.0, 2.0, -0.5]])  # not unit: normalised internally
    e = friction_cone_edges(n, 0.4, num_edges=12)
    assert e.shape == (2, 12, 3)
    u = n / np.linalg.norm(n, axis=1, keepdims=True)
    normal_part = np.einsum("mkj,mj->mk", e, u)
    np.testing.assert_allclose(normal_part, 1.0, atol=1e-12)
    tang = e - normal_part[..., None] * u[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tang, axis=2), 0.4, atol=1e-12)
    # consecutive edges are 2 pi / 12 apart around the normal
    cosang = np.einsum("mkj,mkj->mk", tang, np.roll(tang, -1, axis=1)) / 0.16
    np.testing.assert_allclose(cosang, np.cos(2 * np.pi / 12), atol=1e-12)
    np.testing.assert_allclose(friction_cone_edges(n, 0.0), np.repeat(u[:, None], 8, axis=1))


def test_friction_increases_epsilon_three_finger():
    p, n = _three_finger()
    eps = [epsilon(p, n, mu) for mu in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)]
    assert eps[0] == 0.0  # three frictionless contacts cannot be force closure
    assert all(b > a + 1e-3 for a, b in zip(eps, eps[1:])), eps


def test_more_edges_converges_and_increases():
    # angles of 8 edges are a subset of 16's, of 32's: the hulls are nested, epsilon increases.
    # A K-gon circumscribing the cone of radius mu is the inscribed K-gon of mu / cos(pi/K), so
    # eps_K(mu) <= eps_true(mu) <= eps_K(mu / cos(pi/K)).
    p, n = _three_finger()
    mu = 0.5
    e8, e16, e32 = (epsilon(p, n, mu, num_edges=k) for k in (8, 16, 32))
    upper8 = epsilon(p, n, mu / np.cos(np.pi / 8), num_edges=8)
    upper32 = epsilon(p, n, mu / np.cos(np.pi / 32), num_edges=32)
    assert 0 < e8 <= e16 <= e32 <= upper32 <= upper8
    assert e8 < e32  # strictly: 8 edges really lose something
    assert (e32 - e16) < (e16 - e8)
    assert abs(e32 - e16) / e32 < 0.01
    assert (upper32 - e32) / e32 < 0.01


def test_translation_invariance_with_friction():
    p, n = _tetra_grasp()
    ref = epsilon(p, n, 0.5)
    assert ref > 0.05
    for t in ([1.0, 2.0, -3.0], [-0.2, 0.0, 50.0]):
        assert epsilon(p + t, n, 0.5) == pytest.approx(ref, abs=1e-9)
        c = p.mean(axis=0) + [0.01, 0.0, 0.0]  # explicit center moves with the contacts
        assert epsilon(p + t, n, 0.5, center=c + t) == pytest.approx(epsilon(p, n, 0.5, center=c), abs=1e-9)


def test_rigid_motion_invariance():
    rng = np.random.default_rng(3)
    # frictionless: wrench set is exactly rotated in force and torque blocks -> exact
    p, n = _rect_grasp((0.7, 1.3, 0.9))
    p = p + rng.normal(size=3)
    ref0 = epsilon(p, n, 0.0)
    ref_c = epsilon(p, n, 0.0, center=[0.1, 0.2, 0.3], char_length=2.0)
    assert ref0 > 0.1 and ref_c > 0.05
    # 4-contact grasp with friction: the tangent basis is a fixed function of n, so a rotation
    # also turns each cone polygon about its normal; equal up to linearisation error only
    pt, nt = _tetra_grasp()
    ref_f = epsilon(pt, nt, 0.5, num_edges=32)
    for _ in range(3):
        R, t = _random_rotation(rng), rng.normal(size=3)
        assert epsilon(p @ R.T + t, n @ R.T, 0.0) == pytest.approx(ref0, abs=1e-9)
        c = R @ [0.1, 0.2, 0.3] + t
        assert epsilon(p @ R.T + t, n @ R.T, 0.0, center=c, char_length=2.0) == pytest.approx(ref_c, abs=1e-9)
        assert epsilon(pt @ R.T + t, nt @ R.T, 0.5, num_edges=32) == pytest.approx(ref_f, rel=5e-3)


# ---------------------------------------------------------------------------------------------
# Bad inputs
# ---------------------------------------------------------------------------------------------

P3 = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
N3 = np.array([[0.0, 0, 1], [0, 0, 1], [0, 0, 1]])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(num_edges=2), "num_edges"),
        (dict(num_edges=4.5), "num_edges"),
        (dict(friction=-0.1), "friction"),
        (dict(friction=np.nan), "friction"),
        (dict(points=P3[:2]), "same length"),
        (dict(points=P3[:, :2]), "points must have shape"),
        (dict(normals=N3.ravel()), "normals must have shape"),
        (dict(points=np.zeros((0, 3)), normals=np.zeros((0, 3))), "M >= 1"),
        (dict(points=np.where(P3 == 1, np.nan, P3)), "points contains NaN or inf"),
        (dict(normals=np.where(N3 == 1, np.inf, N3)), "normals contains NaN or inf"),
        (dict(normals=np.vstack([N3[:2], [0, 0, 0]])), "zero-length normal"),
        (dict(center=[0.0, 0.0]), "center"),
        (dict(center=[0.0, np.nan, 0.0]), "center"),
        (dict(char_length=0.0), "char_length"),
        (dict(char_length=np.inf), "char_length"),
    ],
)
def test_bad_inputs_raise(kwargs, match):
    args = dict(points=P3, normals=N3, friction=0.5)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        epsilon(**args)
    with pytest.raises(ValueError, match=match):
        contact_wrenches(**args)
    if set(kwargs) <= {"num_edges", "friction", "normals"}:
        with pytest.raises(ValueError, match=match):
            friction_cone_edges(args["normals"], args["friction"], args.get("num_edges", 8))
