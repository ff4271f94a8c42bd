"""The fused RK4 steps of the plant (sim_bridge.dynamics.rk4_step picks one): the four stages
written out on local floats, without rotors and with rotors (lag and limits), the same
operations in the same order as ``dynamics.rk4_step_reference`` (``p``: a ``dynamics.PlantParams``) so that the results are the
same to the last bit (tests/test_fast_sim.py). Pure."""

from __future__ import annotations

import math

def stage_mass_inertia(t: float, th: float, dt: float, p, mi_cache: list | None) -> tuple:
    """(m, Ixx, Iyy, Izz) at the RK4 stage times t, t + dt/2 (``th``) and t + dt, each
    evaluated once; the one at t from ``mi_cache`` when the last step ended there (see
    ``rk4_step_direct``), which is then updated to this step's end."""
    if not p.variations:
        mi = (p.mass_kg, *p.inertia)
        return mi, mi, mi
    if mi_cache is not None and mi_cache[0] == t and mi_cache[2] is p:
        mi1 = mi_cache[1]
    else:
        mi1 = p.mass_inertia(t)
    t4 = t + dt
    mi4 = p.mass_inertia(t4)
    if mi_cache is not None:
        mi_cache[0], mi_cache[1], mi_cache[2] = t4, mi4, p
    return mi1, p.mass_inertia(th), mi4


