"""offboard.core.geometry against an independent implementation, scipy.spatial.transform.Rotation.

scipy stores quaternions scalar-last ``[x, y, z, w]``; the project is scalar-first
``[w, x, y, z]`` (docs/control.md, "Conventions"). Every comparison goes through two
conversions, the module's own ``wxyz_to_xyzw`` / ``xyzw_to_wxyz`` and one written here by
hand, so that the conversion is tested as well. Quaternions are compared up to sign
(``q`` and ``-q`` are the same attitude) unless a function promises ``w >= 0``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from offboard.core import geometry as g

TOL = 1e-12
N_RANDOM = 400


# --- helpers -------------------------------------------------------------------------------

def wxyz_by_hand_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]], dtype=float)


def xyzw_by_hand_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]], dtype=float)


def to_scipy(q_wxyz: np.ndarray) -> Rotation:
    """scipy Rotation of a project quaternion; both conversions must agree."""
    by_module = g.wxyz_to_xyzw(q_wxyz)
    by_hand = wxyz_by_hand_to_xyzw(q_wxyz)
    np.testing.assert_array_equal(by_module, by_hand)
    return Rotation.from_quat(by_hand)


def from_scipy(rot: Rotation) -> np.ndarray:
    """Project quaternion (w >= 0) of a scipy Rotation; both conversions must agree."""
    xyzw = rot.as_quat()
    by_module = g.xyzw_to_wxyz(xyzw)
    by_hand = xyzw_by_hand_to_wxyz(xyzw)
    np.testing.assert_array_equal(by_module, by_hand)
    return g.q_canonical(by_hand)


def assert_same_attitude(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> None:
    """a == b or a == -b."""
    err = min(np.max(np.abs(a - b)), np.max(np.abs(a + b)))
    assert err <= tol, f"{a} != +-{b} (err {err:.3g})"


def random_unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform on S^3 (normalised Gaussians), half of them with w < 0 on purpose."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def special_quats() -> list[np.ndarray]:
    """Identity, its antipode, exact and near 180 degree turns, a w < 0 case."""
    out = [g.Q_IDENTITY.copy(), -g.Q_IDENTITY]
    for axis in np.eye(3):
        for angle in (math.pi, math.pi - 1e-9, math.pi - 1e-4, -math.pi + 1e-6, 1e-9):
            out.append(g.q_from_axis_angle(axis, angle))
    out.append(np.array([-0.5, 0.5, -0.5, 0.5]))
    return out


@pytest.fixture(scope="module")
def quats() -> np.ndarray:
    rng = np.random.default_rng(20240611)
    return np.vstack([random_unit_quats(rng, N_RANDOM), np.array(special_quats())])


@pytest.fixture(scope="module")
def vectors() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(-10.0, 10.0, size=(N_RANDOM + 20, 3))


unit_quat_st = (
    st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)] * 4)
    .map(lambda t: np.array(t, dtype=float))
    .filter(lambda q: np.linalg.norm(q) > 1e-3)
    .map(lambda q: q / np.linalg.norm(q))
)
vec3_st = st.tuples(*[st.floats(-100.0, 100.0, allow_nan=False, allow_subnormal=False)] * 3).map(
    lambda t: np.array(t, dtype=float)
)
HYP = settings(max_examples=200, deadline=None)


# --- basics --------------------------------------------------------------------------------

def test_constants():
    np.testing.assert_array_equal(g.Q_IDENTITY, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(g.E3, [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(g.q_to_rot(g.Q_IDENTITY), np.eye(3))


@HYP
@given(vec3_st, vec3_st)
def test_skew_is_cross_product(a, b):
    np.testing.assert_allclose(g.skew(a) @ b, np.cross(a, b), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(g.skew(a), -g.skew(a).T)


def test_normalize_gives_unit_vector():
    rng = np.random.default_rng(1)
    for v in rng.uniform(-5.0, 5.0, size=(50, 3)):
        n = g.normalize(v)
        assert abs(np.linalg.norm(n) - 1.0) < TOL
        np.testing.assert_allclose(n * np.linalg.norm(v), v, atol=1e-12)
    np.testing.assert_allclose(g.normalize([3, 0, 4]), [0.6, 0.0, 0.8], atol=TOL)  # int list


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(3),
        np.zeros(4),
        np.array([np.nan, 0.0, 0.0]),
        np.array([1.0, np.nan, 1.0]),
        np.array([np.inf, 0.0, 0.0]),
    ],
    ids=["zero3", "zero4", "nan", "nan-mixed", "inf"],
)
def test_normalize_rejects_zero_and_non_finite(bad):
    with pytest.raises(ValueError):
        g.normalize(bad)


# --- q_to_rot / rot_to_q -------------------------------------------------------------------

def test_q_to_rot_matches_scipy(quats):
    for q in quats:
        np.testing.assert_allclose(g.q_to_rot(q), to_scipy(q).as_matrix(), rtol=0, atol=TOL)


def test_scalar_first_conversion_matches_scipy_option(quats):
    # a third, independent reading of the order: scipy's own scalar_first flag
    for q in quats[:50]:
        r = Rotation.from_quat(q, scalar_first=True)
        np.testing.assert_allclose(r.as_matrix(), g.q_to_rot(q), rtol=0, atol=TOL)
        assert_same_attitude(r.as_quat(scalar_first=True), q)


@HYP
@given(unit_quat_st)
def test_q_to_rot_matches_scipy_hypothesis(q):
    np.testing.assert_allclose(g.q_to_rot(q), to_scipy(q).as_matrix(), rtol=0, atol=1e-12)


def test_q_to_rot_is_a_rotation(quats):
    for q in quats:
        r = g.q_to_rot(q)
        np.testing.assert_allclose(r @ r.T, np.eye(3), rtol=0, atol=1e-12)
        assert abs(np.linalg.det(r) - 1.0) < 1e-12


def test_rot_to_q_matches_scipy_from_matrix(quats):
    for q in quats:
        r = to_scipy(q).as_matrix()
        mine = g.rot_to_q(r)
        assert mine[0] >= 0.0
        assert abs(np.linalg.norm(mine) - 1.0) < TOL
        np.testing.assert_allclose(g.q_to_rot(mine), r, rtol=0, atol=1e-12)
        ref = from_scipy(Rotation.from_matrix(r))
        if abs(ref[0]) > 1e-6:  # canonical form is unique unless w == 0 (a 180 degree turn)
            np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-12)
        else:
            assert_same_attitude(mine, ref, 1e-9)


@HYP
@given(unit_quat_st)
def test_rot_to_q_round_trip_hypothesis(q):
    back = g.rot_to_q(g.q_to_rot(q))
    assert back[0] >= 0.0
    assert_same_attitude(back, q, 1e-12)
    if abs(q[0]) > 1e-6:
        np.testing.assert_allclose(back, g.q_canonical(q), rtol=0, atol=1e-12)


def _shepperd_branch(r: np.ndarray) -> int:
    """The branch rot_to_q takes: argmax of (trace, R00, R11, R22)."""
    return int(np.argmax([np.trace(r), r[0, 0], r[1, 1], r[2, 2]]))


def test_rot_to_q_all_four_shepperd_branches_near_180_degrees():
    rng = np.random.default_rng(3)
    hit: dict[int, int] = {0: 0, 1: 0, 2: 0, 3: 0}
    cases = [np.eye(3)]
    for axis in np.eye(3):
        for angle in (math.pi, math.pi - 1e-10, math.pi - 1e-3, math.pi - 0.3, -math.pi + 1e-7):
            cases.append(Rotation.from_rotvec(axis * angle).as_matrix())
            # tilt the axis a little so that the other components are non-zero
            tilted = axis + 0.05 * rng.standard_normal(3)
            cases.append(Rotation.from_rotvec(tilted / np.linalg.norm(tilted) * angle).as_matrix())
    for _ in range(200):  # arbitrary axes, 180 degrees and just below
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        cases.append(Rotation.from_rotvec(axis * rng.uniform(math.pi - 1e-3, math.pi)).as_matrix())
    for r in cases:
        hit[_shepperd_branch(r)] += 1
        q = g.rot_to_q(r)
        assert q[0] >= 0.0
        assert abs(np.linalg.norm(q) - 1.0) < TOL
        np.testing.assert_allclose(g.q_to_rot(q), r, rtol=0, atol=1e-12)
        assert_same_attitude(q, from_scipy(Rotation.from_matrix(r)), 1e-9)
    assert all(n > 0 for n in hit.values()), hit


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rot_to_q_exact_180_about_each_axis(axis):
    r = np.diag([-1.0, -1.0, -1.0])
    r[axis, axis] = 1.0
    expected = np.zeros(4)
    expected[1 + axis] = 1.0
    assert _shepperd_branch(r) == 1 + axis
    assert_same_attitude(g.rot_to_q(r), expected, 1e-15)


# --- antipodes -----------------------------------------------------------------------------

def test_antipodal_quaternions_are_the_same_attitude(quats):
    for q in quats:
        np.testing.assert_allclose(g.q_to_rot(q), g.q_to_rot(-q), rtol=0, atol=1e-15)
        a, b = g.rot_to_q(g.q_to_rot(q)), g.rot_to_q(g.q_to_rot(-q))
        assert a[0] >= 0.0 and b[0] >= 0.0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
        assert g.q_angle_rad(q) == g.q_angle_rad(-q)
        np.testing.assert_allclose(g.q_rotate(q, [1.0, 2.0, 3.0]), g.q_rotate(-q, [1.0, 2.0, 3.0]), atol=1e-12)
        c = g.q_canonical(q)
        assert c[0] >= 0.0
        assert_same_attitude(c, q, 0.0)
        if q[0] != 0.0:
            np.testing.assert_array_equal(g.q_canonical(-q), c)


# --- product, rotation, inverse ------------------------------------------------------------

def _q_mul_by_definition(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """docs/control.md: a (x) b = [a0 b0 - a.b, a0 b + b0 a + a x b]."""
    a0, av, b0, bv = a[0], a[1:], b[0], b[1:]
    return np.concatenate(([a0 * b0 - av @ bv], a0 * bv + b0 * av + np.cross(av, bv)))


def test_q_mul_matches_scipy_composition(quats):
    rng = np.random.default_rng(11)
    others = random_unit_quats(rng, len(quats))
    for a, b in zip(quats, others):
        ab = g.q_mul(a, b)
        np.testing.assert_allclose(ab, _q_mul_by_definition(a, b), rtol=0, atol=1e-15)
        ra, rb = to_scipy(a), to_scipy(b)
        np.testing.assert_allclose(g.q_to_rot(ab), (ra * rb).as_matrix(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.q_to_rot(ab), g.q_to_rot(a) @ g.q_to_rot(b), rtol=0, atol=1e-12)
        assert_same_attitude(ab, xyzw_by_hand_to_wxyz((ra * rb).as_quat(canonical=False)))


@HYP
@given(unit_quat_st, unit_quat_st, unit_quat_st)
def test_q_mul_algebra(a, b, c):
    np.testing.assert_allclose(g.q_mul(g.q_mul(a, b), c), g.q_mul(a, g.q_mul(b, c)), atol=1e-12)
    np.testing.assert_allclose(g.q_mul(g.Q_IDENTITY, a), a, atol=0)
    np.testing.assert_allclose(g.q_mul(a, g.Q_IDENTITY), a, atol=0)
    assert abs(np.linalg.norm(g.q_mul(a, b)) - 1.0) < 1e-12


def test_q_mul_is_not_commutative():
    qx = g.q_from_axis_angle([1.0, 0.0, 0.0], 0.5)
    qy = g.q_from_axis_angle([0.0, 1.0, 0.0], 0.5)
    assert np.max(np.abs(g.q_mul(qx, qy) - g.q_mul(qy, qx))) > 0.1


def test_q_rotate_matches_scipy_apply(quats, vectors):
    for q, v in zip(quats, vectors):
        expected = to_scipy(q).apply(v)
        np.testing.assert_allclose(g.q_rotate(q, v), expected, rtol=0, atol=1e-11)
        np.testing.assert_allclose(g.q_to_rot(q) @ v, expected, rtol=0, atol=1e-11)


def test_q_conj_is_the_inverse(quats, vectors):
    for q, v in zip(quats, vectors):
        qc = g.q_conj(q)
        np.testing.assert_allclose(g.q_mul(q, qc), g.Q_IDENTITY, rtol=0, atol=1e-15)
        np.testing.assert_allclose(g.q_mul(qc, q), g.Q_IDENTITY, rtol=0, atol=1e-15)
        np.testing.assert_allclose(g.q_to_rot(qc), g.q_to_rot(q).T, rtol=0, atol=1e-15)
        np.testing.assert_allclose(g.q_to_rot(qc), to_scipy(q).inv().as_matrix(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.q_rotate(qc, g.q_rotate(q, v)), v, rtol=0, atol=1e-11)


# --- axis-angle, angle ---------------------------------------------------------------------

def test_q_from_axis_angle_matches_from_rotvec():
    rng = np.random.default_rng(5)
    for _ in range(N_RANDOM):
        axis = rng.standard_normal(3) * rng.uniform(0.01, 10.0)  # not unit on purpose
        angle = rng.uniform(-2.0 * math.pi, 2.0 * math.pi)
        q = g.q_from_axis_angle(axis, angle)
        ref = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle)
        assert abs(np.linalg.norm(q) - 1.0) < TOL
        np.testing.assert_allclose(g.q_to_rot(q), ref.as_matrix(), rtol=0, atol=1e-12)
        assert_same_attitude(q, from_scipy(ref), 1e-12)


def test_q_from_axis_angle_zero_axis_raises():
    with pytest.raises(ValueError):
        g.q_from_axis_angle(np.zeros(3), 1.0)


def test_q_angle_rad_matches_magnitude(quats):
    for q in quats:
        ang = g.q_angle_rad(q)
        assert 0.0 <= ang <= math.pi
        assert abs(ang - to_scipy(q).magnitude()) < 1e-9
    assert g.q_angle_rad(g.Q_IDENTITY) == 0.0
    assert g.q_angle_rad(-g.Q_IDENTITY) == 0.0
    assert abs(g.q_angle_rad(np.array([0.0, 0.0, 1.0, 0.0])) - math.pi) < 1e-15


@HYP
@given(unit_quat_st)
def test_q_angle_rad_antipodal_hypothesis(q):
    assert g.q_angle_rad(q) == g.q_angle_rad(-q)
    assert abs(g.q_angle_rad(q) - to_scipy(q).magnitude()) < 1e-7


# --- Euler angles --------------------------------------------------------------------------

def test_q_from_euler_rpy_matches_scipy_intrinsic_zyx():
    rng = np.random.default_rng(9)
    for _ in range(N_RANDOM):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.pi / 2, math.pi / 2)
        q = g.q_from_euler_rpy(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        assert abs(np.linalg.norm(q) - 1.0) < TOL
        np.testing.assert_allclose(g.q_to_rot(q), ref.as_matrix(), rtol=0, atol=1e-12)
        assert_same_attitude(q, from_scipy(ref), 1e-12)
        # intrinsic Z-Y'-X'' is extrinsic x-y-z with the same angles
        np.testing.assert_allclose(
            g.q_to_rot(q), Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix(), atol=1e-12
        )


def test_q_to_euler_rpy_matches_scipy_away_from_gimbal_lock():
    rng = np.random.default_rng(10)
    for _ in range(N_RANDOM):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        q = random_sign(rng) * g.q_from_euler_rpy(roll, pitch, yaw)
        got = np.array(g.q_to_euler_rpy(q))
        ref_yaw, ref_pitch, ref_roll = to_scipy(q).as_euler("ZYX")
        np.testing.assert_allclose(got, [ref_roll, ref_pitch, ref_yaw], rtol=0, atol=1e-9)
        np.testing.assert_allclose(got, [roll, pitch, yaw], rtol=0, atol=1e-9)
        assert g.yaw_of_q(q) == got[2]


def random_sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.uniform() < 0.5 else -1.0


def test_euler_round_trip_of_any_quaternion(quats):
    for q in quats:
        roll, pitch, yaw = g.q_to_euler_rpy(q)
        assert -math.pi <= roll <= math.pi and -math.pi <= yaw <= math.pi
        assert -math.pi / 2 <= pitch <= math.pi / 2
        assert_same_attitude(g.q_from_euler_rpy(roll, pitch, yaw), q, 1e-9)


@pytest.mark.parametrize("pitch_sign", [1.0, -1.0])
def test_euler_at_and_near_gimbal_lock_still_gives_the_rotation(pitch_sign):
    rng = np.random.default_rng(12)
    for k in range(500):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = pitch_sign * (math.pi / 2 - (0.0 if k % 4 == 0 else 10 ** rng.uniform(-12, -3)))
        q = g.q_from_euler_rpy(roll, pitch, yaw)
        r2, p2, y2 = g.q_to_euler_rpy(q)
        assert abs(p2 - pitch) < 1e-6
        np.testing.assert_allclose(g.q_to_rot(g.q_from_euler_rpy(r2, p2, y2)), g.q_to_rot(q), rtol=0, atol=1e-6)
    # exactly at the lock: roll is 0 and the heading is in yaw
    q = g.q_from_euler_rpy(0.0, pitch_sign * math.pi / 2, 0.4)
    r2, p2, y2 = g.q_to_euler_rpy(q)
    assert r2 == 0.0 and p2 == pitch_sign * math.pi / 2
    assert abs(y2 - 0.4) < 1e-12


def test_euler_aerospace_meaning_in_ned_frd():
    # yaw +90 deg: nose (body x) points east
    q = g.q_from_euler_rpy(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(g.q_rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    # pitch up: the nose goes up, i.e. negative down
    q = g.q_from_euler_rpy(0.0, 0.2, 0.0)
    assert g.q_rotate(q, [1.0, 0.0, 0.0])[2] < 0.0
    # roll right: the right wing (body y) goes down
    q = g.q_from_euler_rpy(0.2, 0.0, 0.0)
    assert g.q_rotate(q, [0.0, 1.0, 0.0])[2] > 0.0


# --- kinematics ----------------------------------------------------------------------------

def test_q_dot_matches_finite_difference_of_exact_integration(quats):
    rng = np.random.default_rng(13)
    h = 1e-5
    for q in quats:
        w = rng.uniform(-5.0, 5.0, 3)
        central = (g.q_mul(q, g.q_exp_rate(w, h)) - g.q_mul(q, g.q_exp_rate(w, -h))) / (2.0 * h)
        forward = (g.q_mul(q, g.q_exp_rate(w, h)) - q) / h
        qd = g.q_dot(q, w)
        np.testing.assert_allclose(qd, central, rtol=0, atol=1e-8)
        np.testing.assert_allclose(qd, forward, rtol=0, atol=1e-4)
        assert abs(q @ qd) < 1e-12  # the unit norm is preserved


def test_q_dot_gives_r_dot_equal_r_skew_w(quats):
    # docs/control.md: R_dot = R [w]x for a body rate w (not the paper's -[w]x R)
    rng = np.random.default_rng(14)
    h = 1e-6
    for q in quats[:100]:
        w = rng.uniform(-3.0, 3.0, 3)
        r_dot = (g.q_to_rot(q + h * g.q_dot(q, w)) - g.q_to_rot(q - h * g.q_dot(q, w))) / (2.0 * h)
        np.testing.assert_allclose(r_dot, g.q_to_rot(q) @ g.skew(w), rtol=0, atol=1e-7)


def test_q_exp_rate_matches_scipy_rotvec_and_composes():
    rng = np.random.default_rng(15)
    for _ in range(N_RANDOM):
        w = rng.uniform(-10.0, 10.0, 3)
        dt, dt2 = rng.uniform(-0.5, 0.5, 2)
        e = g.q_exp_rate(w, dt)
        assert abs(np.linalg.norm(e) - 1.0) < 1e-12
        np.testing.assert_allclose(g.q_to_rot(e), Rotation.from_rotvec(w * dt).as_matrix(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.q_mul(e, g.q_exp_rate(w, dt2)), g.q_exp_rate(w, dt + dt2), atol=1e-12)
        np.testing.assert_allclose(g.q_exp_rate(w, -dt), g.q_conj(e), rtol=0, atol=1e-12)


def test_q_exp_rate_small_and_zero_rates():
    np.testing.assert_array_equal(g.q_exp_rate(np.zeros(3), 0.01), g.Q_IDENTITY)
    w = np.array([1e-13, -2e-13, 3e-13])
    np.testing.assert_allclose(g.q_exp_rate(w, 1.0), [1.0, *(0.5 * w)], rtol=0, atol=1e-30)
    np.testing.assert_allclose(g.q_exp_rate(w, -1.0), [1.0, *(-0.5 * w)], rtol=0, atol=1e-30)


# --- edge conversions ----------------------------------------------------------------------

def test_wxyz_xyzw_round_trip(quats):
    for q in quats:
        xyzw = g.wxyz_to_xyzw(q)
        np.testing.assert_array_equal(xyzw, [q[1], q[2], q[3], q[0]])
        np.testing.assert_array_equal(g.xyzw_to_wxyz(xyzw), q)
        np.testing.assert_array_equal(g.wxyz_to_xyzw(g.xyzw_to_wxyz(q)), q)


def test_ned_enu_and_frd_flu_vectors():
    np.testing.assert_array_equal(g.ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(g.enu_to_ned([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(g.frd_to_flu([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(g.flu_to_frd([1.0, -2.0, -3.0]), [1.0, 2.0, 3.0])


def test_ned_enu_and_frd_flu_round_trip(vectors):
    for v in vectors:
        np.testing.assert_array_equal(g.enu_to_ned(g.ned_to_enu(v)), v)
        np.testing.assert_array_equal(g.ned_to_enu(g.enu_to_ned(v)), v)
        np.testing.assert_array_equal(g.flu_to_frd(g.frd_to_flu(v)), v)
        np.testing.assert_array_equal(g.frd_to_flu(g.flu_to_frd(v)), v)
        assert np.linalg.norm(g.ned_to_enu(v)) == pytest.approx(np.linalg.norm(v))


def test_level_north_in_ned_is_yaw_90_in_enu():
    q_enu = g.q_ned_frd_to_enu_flu(g.Q_IDENTITY)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(q_enu, [s, 0.0, 0.0, s], rtol=0, atol=1e-15)
    # body x (forward) points to ENU y, which is north
    np.testing.assert_allclose(g.q_rotate(q_enu, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    # body z of FLU (up) is ENU up
    np.testing.assert_allclose(g.q_rotate(q_enu, [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0], atol=1e-15)
    roll, pitch, yaw = g.q_to_euler_rpy(q_enu)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-15)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-15)


def test_heading_east_in_ned_is_yaw_0_in_enu():
    q_ned = g.q_from_euler_rpy(0.0, 0.0, math.pi / 2)
    assert_same_attitude(g.q_ned_frd_to_enu_flu(q_ned), g.Q_IDENTITY, 1e-15)
    # and back: level along ENU x (east) is yaw +90 deg in NED
    assert_same_attitude(g.q_enu_flu_to_ned_frd(g.Q_IDENTITY), q_ned, 1e-15)


def test_q_ned_frd_to_enu_flu_maps_vectors_consistently(quats, vectors):
    for q, v in zip(quats, vectors):
        q_enu = g.q_ned_frd_to_enu_flu(q)
        assert q_enu[0] >= 0.0
        assert abs(np.linalg.norm(q_enu) - 1.0) < TOL
        lhs = g.q_to_rot(q_enu) @ g.frd_to_flu(v)
        rhs = g.ned_to_enu(g.q_to_rot(q) @ v)
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-11)
        # the inverse, with the vector seen in FLU/ENU
        q_back = g.q_enu_flu_to_ned_frd(q_enu)
        np.testing.assert_allclose(g.q_to_rot(q_back) @ g.flu_to_frd(v), g.enu_to_ned(g.q_to_rot(q_enu) @ v), atol=1e-11)


@HYP
@given(unit_quat_st)
def test_enu_flu_round_trip_up_to_sign(q):
    assert_same_attitude(g.q_enu_flu_to_ned_frd(g.q_ned_frd_to_enu_flu(q)), q, 1e-12)
    assert_same_attitude(g.q_ned_frd_to_enu_flu(g.q_enu_flu_to_ned_frd(q)), q, 1e-12)
