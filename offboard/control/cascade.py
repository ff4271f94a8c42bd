"""The paper's cascade: ABC (outer) -> q_d, F -> AFTSMC (inner) -> tau, with the desired
body rate of q_d (D12) and all three outputs of docs/control.md. Pure: explicit state,
``reset()``, one ``update(state, ref, dt)``.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.core.allocation import Mixer, ThrustCurve, allocation_matrix
from offboard.control.attitude import AFTSMC
from offboard.control.position import AccelerationObserver, AdaptiveBackstepping, attitude_from_b3_yaw
from offboard.control.reference import AttitudeReferenceLimiter
from offboard.core.geometry import q_conj, q_mul
from offboard.core.params import AttitudeGains, Config, PositionGains, VehicleParams
from offboard.core.types import ControlOutput, Limits, Reference, VehicleState


class DesiredRateFilter:
    """w_d and w_d_dot of q_d by a second-order filter on the quaternion (D12):
    q_f'' = wn^2 (q_d - q_f) - 2 zeta wn q_f', integrated exactly for q_d held over dt, then
    w_d = 2 vec(q_f^* (x) q_f') / |q_f|^2 and w_d_dot = 2 vec(q_f^* (x) q_f'') / |q_f|^2.
    (The derivative of q_f^* (x) q_f' adds q_f'^* (x) q_f', whose vector part is zero.)"""

    def __init__(self, wn_rad_s: float, zeta: float):
        self.wn = wn_rad_s
        self.zeta = zeta
        self._dt = None
        self._phi = None
        self._wn2 = wn_rad_s * wn_rad_s
        self._c = 2.0 * zeta * wn_rad_s
        self._k_v = self._c / self._wn2
        self.reset()

    def reset(self) -> None:
        self.q = None
        self.q_dot = [0.0, 0.0, 0.0, 0.0]
        self.u_prev = None

    def _transition(self, h: float):
        """exp(A h) for A = [[0, 1], [-wn^2, -2 zeta wn]] in closed form."""
        if h != self._dt:
            wn, z = self.wn, self.zeta
            sig = -z * wn  # A = sig I + N with N^2 = wn^2 (z^2 - 1) I
            q = wn * wn * (z * z - 1.0)
            if q > 1e-12:
                r = math.sqrt(q)
                c, sn = math.cosh(r * h), math.sinh(r * h) / r
            elif q < -1e-12:
                r = math.sqrt(-q)
                c, sn = math.cos(r * h), math.sin(r * h) / r
            else:
                c, sn = 1.0, h
            ex = math.exp(sig * h)
            # N = [[z wn, 1], [-wn^2, -z wn]]
            self._phi = (ex * (c + sn * z * wn), ex * sn, -ex * sn * wn * wn, ex * (c - sn * z * wn))
            self._dt = h
        return self._phi

    def update(self, q_d, dt_s: float) -> tuple[tuple, tuple]:
        """(w_d, w_d_dot) as tuples of floats [rad/s, rad/s^2], body frame of q_d."""
        return self.step_raw(q_d.tolist() if isinstance(q_d, np.ndarray) else list(q_d), dt_s)

    def step_raw(self, qd_in: list, dt_s: float) -> tuple[tuple, tuple]:
        """``update`` for q_d given as a list of 4 floats (kept by the filter: pass a fresh one)."""
        q = self.q
        if q is None:
            self.q = qd_in
            self.u_prev = qd_in
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u0, u1, u2, u3 = qd_in
        if u0 * q[0] + u1 * q[1] + u2 * q[2] + u3 * q[3] < 0.0:
            u0, u1, u2, u3 = -u0, -u1, -u2, -u3  # same attitude: keep the filter's hemisphere
            qd_in = [u0, u1, u2, u3]
        if dt_s <= 0.0:
            return _rate_of(q, self.q_dot), (0.0, 0.0, 0.0)
        p00, p01, p10, p11 = self._phi if dt_s == self._dt else self._transition(dt_s)
        wn2, c, k_v = self._wn2, self._c, self._k_v
        # The input ramps from the previous q_d to this one over the step (first-order hold;
        # a held input would make q_f'' a sawtooth biased by wn^2 |q_d'| dt / 2). For a ramp
        # u = u0 + v t, y = q_f - u + c v / wn^2 obeys the homogeneous equation.
        # (The four components unrolled; each is y, yd -> Phi (y, yd).)
        inv_dt = 1.0 / dt_s
        qd0, qd1, qd2, qd3 = self.q_dot
        o0, o1, o2, o3 = self.u_prev
        v = (u0 - o0) * inv_dt
        y, yd = q[0] - o0 + k_v * v, qd0 - v
        y, yd = p00 * y + p01 * yd, p10 * y + p11 * yd
        n0, r0 = y + u0 - k_v * v, yd + v
        a0 = wn2 * (u0 - n0) - c * r0
        v = (u1 - o1) * inv_dt
        y, yd = q[1] - o1 + k_v * v, qd1 - v
        y, yd = p00 * y + p01 * yd, p10 * y + p11 * yd
        n1, r1 = y + u1 - k_v * v, yd + v
        a1 = wn2 * (u1 - n1) - c * r1
        v = (u2 - o2) * inv_dt
        y, yd = q[2] - o2 + k_v * v, qd2 - v
        y, yd = p00 * y + p01 * yd, p10 * y + p11 * yd
        n2, r2 = y + u2 - k_v * v, yd + v
        a2 = wn2 * (u2 - n2) - c * r2
        v = (u3 - o3) * inv_dt
        y, yd = q[3] - o3 + k_v * v, qd3 - v
        y, yd = p00 * y + p01 * yd, p10 * y + p11 * yd
        n3, r3 = y + u3 - k_v * v, yd + v
        a3 = wn2 * (u3 - n3) - c * r3
        self.q, self.q_dot, self.u_prev = [n0, n1, n2, n3], [r0, r1, r2, r3], qd_in
        # _rate_of(q_f, q_f') and _rate_of(q_f, q_f''), sharing 2 / |q_f|^2
        k = 2.0 / (n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
        return ((k * (n0 * r1 - n1 * r0 - n2 * r3 + n3 * r2),
                 k * (n0 * r2 + n1 * r3 - n2 * r0 - n3 * r1),
                 k * (n0 * r3 - n1 * r2 + n2 * r1 - n3 * r0)),
                (k * (n0 * a1 - n1 * a0 - n2 * a3 + n3 * a2),
                 k * (n0 * a2 + n1 * a3 - n2 * a0 - n3 * a1),
                 k * (n0 * a3 - n1 * a2 + n2 * a1 - n3 * a0)))


def _rate_of(q, q_dot) -> np.ndarray:
    """2 vec(q^* (x) q_dot) / |q|^2."""
    w, x, y, z = q
    a, b, c, d = q_dot
    k = 2.0 / (w * w + x * x + y * y + z * z)
    return (k * (w * b - x * a - y * d + z * c),
            k * (w * c + x * d - y * a - z * b),
            k * (w * d - x * c + y * b - z * a))


def flat_rates(mass_kg: float, force_ned_n: np.ndarray, ref: Reference, yaw_rad: float,
               h: float = 1e-3, force_rates=None, tilt_max_rad: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """w_d, w_d_dot from the reference's jerk and snap (flat feed-forward, D12): the force
    f(tau) = f - m j_d tau - m s_d tau^2 / 2 is mapped to q_d(tau) and differentiated by
    central differences in tau (exact to O(h^2) for the feed-forward part).
    ``force_rates``: (f_dot, f_ddot) in place of (-m j_d, -m s_d) (D21: the law's own);
    ``tilt_max_rad``: b3 limited as the position law limits it (q_d stands still at the clamp)."""
    jerk = ref.jerk_ned_m_s3 if ref.jerk_ned_m_s3 is not None else np.zeros(3)
    snap = ref.snap_ned_m_s4 if ref.snap_ned_m_s4 is not None else np.zeros(3)

    force_ned_n = np.asarray(force_ned_n, dtype=float)
    if force_rates is None:
        f_dot, f_ddot = -mass_kg * jerk, -mass_kg * snap
    else:
        f_dot, f_ddot = np.asarray(force_rates[0], dtype=float), np.asarray(force_rates[1], dtype=float)

    cos_max = None if tilt_max_rad is None else math.cos(tilt_max_rad)

    def qd_at(t: float) -> np.ndarray:
        f = force_ned_n + f_dot * t + 0.5 * f_ddot * t * t
        yaw = yaw_rad + ref.yaw_rate_rad_s * t + 0.5 * ref.yaw_acc_rad_s2 * t * t
        b3 = f / np.linalg.norm(f)
        if cos_max is not None and b3[2] < cos_max:  # the law's tilt clamp (horizontal direction kept)
            hz = math.hypot(b3[0], b3[1])
            b3 = np.array([0.0, 0.0, 1.0]) if hz < 1e-9 else np.array(
                [b3[0] * math.sin(tilt_max_rad) / hz, b3[1] * math.sin(tilt_max_rad) / hz, cos_max])
        return attitude_from_b3_yaw(b3, yaw)

    q0, qp, qm = qd_at(0.0), qd_at(h), qd_at(-h)
    q_dot = (qp - qm) / (2.0 * h)
    q_ddot = (qp - 2.0 * q0 + qm) / (h * h)
    qc = q_conj(q0)
    return 2.0 * q_mul(qc, q_dot)[1:], 2.0 * q_mul(qc, q_ddot)[1:]


class Cascade:
    """ABC + AFTSMC. ``update`` returns a ControlOutput; ``valid`` is False (and nothing
    should be sent) when the state or the reference is not finite."""

    name = "abc_aftsmc"

    def __init__(self, vehicle: VehicleParams, position: PositionGains, attitude: AttitudeGains,
                 gravity_m_s2: float = 9.8):
        """From the vehicle and the two loops' gains (``Cascade.from_config(cfg)`` takes them
        from a preset). Nothing else is read, then or later."""
        v, g, a = vehicle, float(gravity_m_s2), attitude
        self.vehicle, self.position_gains, self.attitude_gains, self.gravity_m_s2 = vehicle, position, attitude, g
        self.curve = ThrustCurve.for_vehicle(v, g)
        self.position = AdaptiveBackstepping(position, v.mass_kg, g, min(v.thrust_max_n, self.curve.thrust_max_n))
        self.attitude = AFTSMC(attitude, v.inertia_kg_m2)
        self.rate_filter = DesiredRateFilter(a.filter_wn_rad_s, a.filter_zeta)
        self.observer = AccelerationObserver(position.observer_bandwidth_rad_s, v.mass_kg, g)
        self.ref_limiter = AttitudeReferenceLimiter(a.filter_wn_rad_s, a.ref_rate_max_rad_s, a.ref_acc_max_rad_s2,
                                                    math.radians(a.ref_tilt_priority_deg))
        self._yaw_fixed_rad = None if position.yaw_deg is None else math.radians(position.yaw_deg)
        self._tilt_max_rad = position.tilt_max_rad
        self._rate_ff = a.rate_ff
        self._dob = position.disturbance_observer
        self._d_max = position.bias_max_m_s2
        self._curve_max, self._curve_k = self.curve.thrust_max_n, self.curve.factor
        # w^2 = A^-1 [F, tau] of the vehicle's rotors, rows as floats: is the wrench makeable?
        self._alloc_rows = tuple(tuple(float(x) for x in row) for row in np.linalg.inv(allocation_matrix(v)))
        self._w2_lo, self._w2_hi = v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2
        self._aw_pos, self._aw_att = position.anti_windup, a.anti_windup
        # D23: a wrench the rotors cannot make is sent as the one a priority mixer makes of it
        # (with the rates and attitude outputs only the thrust is sent: it is the thrust the
        # autopilot's own allocator would leave)
        self._desat = Mixer(v, "priority") if a.desaturation == "priority" else None
        self.reset()

    @classmethod
    def from_config(cls, cfg: Config) -> "Cascade":
        """The cascade of a preset: its vehicle, ``position`` and ``attitude`` sections, gravity."""
        return cls(cfg.vehicle, cfg.position, cfg.attitude, cfg.gravity_m_s2)

    def reset(self) -> None:
        self.position.reset()
        self.attitude.reset()
        self.rate_filter.reset()
        self.ref_limiter.reset()
        self.observer.reset()
        self.last: ControlOutput | None = None
        self._rotors_sat = self._pos_sat = False  # of the previous step (D14)

    def adopt_state(self, old: "Cascade") -> None:
        """Continue ``old``'s flight with this cascade's gains: its adaptive estimates (K_hat,
        n_hat, d_hat), D14's saturation flags, its desired-rate filter (if the filter's
        parameters are unchanged) and its last output."""
        self.position.n_hat = list(old.position.n_hat)
        self.position.d_hat = list(old.position.d_hat)
        self.attitude.K_hat = list(old.attitude.K_hat)
        self._rotors_sat, self._pos_sat = old._rotors_sat, old._pos_sat
        f_old, f_new = old.rate_filter, self.rate_filter
        if (f_old.wn, f_old.zeta) == (f_new.wn, f_new.zeta):
            f_new.q = None if f_old.q is None else list(f_old.q)
            f_new.q_dot = list(f_old.q_dot)
            f_new.u_prev = None if f_old.u_prev is None else list(f_old.u_prev)
        r_old, r_new = old.ref_limiter, self.ref_limiter
        if r_old.q is not None:  # the reference continues where it was (clipped to the new limits)
            r_new.start(r_old.q, r_old.w)
            r_new.qd_prev = r_old.qd_prev
        self.last = old.last

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput:
        """One step. ``hold``: the vehicle still sits on the ground (take-off before lift-off):
        the outputs are computed, but every adaptive estimate (n_hat, d_hat, K_hat) keeps its
        value and the desired-rate filter, the reference limiter and the disturbance observer
        restart, so nothing winds up against the ground."""
        if hold:
            kept = (list(self.position.n_hat), list(self.position.d_hat), list(self.attitude.K_hat))
            out = self._update(state, ref, dt_s)
            self.position.n_hat, self.position.d_hat, self.attitude.K_hat = kept
            self.rate_filter.reset()
            self.ref_limiter.reset()
            self.observer.reset()  # D21's estimate would take the ground's push for a disturbance
            self._rotors_sat = self._pos_sat = False
            return out
        return self._update(state, ref, dt_s)

    def _update(self, state: VehicleState, ref: Reference, dt_s: float) -> ControlOutput:
        # Inputs as Python floats once; a sum is finite only if every term is.
        p, v = state.pos_ned_m.tolist(), state.vel_ned_m_s.tolist()
        q, w = state.q_wxyz.tolist(), state.rate_frd_rad_s.tolist()
        pd, vd, ad = ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(), ref.acc_ned_m_s2.tolist()
        if not (math.isfinite(state.t_s + dt_s + sum(p) + sum(v) + sum(q) + sum(w) + sum(pd) + sum(vd) + sum(ad))
                and dt_s >= 0.0):
            return self._invalid()
        # The three stages on floats (their raw steps: no arrays, no NamedTuples in between);
        # the arrays of the output are built once at the end.
        position = self.position
        mode = self._rate_ff
        held = self._aw_pos and (self._pos_sat or self._rotors_sat)
        d_obs = d_law = None
        if mode == "model" or self._dob:  # D21, D22 (held with the adaptation, D14)
            d_obs = self.observer.advance(v, dt_s, held)
            if self._dob:  # D22: at most the bias's bound
                n = math.sqrt(d_obs[0] * d_obs[0] + d_obs[1] * d_obs[1] + d_obs[2] * d_obs[2])
                k = min(1.0, self._d_max / n) if n > 0.0 else 1.0
                d_law = (k * d_obs[0], k * d_obs[1], k * d_obs[2])
        (F, _b3, q_d, _U, f, e_p, e_v, tilt_c, thrust_c, n_hat_c,
         bias_c) = position.step_raw(p, v, q, pd, vd, ad, ref.yaw_rad, dt_s, held, d_law)
        if d_obs is not None:
            self.observer.command(q, F)
        if mode == "filter":
            w_d, w_d_dot = self.rate_filter.step_raw(list(q_d), dt_s)
        elif mode == "flat" or mode == "model":
            yaw = ref.yaw_rad if self._yaw_fixed_rad is None else self._yaw_fixed_rad
            rates = None
            if mode == "model":  # D21
                zero = (0.0, 0.0, 0.0)
                jd = ref.jerk_ned_m_s3.tolist() if ref.jerk_ned_m_s3 is not None else zero
                sd = ref.snap_ned_m_s4.tolist() if ref.snap_ned_m_s4 is not None else zero
                d = d_obs
                f_dot, _ = position.force_rates(v, q, w, vd, ad, jd, sd, e_v, F, 0.0, d)
                fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
                F_dot = (f[0] * f_dot[0] + f[1] * f_dot[1] + f[2] * f_dot[2]) / fn if fn > 1e-9 else 0.0
                rates = position.force_rates(v, q, w, vd, ad, jd, sd, e_v, F, F_dot, d)
            w_d, w_d_dot = flat_rates(position.mass_kg, f, ref, yaw, force_rates=rates,
                                      tilt_max_rad=self._tilt_max_rad)
            w_d, w_d_dot = w_d.tolist(), w_d_dot.tolist()
        elif mode == "limited":  # D16: the attitude loop tracks q_r, not q_d
            q_d, w_d, w_d_dot = self.ref_limiter.step(q_d, dt_s, q, w)
        else:
            w_d, w_d_dot = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        att = self.attitude
        tau, rate_cmd, e0, e, _we, s_, K_c, torque_c, finite = att.step_raw(
            q[0], q[1], q[2], q[3], q_d[0], q_d[1], q_d[2], q_d[3], w, w_d, w_d_dot, dt_s,
            self._aw_att and self._rotors_sat)
        if not (finite and math.isfinite(F)):
            return self._invalid()
        # the rotor speeds this wrench needs (D14 holds the adaptation on the next step if
        # one is out of range: growing a gain cannot help while the rotors are at a limit)
        t0, t1, t2 = tau
        lo, hi = self._w2_lo, self._w2_hi
        rotors_sat = False
        for a0, a1, a2, a3 in self._alloc_rows:
            w2 = a0 * F + a1 * t0 + a2 * t1 + a3 * t2
            if w2 < lo or w2 > hi:
                rotors_sat = True
                break
        self._rotors_sat, self._pos_sat = rotors_sat, tilt_c or thrust_c
        if rotors_sat and self._desat is not None:  # D23: the wrench a priority mixer makes of it
            wrench = self._desat.allocate(F, np.array(tau)).wrench.tolist()
            F, tau = wrench[0], (wrench[1], wrench[2], wrench[3])
            if d_obs is not None:  # the observer integrates the force that is applied
                self.observer.command(q, F)
        # thrust_norm: ThrustCurve.to_norm, inlined with its constants
        fn = min(max(F / self._curve_max, 0.0), 1.0)
        k = self._curve_k
        if k >= 1e-9:
            fn = min((-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * fn)) / (2.0 * k), 1.0)
        # one array for all the vectors of the output, handed out as views (read-only by contract)
        buf = np.array((*tau, *rate_cmd, *q_d, *e_p, *e_v, *e, *s_, *att.K_hat, *position.n_hat,
                        *position.d_hat, *w_d))
        out = ControlOutput(True, F, fn, buf[0:3], buf[3:6], buf[6:10], buf[10:13], buf[13:16],
                            buf[16:19], e0, buf[19:22], buf[22:25], buf[25:28], buf[28:31], buf[31:34],
                            Limits(tilt_c, thrust_c, n_hat_c, K_c, bias_c, torque_c, rotors_sat))
        self.last = out
        return out

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        """The AFTSMC alone, tracking ``q_d`` with the desired rate ``w_d`` and its derivative
        ``w_d_dot`` (body frame of q_d) at the thrust ``thrust_n``: the flips and the
        attitude-only scenarios (the position loop and its reference are not run)."""
        if not state.is_finite():
            z = np.zeros(3)
            return ControlOutput(False, 0.0, 0.0, z, z, np.asarray(q_d, dtype=float))
        a = self.attitude.update(state.q_wxyz, state.rate_frd_rad_s, q_d, w_d, w_d_dot, dt_s)
        return ControlOutput(
            valid=math.isfinite(float(a.torque_frd_nm.sum() + a.rate_cmd_frd_rad_s.sum())),
            thrust_n=thrust_n, thrust_norm=self.curve.to_norm(thrust_n),
            torque_frd_nm=a.torque_frd_nm, rate_cmd_frd_rad_s=a.rate_cmd_frd_rad_s,
            q_d_wxyz=np.asarray(q_d, dtype=float), e_att=a.e, e0=a.e0, s=a.s, K_hat=a.K_hat,
            w_d_frd_rad_s=np.asarray(w_d, dtype=float),
            limits=Limits(K_hat_clamped=a.K_hat_clamped, torque_clamped=a.torque_clamped))

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            from dataclasses import replace
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))
