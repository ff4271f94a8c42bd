"""offboard.core.allocation against geometry and hand computation.

The allocation matrix is rebuilt here from first principles (D10 row order F, tau_x, tau_y,
tau_z): rotor i at r_i = (x_i, y_i, 0) FRD pushes f_i = (0, 0, -b w_i^2), so its torque is
r_i x f_i = (-y_i b w_i^2, x_i b w_i^2, 0), plus the drag reaction +c w_i^2 about +z FRD for
a rotor spinning counter-clockwise seen from above (PX4 motors 1 and 2 of both quad layouts).
The mixer is checked for its priority (roll/pitch, then thrust, then yaw; docs/control.md
"Allocation"), with the feasibility of each level computed here independently.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from offboard.core.allocation import Mixer, ThrustCurve, allocation_matrix
from offboard.core.params import VehicleParams

B, C, ARM = 1.84e-5, 2.944e-7, 1.0  # config/vehicles/paper_3kg.yaml
W_MIN, W_MAX = 100.0, 1000.0
LO, HI = W_MIN**2, W_MAX**2

# PX4 geometry, written out: (name, x forward [m per arm], y right [m per arm], CCW seen from above)
D = 1.0 / math.sqrt(2.0)
GEOMETRY = {
    "quad_x": (("front-right", D, D, True), ("rear-left", -D, -D, True),
               ("front-left", D, -D, False), ("rear-right", -D, D, False)),
    "quad_plus": (("right", 0.0, 1.0, True), ("left", 0.0, -1.0, True),
                  ("front", 1.0, 0.0, False), ("rear", -1.0, 0.0, False)),
}


def vehicle(frame: str, **kw) -> VehicleParams:
    d = dict(frame=frame, arm_length_m=ARM, rotor_thrust_coeff=B, rotor_drag_coeff=C,
             rotor_speed_min_rad_s=W_MIN, rotor_speed_max_rad_s=W_MAX)
    d.update(kw)
    return VehicleParams(**d)


def matrix_by_cross_product(frame: str, b=B, c=C, arm=ARM) -> np.ndarray:
    cols = []
    for _, x, y, ccw in GEOMETRY[frame]:
        r = arm * np.array([x, y, 0.0])
        f = np.array([0.0, 0.0, -b])  # per unit w^2
        tau = np.cross(r, f) + (c if ccw else -c) * np.array([0.0, 0.0, 1.0])
        cols.append([-f[2], *tau])
    return np.array(cols).T


FRAMES = ["quad_x", "quad_plus"]


# --- allocation matrix -----------------------------------------------------------------------

@pytest.mark.parametrize("frame", FRAMES)
def test_matrix_equals_cross_product_geometry(frame):
    A = allocation_matrix(vehicle(frame))
    assert A.shape == (4, 4)
    np.testing.assert_allclose(A, matrix_by_cross_product(frame), rtol=1e-15, atol=1e-22)
    # other coefficients scale the rows they belong to
    A2 = allocation_matrix(vehicle(frame, rotor_thrust_coeff=2e-5, rotor_drag_coeff=5e-7, arm_length_m=0.3))
    np.testing.assert_allclose(A2, matrix_by_cross_product(frame, 2e-5, 5e-7, 0.3), rtol=1e-15, atol=1e-22)


def test_quad_x_signs_by_motor():
    """Each motor alone: thrust up, roll/pitch away from it, yaw by its spin (PX4 quad_x)."""
    A = allocation_matrix(vehicle("quad_x"))
    lever = ARM * D * B
    expected = {  # motor: (F, tau_x, tau_y, tau_z) per unit w^2
        0: (B, -lever, +lever, +C),  # 1 front-right CCW: right side up (- roll), nose up (+ pitch)
        1: (B, +lever, -lever, +C),  # 2 rear-left CCW: left side up (+ roll), tail up (- pitch)
        2: (B, +lever, +lever, -C),  # 3 front-left CW: left side up, nose up
        3: (B, -lever, -lever, -C),  # 4 rear-right CW: right side up, tail up
    }
    for i, col in expected.items():
        np.testing.assert_allclose(A[:, i], col, rtol=1e-15)


def test_quad_plus_signs_by_motor():
    A = allocation_matrix(vehicle("quad_plus"))
    lb = ARM * B
    expected = {
        0: (B, -lb, 0.0, +C),  # 1 right CCW: roll only
        1: (B, +lb, 0.0, +C),  # 2 left CCW
        2: (B, 0.0, +lb, -C),  # 3 front CW: pitch only
        3: (B, 0.0, -lb, -C),  # 4 rear CW
    }
    for i, col in expected.items():
        np.testing.assert_allclose(A[:, i], col, rtol=1e-15, atol=1e-22)


@pytest.mark.parametrize("frame", FRAMES)
def test_matrix_balanced(frame):
    """Equal speeds give pure thrust; CCW minus CW gives pure yaw."""
    A = allocation_matrix(vehicle(frame))
    np.testing.assert_allclose(A @ np.full(4, 400.0**2), [4 * B * 400.0**2, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(A @ np.array([1.0, 1.0, -1.0, -1.0]), [0, 0, 0, 4 * C], atol=1e-20)


# --- mixer: unsaturated ----------------------------------------------------------------------

@pytest.mark.parametrize("frame", FRAMES)
def test_mixer_round_trip_when_feasible(frame):
    # GIVEN wrenches produced by rotor speeds strictly inside the limits
    mixer = Mixer(vehicle(frame))
    A = matrix_by_cross_product(frame)
    rng = np.random.default_rng(5)
    for _ in range(500):
        w2 = rng.uniform(LO * 1.001, HI * 0.999, 4)
        wrench = A @ w2
        # WHEN allocated
        out = mixer.allocate(float(wrench[0]), wrench[1:])
        # THEN the same rotor speeds, the same wrench, no flag
        np.testing.assert_allclose(out.rotor_speed_sq, w2, rtol=1e-9)
        np.testing.assert_allclose(A @ out.rotor_speed_sq, wrench, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out.wrench, wrench, rtol=1e-9, atol=1e-12)
        assert not (out.rp_scaled or out.thrust_clamped or out.yaw_scaled or out.saturated)


# --- mixer: saturated ------------------------------------------------------------------------

def rp_spread(frame: str, tx: float, ty: float) -> np.ndarray:
    """w^2 that gives tau_x, tau_y with zero thrust and zero yaw (the roll/pitch part alone)."""
    return np.linalg.solve(matrix_by_cross_product(frame), [0.0, tx, ty, 0.0])


@pytest.mark.parametrize("frame", FRAMES)
def test_thrust_clamps_roll_pitch_kept(frame):
    # GIVEN full thrust plus a roll/pitch torque the rotors can give (spread < HI - LO)
    mixer = Mixer(vehicle(frame))
    tx, ty = 1.5, -2.0
    F = 4 * B * HI
    out = mixer.allocate(F, np.array([tx, ty, 0.0]))
    # THEN roll/pitch exact, thrust lowered to make room, yaw untouched
    np.testing.assert_allclose(out.wrench[1:3], [tx, ty], rtol=1e-9)
    assert out.wrench[0] < F
    assert abs(out.wrench[3]) < 1e-12
    assert out.thrust_clamped and not out.rp_scaled and not out.yaw_scaled and out.saturated
    # the highest rotor sits at the limit: thrust reduced by no more than needed
    assert out.rotor_speed_sq.max() == pytest.approx(HI, rel=1e-12)
    d = rp_spread(frame, tx, ty)
    assert out.wrench[0] == pytest.approx(4 * B * (HI - d.max()), rel=1e-12)
    # and the same at zero thrust: raised so that the lowest rotor sits at idle
    out = mixer.allocate(0.0, np.array([tx, ty, 0.0]))
    np.testing.assert_allclose(out.wrench[1:3], [tx, ty], rtol=1e-9)
    assert out.wrench[0] == pytest.approx(4 * B * (LO - d.min()), rel=1e-12)
    assert out.thrust_clamped and not out.rp_scaled


@pytest.mark.parametrize("frame", FRAMES)
def test_yaw_reduced_first(frame):
    # GIVEN hover thrust, a feasible roll/pitch, and more yaw than the rotors can give
    mixer = Mixer(vehicle(frame))
    F, tx, ty, tz = 29.4, 0.8, 0.5, 5.0
    out = mixer.allocate(F, np.array([tx, ty, tz]))
    # THEN roll/pitch and thrust exact, yaw reduced but same sign, as large as the limits allow
    np.testing.assert_allclose(out.wrench[:3], [F, tx, ty], rtol=1e-9)
    assert 0.0 < out.wrench[3] < tz
    assert out.yaw_scaled and not out.rp_scaled and not out.thrust_clamped
    assert np.isclose(out.rotor_speed_sq.max(), HI, rtol=1e-12) or np.isclose(out.rotor_speed_sq.min(), LO, rtol=1e-12)
    # by hand: w^2 = t + d + k y, y = yaw spread, t = F / 4b; k is the largest fraction in the box
    t = F / (4 * B)
    d = rp_spread(frame, tx, ty)
    y = np.linalg.solve(matrix_by_cross_product(frame), [0.0, 0.0, 0.0, tz])
    k = min((HI - t - d[i]) / y[i] if y[i] > 0 else (LO - t - d[i]) / y[i] for i in range(4))
    assert out.wrench[3] == pytest.approx(k * tz, rel=1e-9)
    # negative yaw the same way
    neg = mixer.allocate(F, np.array([tx, ty, -tz]))
    np.testing.assert_allclose(neg.wrench[:3], [F, tx, ty], rtol=1e-9)
    assert -tz < neg.wrench[3] < 0.0 and neg.yaw_scaled


@pytest.mark.parametrize("frame", FRAMES)
def test_roll_pitch_scaled_keep_direction(frame):
    # GIVEN a roll/pitch torque no set of rotor speeds can give
    mixer = Mixer(vehicle(frame))
    tx, ty = 30.0, -12.0
    assert np.ptp(rp_spread(frame, tx, ty)) > HI - LO
    out = mixer.allocate(29.4, np.array([tx, ty, 1.0]))
    # THEN the torque direction kept, scaled until the spread fills the range exactly
    assert out.rp_scaled and out.saturated
    scale = out.wrench[1] / tx
    assert 0.0 < scale < 1.0
    assert out.wrench[2] == pytest.approx(scale * ty, rel=1e-9)
    assert scale == pytest.approx((HI - LO) / np.ptp(rp_spread(frame, tx, ty)), rel=1e-9)
    assert out.rotor_speed_sq.min() == pytest.approx(LO, rel=1e-9)
    assert out.rotor_speed_sq.max() == pytest.approx(HI, rel=1e-9)
    assert out.wrench[3] == pytest.approx(0.0, abs=1e-12)  # no room left for yaw


wide = st.floats(min_value=-200.0, max_value=200.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(frame=st.sampled_from(FRAMES), F=st.floats(min_value=-50.0, max_value=200.0, allow_nan=False),
       tx=wide, ty=wide, tz=st.floats(min_value=-20.0, max_value=20.0, allow_nan=False),
       small=st.booleans())
def test_mixer_priority_property(frame, F, tx, ty, tz, small):
    if small:  # also sample the region where only some levels saturate
        tx, ty, tz = tx / 100.0, ty / 100.0, tz / 10.0
    mixer = Mixer(vehicle(frame))
    A = matrix_by_cross_product(frame)
    out = mixer.allocate(F, np.array([tx, ty, tz]))
    w2 = out.rotor_speed_sq
    # always inside the limits, and the reported wrench is the one those speeds make
    assert np.all(w2 >= LO) and np.all(w2 <= HI)
    np.testing.assert_allclose(out.wrench, A @ w2, rtol=1e-12, atol=1e-12)
    assert out.saturated == (out.rp_scaled or out.thrust_clamped or out.yaw_scaled)
    # level 1, roll/pitch: kept whenever some uniform thrust level fits the spread
    d = rp_spread(frame, tx, ty)
    span = float(np.ptp(d))
    assume(abs(span - (HI - LO)) > 1e-9 * HI)
    tol = 1e-9 * (1.0 + abs(tx) + abs(ty))
    if span < HI - LO:
        assert not out.rp_scaled
        assert abs(out.wrench[1] - tx) < tol and abs(out.wrench[2] - ty) < tol
        # level 2, thrust: kept whenever it fits around the spread
        t = F / (4 * B)
        t_lo, t_hi = LO - d.min(), HI - d.max()
        assume(min(abs(t - t_lo), abs(t - t_hi)) > 1e-9 * HI)
        if t_lo < t < t_hi:
            assert not out.thrust_clamped
            assert out.wrench[0] == pytest.approx(F, rel=1e-9, abs=1e-9)
        else:
            assert out.thrust_clamped
            assert out.wrench[0] == pytest.approx(4 * B * min(max(t, t_lo), t_hi), rel=1e-9)
    else:
        assert out.rp_scaled
        # direction kept: the achieved roll/pitch is a positive multiple of the request
        s = (out.wrench[1] * tx + out.wrench[2] * ty) / (tx * tx + ty * ty)
        assert 0.0 < s < 1.0
        np.testing.assert_allclose(out.wrench[1:3], [s * tx, s * ty], rtol=1e-9, atol=tol)
    # level 3, yaw: never amplified nor reversed; reduced exactly when flagged
    assert out.wrench[3] * math.copysign(1.0, tz) >= -1e-12  # A @ w2 rounds at ~1e-16 N m
    assert abs(out.wrench[3]) <= abs(tz) * (1 + 1e-9) + 1e-12
    if not out.yaw_scaled:
        assert out.wrench[3] == pytest.approx(tz, rel=1e-9, abs=1e-12)


# --- thrust curve ----------------------------------------------------------------------------

FACTORS = [0.0, 0.3, 1.0]


def curve_by_hand(u: float, k: float, f_max: float) -> float:
    return f_max * ((1.0 - k) * u + k * u * u)


@pytest.mark.parametrize("k", FACTORS)
def test_thrust_curve_inverse_and_monotone(k):
    curve = ThrustCurve(73.6, k)
    u = np.linspace(0.0, 1.0, 201)
    F = np.array([curve.to_newton(a) for a in u])
    np.testing.assert_allclose(F, [curve_by_hand(a, k, 73.6) for a in u], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose([curve.to_norm(f) for f in F], u, rtol=0, atol=1e-12)
    assert np.all(np.diff(F) > 0.0)
    f_grid = np.linspace(0.0, 73.6, 201)
    n = np.array([curve.to_norm(f) for f in f_grid])
    assert np.all(np.diff(n) > 0.0)
    np.testing.assert_allclose([curve.to_newton(a) for a in n], f_grid, rtol=0, atol=1e-12)
    # ends and clamps
    assert curve.to_newton(0.0) == 0.0 and curve.to_newton(1.0) == pytest.approx(73.6, rel=1e-15)
    assert curve.to_norm(0.0) == 0.0 and curve.to_norm(73.6) == pytest.approx(1.0, abs=1e-15)
    assert curve.to_norm(-10.0) == 0.0 and curve.to_norm(500.0) == 1.0
    assert curve.to_newton(-0.5) == 0.0 and curve.to_newton(1.7) == pytest.approx(73.6, rel=1e-15)


def test_thrust_curve_factor_one_is_square_law():
    curve = ThrustCurve(100.0, 1.0)
    assert curve.to_norm(25.0) == pytest.approx(0.5, abs=1e-15)
    assert curve.to_newton(0.5) == pytest.approx(25.0, abs=1e-12)
    lin = ThrustCurve(100.0, 0.0)
    assert lin.to_norm(25.0) == pytest.approx(0.25, abs=1e-15)


@pytest.mark.parametrize("k", FACTORS)
@pytest.mark.parametrize("hover", [0.3, 0.5, 0.72])
def test_from_hover(k, hover):
    curve = ThrustCurve.from_hover(hover, 29.4, k)
    assert curve.to_newton(hover) == pytest.approx(29.4, rel=1e-14)
    assert curve.to_norm(29.4) == pytest.approx(hover, abs=1e-12)
    assert curve.thrust_max_n == pytest.approx(29.4 / ((1 - k) * hover + k * hover**2), rel=1e-14)


def test_for_vehicle():
    v = vehicle("quad_x", thrust_model_factor=1.0)
    c = ThrustCurve.for_vehicle(v, 9.8)
    assert c.thrust_max_n == pytest.approx(4 * B * W_MAX**2, rel=1e-15) and c.factor == 1.0
    v = vehicle("quad_x", thrust_model_factor=0.3, hover_throttle=0.45, mass_kg=2.0)
    c = ThrustCurve.for_vehicle(v, 9.8)
    assert c.to_newton(0.45) == pytest.approx(2.0 * 9.8, rel=1e-14) and c.factor == 0.3


# --- mixer: the two modes against an independent computation ---------------------------------

def clip_by_hand(frame: str, thrust_n: float, torque) -> np.ndarray:
    """Per-rotor clipping written out: solve A w^2 = [F, tau] with the cross-product matrix,
    then each w_i^2 into [LO, HI] on its own."""
    w2 = np.linalg.solve(matrix_by_cross_product(frame), [thrust_n, *torque])
    return np.array([min(max(x, LO), HI) for x in w2])


@pytest.mark.parametrize("frame", FRAMES)
def test_clip_mixer_clips_each_rotor_alone(frame):
    # GIVEN the clip mixer and wrenches far outside what the rotors can make
    mixer = Mixer(vehicle(frame), "clip")
    A = matrix_by_cross_product(frame)
    rng = np.random.default_rng(11)
    saturated = 0
    for _ in range(300):
        F = rng.uniform(0.0, 90.0)
        tau = rng.uniform(-40.0, 40.0, 3) * np.array([1.0, 1.0, 0.05])
        # WHEN allocated
        out = mixer.allocate(F, tau)
        # THEN each rotor is the unconstrained solution clipped on its own, and the achieved
        # wrench is what those rotor speeds make
        expect = clip_by_hand(frame, F, tau)
        np.testing.assert_allclose(out.rotor_speed_sq, expect, rtol=1e-9)
        np.testing.assert_allclose(out.wrench, A @ expect, rtol=1e-9, atol=1e-9)
        saturated += out.saturated
    assert saturated > 100  # the draw did exercise the clipping


@pytest.mark.parametrize("frame", FRAMES)
def test_priority_and_clip_differ_exactly_as_designed(frame):
    # GIVEN hover thrust and a roll torque larger than the rotors can add at hover
    # (inside the rotors' roll/pitch spread HI - LO, beyond what they add at hover thrust)
    hover_F = 29.4
    tx = {"quad_x": 25.0, "quad_plus": 17.0}[frame]
    pri = Mixer(vehicle(frame), "priority").allocate(hover_F, np.array([tx, 0.0, 0.0]))
    clp = Mixer(vehicle(frame), "clip").allocate(hover_F, np.array([tx, 0.0, 0.0]))
    # THEN priority keeps the full roll torque (thrust shifted up), clip loses part of it
    # and keeps no roll/pitch priority: its roll is what the clipped rotors give
    assert pri.wrench[1] == pytest.approx(tx, rel=1e-9)
    assert pri.wrench[0] > hover_F
    expect = matrix_by_cross_product(frame) @ clip_by_hand(frame, hover_F, (tx, 0.0, 0.0))
    np.testing.assert_allclose(clp.wrench, expect, rtol=1e-9, atol=1e-9)
    assert clp.wrench[1] < tx - 1.0
    assert clp.rp_scaled and clp.saturated


def test_mixer_mode_unknown_is_an_error():
    with pytest.raises(ValueError, match="mixer: unknown 'airmode'"):
        Mixer(vehicle("quad_x"), "airmode")