def rk4_step_direct(t: float, x: list, u, dt: float, p, mi_cache: list | None = None) -> list:
    """``rk4_step`` with the motors off (the wrench is ``u``, constant over the step), fused:
    ``derivative`` written out for the four stages on local floats, the rotor speeds (whose
    derivative is zero) carried through, and the mass and inertia evaluated once per distinct
    stage time. The same operations in the same order as ``derivative`` and the generic RK4,
    so the same numbers to the last bit (tests/test_dynamics.py compares both).
    ``mi_cache`` ([t, (m, Ixx, Iyy, Izz), params], updated in place): the mass and inertia at
    the end of the previous step, which is this step's start when steps are chained (same t,
    same params)."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, r0, r1, r2, r3 = x
    nF, tx, ty, tz = -u[0], u[1], u[2], u[3]
    g = p.gravity_m_s2
    fdx, fdy, fdz = p.force_dist_ned
    dtx, dty, dtz = p.torque_dist_frd
    dl0, dl1, dl2 = p.drag_lin
    dq0, dq1, dq2 = p.drag_quad
    h2 = 0.5 * dt
    th = t + h2
    (m1, jx1, jy1, jz1), (m2, jx2, jy2, jz2), (m4, jx4, jy4, jz4) = stage_mass_inertia(t, th, dt, p, mi_cache)
    drag = dl0 or dl1 or dl2 or dq0 or dq1 or dq2
    if drag:
        wn1, wn2, wn4 = p.wind(t), p.wind(th), p.wind(t + dt)
    # k1
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    if drag:
        rx, ry, rz = vx - wn1[0], vy - wn1[1], vz - wn1[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d1_3 = (nF * b3x + fx) / m1
    d1_4 = (nF * b3y + fy) / m1
    d1_5 = g + (nF * b3z + fz) / m1
    d1_6 = 0.5 * (-qx * wx - qy * wy - qz * wz)
    d1_7 = 0.5 * (qw * wx + qy * wz - qz * wy)
    d1_8 = 0.5 * (qw * wy - qx * wz + qz * wx)
    d1_9 = 0.5 * (qw * wz + qx * wy - qy * wx)
    d1_10 = ((jy1 - jz1) * wy * wz + tx + dtx) / jx1
    d1_11 = ((jz1 - jx1) * wz * wx + ty + dty) / jy1
    d1_12 = ((jx1 - jy1) * wx * wy + tz + dtz) / jz1
    vx2 = vx + h2 * d1_3
    vy2 = vy + h2 * d1_4
    vz2 = vz + h2 * d1_5
    qw2 = qw + h2 * d1_6
    qx2 = qx + h2 * d1_7
    qy2 = qy + h2 * d1_8
    qz2 = qz + h2 * d1_9
    wx2 = wx + h2 * d1_10
    wy2 = wy + h2 * d1_11
    wz2 = wz + h2 * d1_12
    # k2
    b3x = 2.0 * (qx2 * qz2 + qw2 * qy2)
    b3y = 2.0 * (qy2 * qz2 - qw2 * qx2)
    b3z = 1.0 - 2.0 * (qx2 * qx2 + qy2 * qy2)
    if drag:
        rx, ry, rz = vx2 - wn2[0], vy2 - wn2[1], vz2 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d2_3 = (nF * b3x + fx) / m2
    d2_4 = (nF * b3y + fy) / m2
    d2_5 = g + (nF * b3z + fz) / m2
    d2_6 = 0.5 * (-qx2 * wx2 - qy2 * wy2 - qz2 * wz2)
    d2_7 = 0.5 * (qw2 * wx2 + qy2 * wz2 - qz2 * wy2)
    d2_8 = 0.5 * (qw2 * wy2 - qx2 * wz2 + qz2 * wx2)
    d2_9 = 0.5 * (qw2 * wz2 + qx2 * wy2 - qy2 * wx2)
    d2_10 = ((jy2 - jz2) * wy2 * wz2 + tx + dtx) / jx2
    d2_11 = ((jz2 - jx2) * wz2 * wx2 + ty + dty) / jy2
    d2_12 = ((jx2 - jy2) * wx2 * wy2 + tz + dtz) / jz2
    vx3 = vx + h2 * d2_3
    vy3 = vy + h2 * d2_4
    vz3 = vz + h2 * d2_5
    qw3 = qw + h2 * d2_6
    qx3 = qx + h2 * d2_7
    qy3 = qy + h2 * d2_8
    qz3 = qz + h2 * d2_9
    wx3 = wx + h2 * d2_10
    wy3 = wy + h2 * d2_11
    wz3 = wz + h2 * d2_12
    # k3
    b3x = 2.0 * (qx3 * qz3 + qw3 * qy3)
    b3y = 2.0 * (qy3 * qz3 - qw3 * qx3)
    b3z = 1.0 - 2.0 * (qx3 * qx3 + qy3 * qy3)
    if drag:
        rx, ry, rz = vx3 - wn2[0], vy3 - wn2[1], vz3 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d3_3 = (nF * b3x + fx) / m2
    d3_4 = (nF * b3y + fy) / m2
    d3_5 = g + (nF * b3z + fz) / m2
    d3_6 = 0.5 * (-qx3 * wx3 - qy3 * wy3 - qz3 * wz3)
    d3_7 = 0.5 * (qw3 * wx3 + qy3 * wz3 - qz3 * wy3)
    d3_8 = 0.5 * (qw3 * wy3 - qx3 * wz3 + qz3 * wx3)
    d3_9 = 0.5 * (qw3 * wz3 + qx3 * wy3 - qy3 * wx3)
    d3_10 = ((jy2 - jz2) * wy3 * wz3 + tx + dtx) / jx2
    d3_11 = ((jz2 - jx2) * wz3 * wx3 + ty + dty) / jy2
    d3_12 = ((jx2 - jy2) * wx3 * wy3 + tz + dtz) / jz2
    vx4 = vx + dt * d3_3
    vy4 = vy + dt * d3_4
    vz4 = vz + dt * d3_5
    qw4 = qw + dt * d3_6
    qx4 = qx + dt * d3_7
    qy4 = qy + dt * d3_8
    qz4 = qz + dt * d3_9
    wx4 = wx + dt * d3_10
    wy4 = wy + dt * d3_11
    wz4 = wz + dt * d3_12
    # k4
    b3x = 2.0 * (qx4 * qz4 + qw4 * qy4)
    b3y = 2.0 * (qy4 * qz4 - qw4 * qx4)
    b3z = 1.0 - 2.0 * (qx4 * qx4 + qy4 * qy4)
    if drag:
        rx, ry, rz = vx4 - wn4[0], vy4 - wn4[1], vz4 - wn4[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d4_3 = (nF * b3x + fx) / m4
    d4_4 = (nF * b3y + fy) / m4
    d4_5 = g + (nF * b3z + fz) / m4
    d4_6 = 0.5 * (-qx4 * wx4 - qy4 * wy4 - qz4 * wz4)
    d4_7 = 0.5 * (qw4 * wx4 + qy4 * wz4 - qz4 * wy4)
    d4_8 = 0.5 * (qw4 * wy4 - qx4 * wz4 + qz4 * wx4)
    d4_9 = 0.5 * (qw4 * wz4 + qx4 * wy4 - qy4 * wx4)
    d4_10 = ((jy4 - jz4) * wy4 * wz4 + tx + dtx) / jx4
    d4_11 = ((jz4 - jx4) * wz4 * wx4 + ty + dty) / jy4
    d4_12 = ((jx4 - jy4) * wx4 * wy4 + tz + dtz) / jz4
    d6 = dt / 6.0
    pxn = px + d6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
    pyn = py + d6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
    pzn = pz + d6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
    vxn = vx + d6 * (d1_3 + 2.0 * d2_3 + 2.0 * d3_3 + d4_3)
    vyn = vy + d6 * (d1_4 + 2.0 * d2_4 + 2.0 * d3_4 + d4_4)
    vzn = vz + d6 * (d1_5 + 2.0 * d2_5 + 2.0 * d3_5 + d4_5)
    qwn = qw + d6 * (d1_6 + 2.0 * d2_6 + 2.0 * d3_6 + d4_6)
    qxn = qx + d6 * (d1_7 + 2.0 * d2_7 + 2.0 * d3_7 + d4_7)
    qyn = qy + d6 * (d1_8 + 2.0 * d2_8 + 2.0 * d3_8 + d4_8)
    qzn = qz + d6 * (d1_9 + 2.0 * d2_9 + 2.0 * d3_9 + d4_9)
    wxn = wx + d6 * (d1_10 + 2.0 * d2_10 + 2.0 * d3_10 + d4_10)
    wyn = wy + d6 * (d1_11 + 2.0 * d2_11 + 2.0 * d3_11 + d4_11)
    wzn = wz + d6 * (d1_12 + 2.0 * d2_12 + 2.0 * d3_12 + d4_12)

    n = math.sqrt(qwn * qwn + qxn * qxn + qyn * qyn + qzn * qzn)
    # rotor speeds: x + dt/6 (0 + 2 0 + 2 0 + 0), written as x + 0.0 to keep the bits
    return [pxn, pyn, pzn, vxn, vyn, vzn, qwn / n, qxn / n, qyn / n, qzn / n, wxn, wyn, wzn,
            r0 + 0.0, r1 + 0.0, r2 + 0.0, r3 + 0.0]


def rk4_step_rotors(t: float, x: list, u, dt: float, p, mi_cache: list | None = None) -> list:
    """``rk4_step_reference`` with the motors on and a motor lag, fused as ``rk4_step_direct``
    is: the rotor speeds are states (first-order lag towards the clamped commands ``u``), so
    the wrench (``wrench_of``) is evaluated from each stage's speeds, inlined; the same
    operations in the same order as ``derivative`` and the generic RK4, so the same numbers to
    the last bit (tests/test_fast_sim.py). ``mi_cache``: see ``rk4_step_direct``."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, r0, r1, r2, r3 = x
    lo, hi = p.rotor_min, p.rotor_max
    c0, c1, c2, c3 = (min(max(u[0], lo), hi), min(max(u[1], lo), hi),
                      min(max(u[2], lo), hi), min(max(u[3], lo), hi))
    k = 1.0 / p.motor_tau_s
    (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = p.alloc
    g = p.gravity_m_s2
    fdx, fdy, fdz = p.force_dist_ned
    dtx, dty, dtz = p.torque_dist_frd
    dl0, dl1, dl2 = p.drag_lin
    dq0, dq1, dq2 = p.drag_quad
    h2 = 0.5 * dt
    th = t + h2
    (m1, jx1, jy1, jz1), (m2, jx2, jy2, jz2), (m4, jx4, jy4, jz4) = stage_mass_inertia(t, th, dt, p, mi_cache)
    drag = dl0 or dl1 or dl2 or dq0 or dq1 or dq2
    if drag:
        wn1, wn2, wn4 = p.wind(t), p.wind(th), p.wind(t + dt)
    # k1
    w0, w1, w2, w3 = r0 * r0, r1 * r1, r2 * r2, r3 * r3
    nF = -(a00 * w0 + a01 * w1 + a02 * w2 + a03 * w3)
    tx = a10 * w0 + a11 * w1 + a12 * w2 + a13 * w3
    ty = a20 * w0 + a21 * w1 + a22 * w2 + a23 * w3
    tz = a30 * w0 + a31 * w1 + a32 * w2 + a33 * w3
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    if drag:
        rx, ry, rz = vx - wn1[0], vy - wn1[1], vz - wn1[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d1_3 = (nF * b3x + fx) / m1
    d1_4 = (nF * b3y + fy) / m1
    d1_5 = g + (nF * b3z + fz) / m1
    d1_6 = 0.5 * (-qx * wx - qy * wy - qz * wz)
    d1_7 = 0.5 * (qw * wx + qy * wz - qz * wy)
    d1_8 = 0.5 * (qw * wy - qx * wz + qz * wx)
    d1_9 = 0.5 * (qw * wz + qx * wy - qy * wx)
    d1_10 = ((jy1 - jz1) * wy * wz + tx + dtx) / jx1
    d1_11 = ((jz1 - jx1) * wz * wx + ty + dty) / jy1
    d1_12 = ((jx1 - jy1) * wx * wy + tz + dtz) / jz1
    d1_13 = k * (c0 - r0)
    d1_14 = k * (c1 - r1)
    d1_15 = k * (c2 - r2)
    d1_16 = k * (c3 - r3)
    vx2 = vx + h2 * d1_3
    vy2 = vy + h2 * d1_4
    vz2 = vz + h2 * d1_5
    qw2 = qw + h2 * d1_6
    qx2 = qx + h2 * d1_7
    qy2 = qy + h2 * d1_8
    qz2 = qz + h2 * d1_9
    wx2 = wx + h2 * d1_10
    wy2 = wy + h2 * d1_11
    wz2 = wz + h2 * d1_12
    r02 = r0 + h2 * d1_13
    r12 = r1 + h2 * d1_14
    r22 = r2 + h2 * d1_15
    r32 = r3 + h2 * d1_16
    # k2
    w0, w1, w2, w3 = r02 * r02, r12 * r12, r22 * r22, r32 * r32
    nF = -(a00 * w0 + a01 * w1 + a02 * w2 + a03 * w3)
    tx = a10 * w0 + a11 * w1 + a12 * w2 + a13 * w3
    ty = a20 * w0 + a21 * w1 + a22 * w2 + a23 * w3
    tz = a30 * w0 + a31 * w1 + a32 * w2 + a33 * w3
    b3x = 2.0 * (qx2 * qz2 + qw2 * qy2)
    b3y = 2.0 * (qy2 * qz2 - qw2 * qx2)
    b3z = 1.0 - 2.0 * (qx2 * qx2 + qy2 * qy2)
    if drag:
        rx, ry, rz = vx2 - wn2[0], vy2 - wn2[1], vz2 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d2_3 = (nF * b3x + fx) / m2
    d2_4 = (nF * b3y + fy) / m2
    d2_5 = g + (nF * b3z + fz) / m2
    d2_6 = 0.5 * (-qx2 * wx2 - qy2 * wy2 - qz2 * wz2)
    d2_7 = 0.5 * (qw2 * wx2 + qy2 * wz2 - qz2 * wy2)
    d2_8 = 0.5 * (qw2 * wy2 - qx2 * wz2 + qz2 * wx2)
    d2_9 = 0.5 * (qw2 * wz2 + qx2 * wy2 - qy2 * wx2)
    d2_10 = ((jy2 - jz2) * wy2 * wz2 + tx + dtx) / jx2
    d2_11 = ((jz2 - jx2) * wz2 * wx2 + ty + dty) / jy2
    d2_12 = ((jx2 - jy2) * wx2 * wy2 + tz + dtz) / jz2
    d2_13 = k * (c0 - r02)
    d2_14 = k * (c1 - r12)
    d2_15 = k * (c2 - r22)
    d2_16 = k * (c3 - r32)
    vx3 = vx + h2 * d2_3
    vy3 = vy + h2 * d2_4
    vz3 = vz + h2 * d2_5
    qw3 = qw + h2 * d2_6
    qx3 = qx + h2 * d2_7
    qy3 = qy + h2 * d2_8
    qz3 = qz + h2 * d2_9
    wx3 = wx + h2 * d2_10
    wy3 = wy + h2 * d2_11
    wz3 = wz + h2 * d2_12
    r03 = r0 + h2 * d2_13
    r13 = r1 + h2 * d2_14
    r23 = r2 + h2 * d2_15
    r33 = r3 + h2 * d2_16
    # k3
    w0, w1, w2, w3 = r03 * r03, r13 * r13, r23 * r23, r33 * r33
    nF = -(a00 * w0 + a01 * w1 + a02 * w2 + a03 * w3)
    tx = a10 * w0 + a11 * w1 + a12 * w2 + a13 * w3
    ty = a20 * w0 + a21 * w1 + a22 * w2 + a23 * w3
    tz = a30 * w0 + a31 * w1 + a32 * w2 + a33 * w3
    b3x = 2.0 * (qx3 * qz3 + qw3 * qy3)
    b3y = 2.0 * (qy3 * qz3 - qw3 * qx3)
    b3z = 1.0 - 2.0 * (qx3 * qx3 + qy3 * qy3)
    if drag:
        rx, ry, rz = vx3 - wn2[0], vy3 - wn2[1], vz3 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d3_3 = (nF * b3x + fx) / m2
    d3_4 = (nF * b3y + fy) / m2
    d3_5 = g + (nF * b3z + fz) / m2
    d3_6 = 0.5 * (-qx3 * wx3 - qy3 * wy3 - qz3 * wz3)
    d3_7 = 0.5 * (qw3 * wx3 + qy3 * wz3 - qz3 * wy3)
    d3_8 = 0.5 * (qw3 * wy3 - qx3 * wz3 + qz3 * wx3)
    d3_9 = 0.5 * (qw3 * wz3 + qx3 * wy3 - qy3 * wx3)
    d3_10 = ((jy2 - jz2) * wy3 * wz3 + tx + dtx) / jx2
    d3_11 = ((jz2 - jx2) * wz3 * wx3 + ty + dty) / jy2
    d3_12 = ((jx2 - jy2) * wx3 * wy3 + tz + dtz) / jz2
    d3_13 = k * (c0 - r03)
    d3_14 = k * (c1 - r13)
    d3_15 = k * (c2 - r23)
    d3_16 = k * (c3 - r33)
    vx4 = vx + dt * d3_3
    vy4 = vy + dt * d3_4
    vz4 = vz + dt * d3_5
    qw4 = qw + dt * d3_6
    qx4 = qx + dt * d3_7
    qy4 = qy + dt * d3_8
    qz4 = qz + dt * d3_9
    wx4 = wx + dt * d3_10
    wy4 = wy + dt * d3_11
    wz4 = wz + dt * d3_12
    r04 = r0 + dt * d3_13
    r14 = r1 + dt * d3_14
    r24 = r2 + dt * d3_15
    r34 = r3 + dt * d3_16
    # k4
    w0, w1, w2, w3 = r04 * r04, r14 * r14, r24 * r24, r34 * r34
    nF = -(a00 * w0 + a01 * w1 + a02 * w2 + a03 * w3)
    tx = a10 * w0 + a11 * w1 + a12 * w2 + a13 * w3
    ty = a20 * w0 + a21 * w1 + a22 * w2 + a23 * w3
    tz = a30 * w0 + a31 * w1 + a32 * w2 + a33 * w3
    b3x = 2.0 * (qx4 * qz4 + qw4 * qy4)
    b3y = 2.0 * (qy4 * qz4 - qw4 * qx4)
    b3z = 1.0 - 2.0 * (qx4 * qx4 + qy4 * qy4)
    if drag:
        rx, ry, rz = vx4 - wn4[0], vy4 - wn4[1], vz4 - wn4[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d4_3 = (nF * b3x + fx) / m4
    d4_4 = (nF * b3y + fy) / m4
    d4_5 = g + (nF * b3z + fz) / m4
    d4_6 = 0.5 * (-qx4 * wx4 - qy4 * wy4 - qz4 * wz4)
    d4_7 = 0.5 * (qw4 * wx4 + qy4 * wz4 - qz4 * wy4)
    d4_8 = 0.5 * (qw4 * wy4 - qx4 * wz4 + qz4 * wx4)
    d4_9 = 0.5 * (qw4 * wz4 + qx4 * wy4 - qy4 * wx4)
    d4_10 = ((jy4 - jz4) * wy4 * wz4 + tx + dtx) / jx4
    d4_11 = ((jz4 - jx4) * wz4 * wx4 + ty + dty) / jy4
    d4_12 = ((jx4 - jy4) * wx4 * wy4 + tz + dtz) / jz4
    d4_13 = k * (c0 - r04)
    d4_14 = k * (c1 - r14)
    d4_15 = k * (c2 - r24)
    d4_16 = k * (c3 - r34)
    d6 = dt / 6.0
    pxn = px + d6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
    pyn = py + d6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
    pzn = pz + d6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
    qwn = qw + d6 * (d1_6 + 2.0 * d2_6 + 2.0 * d3_6 + d4_6)
    qxn = qx + d6 * (d1_7 + 2.0 * d2_7 + 2.0 * d3_7 + d4_7)
    qyn = qy + d6 * (d1_8 + 2.0 * d2_8 + 2.0 * d3_8 + d4_8)
    qzn = qz + d6 * (d1_9 + 2.0 * d2_9 + 2.0 * d3_9 + d4_9)
    n = math.sqrt(qwn * qwn + qxn * qxn + qyn * qyn + qzn * qzn)
    return [pxn, pyn, pzn,
            vx + d6 * (d1_3 + 2.0 * d2_3 + 2.0 * d3_3 + d4_3),
            vy + d6 * (d1_4 + 2.0 * d2_4 + 2.0 * d3_4 + d4_4),
            vz + d6 * (d1_5 + 2.0 * d2_5 + 2.0 * d3_5 + d4_5),
            qwn / n, qxn / n, qyn / n, qzn / n,
            wx + d6 * (d1_10 + 2.0 * d2_10 + 2.0 * d3_10 + d4_10),
            wy + d6 * (d1_11 + 2.0 * d2_11 + 2.0 * d3_11 + d4_11),
            wz + d6 * (d1_12 + 2.0 * d2_12 + 2.0 * d3_12 + d4_12),
            r0 + d6 * (d1_13 + 2.0 * d2_13 + 2.0 * d3_13 + d4_13),
            r1 + d6 * (d1_14 + 2.0 * d2_14 + 2.0 * d3_14 + d4_14),
            r2 + d6 * (d1_15 + 2.0 * d2_15 + 2.0 * d3_15 + d4_15),
            r3 + d6 * (d1_16 + 2.0 * d2_16 + 2.0 * d3_16 + d4_16)]
