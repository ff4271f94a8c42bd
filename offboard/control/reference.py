"""Rate- and acceleration-limited attitude reference (D16, ours). Pure.

The position loop's desired attitude q_d can jump: when the tilt clamp or the thrust floor
releases, or at a large initial error. The AFTSMC tracks whatever it is given, and a q_d
that moves faster than the rotors can turn the vehicle makes it ask for several times the
torque they have (the rotors saturate, the error overshoots). This generator gives the
attitude loop a reference q_r that follows q_d with its body rate and acceleration limited
to what the vehicle can follow:

    phi    = rotation vector of q_r^* (x) q_d, split into tilt (swing) and yaw (twist about
             body z); the yaw part is weighted by 1 / (1 + (|phi_tilt| / tilt_priority)^2),
             so a large tilt error is corrected first (reduced attitude) and the heading after
    w_des  = sat_wmax(w_ff + sign(phi) min(k_l |phi|, sqrt(2 0.8 a_max |phi|)))   per axis
             (w_ff: the rate of q_d itself, in q_r's frame; the square root is the braking
             curve: from w_des the rate can be stopped on the target within the limit)
    w_dot  = sat_amax(k_w (w_des - w_r)),      k_w = 2 wn, k_l = wn / 2 (critically damped)
    q_r   <- q_r (x) exp(w_r dt / 2)

Per axis, the saturations are the limits of ``AttitudeGains`` (``ref_rate_max_rad_s``,
``ref_acc_max_rad_s2``; roll, pitch, yaw). Near q_d (no limit active) the error phi obeys
phi'' + 2 wn phi' + wn^2 phi = (feed-forward lag only), so slow references are tracked as
before. The generator starts at the measured attitude and rate (clipped to the limits).
"""

from __future__ import annotations

import math


def _q_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _rotvec(q):
    """Rotation vector of a unit quaternion with w >= 0 (angle in [0, pi])."""
    w, x, y, z = q
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(n, w) / n
    return (k * x, k * y, k * z)


def split_tilt_yaw(q_e):
    """q_e = q_tilt (x) q_yaw with q_yaw about body z (swing-twist): the rotation vectors of
    the tilt (its z component is 0) and of the yaw. q_e with w >= 0."""
    w, x, y, z = q_e
    t = math.hypot(w, z)
    if t < 1e-9:  # a pure 180 degree tilt: the twist is undefined, take none
        return _rotvec((0.0, x, y, 0.0) if w >= 0.0 else (0.0, -x, -y, 0.0)), (0.0, 0.0, 0.0)
    tw = (w / t, 0.0, 0.0, z / t)
    sw = _q_mul(q_e, (tw[0], 0.0, 0.0, -tw[3]))  # q_e (x) twist^*
    if sw[0] < 0.0:
        sw = tuple(-c for c in sw)
    if tw[0] < 0.0:
        tw = tuple(-c for c in tw)
    return _rotvec(sw), _rotvec(tw)


def _sat(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class AttitudeReferenceLimiter:
    """q_d -> (q_r, w_r, w_r_dot), body frame of q_r [rad/s, rad/s^2]."""

    def __init__(self, wn_rad_s: float, rate_max_rad_s, acc_max_rad_s2, tilt_priority_rad: float):
        self.k_w = 2.0 * wn_rad_s
        self.k_l = 0.5 * wn_rad_s
        self.w_max = tuple(float(x) for x in rate_max_rad_s)
        self.a_max = tuple(float(x) for x in acc_max_rad_s2)
        self.tilt_priority = tilt_priority_rad
        self._brake = 0.8  # of the acceleration limit, kept for braking onto the target
        self.reset()

    def reset(self) -> None:
        self.q = None
        self.w = [0.0, 0.0, 0.0]
        self.qd_prev = None

    def start(self, q_wxyz, rate_frd_rad_s) -> None:
        self.q = tuple(float(c) for c in q_wxyz)
        self.w = [_sat(float(r), m) for r, m in zip(rate_frd_rad_s, self.w_max)]

    def step(self, q_d, dt_s: float, q_meas=None, rate_meas=(0.0, 0.0, 0.0)):
        """One step: (q_r, w_r, w_r_dot) as tuples. Starts at ``q_meas`` (else at q_d)."""
        q_d = tuple(float(c) for c in q_d)
        if self.q is None:
            self.start(q_meas if q_meas is not None else q_d, rate_meas)
        q_r = self.q
        # the rate of q_d (finite difference), in q_d's body frame
        wff = (0.0, 0.0, 0.0)
        prev = self.qd_prev
        if prev is not None and dt_s > 0.0:
            dq = _q_mul((prev[0], -prev[1], -prev[2], -prev[3]), q_d)
            if dq[0] < 0.0:
                dq = tuple(-c for c in dq)
            rv = _rotvec(dq)
            wff = (rv[0] / dt_s, rv[1] / dt_s, rv[2] / dt_s)
        self.qd_prev = q_d
        if dt_s <= 0.0:
            return q_r, tuple(self.w), (0.0, 0.0, 0.0)
        q_e = _q_mul((q_r[0], -q_r[1], -q_r[2], -q_r[3]), q_d)
        if q_e[0] < 0.0:
            q_e = tuple(-c for c in q_e)
        tilt, yaw = split_tilt_yaw(q_e)
        a_tilt = math.hypot(tilt[0], tilt[1])
        ky = 1.0 / (1.0 + (a_tilt / self.tilt_priority) ** 2)
        phi = (tilt[0] + ky * yaw[0], tilt[1] + ky * yaw[1], tilt[2] + ky * yaw[2])
        # w_ff from q_d's frame into q_r's: v_r = R(q_e) v_d
        ew, ex, ey, ez = q_e
        v = wff
        tx = 2.0 * (ey * v[2] - ez * v[1])
        ty = 2.0 * (ez * v[0] - ex * v[2])
        tz = 2.0 * (ex * v[1] - ey * v[0])
        wff_r = (v[0] + ew * tx + (ey * tz - ez * ty), v[1] + ew * ty + (ez * tx - ex * tz),
                 v[2] + ew * tz + (ex * ty - ey * tx))
        w = self.w
        k_w, k_l = self.k_w, self.k_l
        acc = [0.0, 0.0, 0.0]
        for i in (0, 1, 2):
            a_i, p = self.a_max[i], phi[i]
            ff = _sat(ky * wff_r[i] if i == 2 else wff_r[i], self.w_max[i])
            # linear near the target, the braking curve sqrt(2 a |phi|) beyond it, so that
            # the rate can always be stopped at the target with the acceleration allowed
            fb = min(k_l * abs(p), math.sqrt(2.0 * self._brake * a_i * abs(p)))
            w_des = _sat(ff + math.copysign(fb, p), self.w_max[i])
            acc[i] = _sat(k_w * (w_des - w[i]), a_i)
        w_new = [w[i] + acc[i] * dt_s for i in (0, 1, 2)]
        # q_r (x) exp(w dt / 2) with the mean rate over the step
        hx, hy, hz = (0.25 * dt_s * (w[i] + w_new[i]) for i in (0, 1, 2))
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
        if hn > 1e-12:
            s = math.sin(hn) / hn
            dq = (math.cos(hn), s * hx, s * hy, s * hz)
        else:
            dq = (1.0, hx, hy, hz)
        q_new = _q_mul(q_r, dq)
        n = math.sqrt(sum(c * c for c in q_new))
        self.q = tuple(c / n for c in q_new)
        self.w = w_new
        return self.q, tuple(w_new), tuple(acc)
