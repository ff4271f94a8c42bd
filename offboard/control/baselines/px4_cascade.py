"""PX4-style cascade, a baseline of `offboard compare`, built from the pure pieces of
``offboard.control.px4_loops`` (structure and default gains from PX4-Autopilot v1.14, see that
module; position and velocity: src/modules/mc_pos_control/PositionControl/PositionControl.cpp
and MulticopterPositionControl.cpp; attitude: src/modules/mc_att_control/AttitudeControl/
AttitudeControl.cpp; rates: src/lib/rate_control/rate_control.cpp):

    position P -> velocity PID, D on the measured acceleration low-passed at MPC_VELD_LP,
      vertical anti-windup, horizontal tracking anti-windup (mc_pos_control PositionControl)
      -> thrust vector, tilt limit, vertical priority with MPC_THR_XY_MARG, q_sp (bodyzToAttitude)
    -> Brescianini attitude P with yaw weight (mc_att_control AttitudeControl) -> rate setpoint
    -> rate PID, D on the measured angular acceleration (mc_rate_control RateControl) -> torque

Same interface and outputs as ``offboard.control.cascade.Cascade``. All three loops run at the
controller's rate (PX4 runs position at 50 Hz, attitude at 250 Hz and rates at the gyro rate;
here one rate keeps the comparison about the laws). The hover thrust is the nominal m g
(PX4's MPC_THR_HOVER, assumed well estimated); the velocity integrator takes up any error.
The rate gains are PX4's, scaled to the vehicle's inertia (``px4.RatePID``); the torque is
clamped to the vehicle's authority (``px4.torque_max_nm``). The angular acceleration for
the D term is the finite difference of the measured rate through a first-order low-pass at
``DGYRO_CUTOFF_HZ`` (PX4's IMU_DGYRO_CUTOFF default, 30 Hz).

Gains: ``baselines.px4.*`` of the config, by PX4 parameter name (PX4's defaults).

Leaves out: PX4's trajectory generator and smoothing of setpoints (the reference goes in as
position, velocity and acceleration setpoints directly), the hover-thrust estimator (the hover
thrust is the nominal m g), the land detector, PX4's tilt direction from (-a_x, -a_y, g)
(here from g - a_z, exact), the constrainXY priority of the position part of the velocity
setpoint over its feed-forward (a plain norm limit here), the separate loop rates, the rate
controller's notch and low-pass filters on the gyro, and the control allocator (the torque is
clamped to the authority instead; the simulator's mixer does the rest).

Output ``rates`` is the attitude P's rate setpoint. In the attitude-reference mode (flip
scenario) the attitude P also gets the body-rate feed-forward of q_d, R_e^T w_d (PX4's
AttitudeControl takes only a yaw-rate feed-forward; the other controllers get w_d, so this
one does too).
"""

from __future__ import annotations

import math

import numpy as np

from offboard.core.allocation import ThrustCurve, allocation_matrix
from offboard.control import px4_loops as px4
from offboard.core.geometry import q_conj, q_mul, q_to_rot
from offboard.core.params import Config
from offboard.core.types import ControlOutput, Limits, Reference, VehicleState

DGYRO_CUTOFF_HZ = 30.0  # PX4 IMU_DGYRO_CUTOFF [Hz]


def gains_of_config(cfg: Config) -> tuple[px4.PositionGains, px4.AttitudeGains, px4.RateGains]:
    """The three loops' gains from ``baselines.px4`` (PX4 parameter names, PX4's defaults)."""
    b = cfg.baselines.px4
    pos = px4.PositionGains(pos_p=(b.mpc_xy_p, b.mpc_xy_p, b.mpc_z_p),
                            vel_p=(b.mpc_xy_vel_p_acc, b.mpc_xy_vel_p_acc, b.mpc_z_vel_p_acc),
                            vel_i=(b.mpc_xy_vel_i_acc, b.mpc_xy_vel_i_acc, b.mpc_z_vel_i_acc),
                            vel_d=(b.mpc_xy_vel_d_acc, b.mpc_xy_vel_d_acc, b.mpc_z_vel_d_acc),
                            tilt_max_rad=math.radians(b.mpc_tiltmax_air_deg),
                            thr_xy_margin_norm=b.mpc_thr_xy_marg, veld_lp_hz=b.mpc_veld_lp_hz)
    att = px4.AttitudeGains(p_rad_s=tuple(b.mc_att_p), yaw_weight=b.mc_yaw_weight)
    rate = px4.RateGains(p=tuple(b.mc_rate_p), i=tuple(b.mc_rate_i), d=tuple(b.mc_rate_d))
    return pos, att, rate


class PX4Cascade:
    """Position P / velocity PID / attitude P / rate PID (module docstring)."""

    name = "px4_cascade"

    def __init__(self, cfg: Config, position_gains: px4.PositionGains | None = None,
                 attitude_gains: px4.AttitudeGains | None = None, rate_gains: px4.RateGains | None = None):
        v = cfg.vehicle
        g = cfg.gravity_m_s2
        self.cfg = cfg
        self.curve = ThrustCurve.for_vehicle(v, g)
        t_max = cfg.position.thrust_max_n or min(v.thrust_max_n, self.curve.thrust_max_n)
        self.mass_kg = v.mass_kg
        pg, ag, rg = gains_of_config(cfg)
        self.position = px4.PositionVelocityPID(v.mass_kg * g, t_max, g, position_gains or pg)
        self.attitude = px4.AttitudeP(attitude_gains or ag)
        self.torque_max = px4.torque_max_nm(allocation_matrix(v), v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s)
        self.rate = px4.RatePID(v.inertia_kg_m2, tuple(self.torque_max), rate_gains or rg)
        self.yaw_override = None if cfg.position.yaw_deg is None else math.radians(cfg.position.yaw_deg)
        self.reset()

    def reset(self) -> None:
        self.position.reset()
        self.attitude.reset()
        self.rate.reset()
        self._w_prev: np.ndarray | None = None
        self._ang_acc = np.zeros(3)
        self.last: ControlOutput | None = None

    def _angular_acceleration(self, w: np.ndarray, dt_s: float) -> np.ndarray:
        if self._w_prev is not None and dt_s > 0.0:
            a = 1.0 - math.exp(-2.0 * math.pi * DGYRO_CUTOFF_HZ * dt_s)
            self._ang_acc = self._ang_acc + a * ((w - self._w_prev) / dt_s - self._ang_acc)
        self._w_prev = w.copy()
        return self._ang_acc

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput:
        """One step. ``hold`` (on the ground before lift-off): every integrator and filter
        restarts, so the loops start at lift-off as if switched on there."""
        if hold:
            self.reset()
        if not (state.is_finite() and math.isfinite(dt_s) and dt_s >= 0.0 and math.isfinite(
                float(ref.pos_ned_m.sum() + ref.vel_ned_m_s.sum() + ref.acc_ned_m_s2.sum()))):
            return self._invalid()
        yaw = ref.yaw_rad if self.yaw_override is None else self.yaw_override
        pos = self.position.update(state.pos_ned_m, state.vel_ned_m_s, ref.pos_ned_m, ref.vel_ned_m_s, yaw, dt_s,
                                   ref.acc_ned_m_s2)
        if not pos.valid:
            return self._invalid()
        rate_sp = self.attitude.update(state.q_wxyz, pos.q_sp_wxyz, ref.yaw_rate_rad_s)
        out = self._rates(state, rate_sp, pos.q_sp_wxyz, pos.thrust_n, dt_s,
                          state.pos_ned_m - ref.pos_ned_m, state.vel_ned_m_s - ref.vel_ned_m_s,
                          Limits(tilt_clamped=pos.tilt_limited, thrust_clamped=pos.thrust_saturated), np.zeros(3))
        if out.valid:
            self.last = out
            return out
        return self._invalid()

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        """Attitude and rate loops alone (``sim.attitude_reference``), with the w_d feed-forward."""
        if not state.is_finite():
            return self._invalid()
        qd = np.asarray(q_d, dtype=float)
        q_e = q_mul(q_conj(qd), state.q_wxyz)
        rate_sp = self.attitude.update(state.q_wxyz, qd, 0.0)
        if rate_sp is not None:
            rate_sp = rate_sp + q_to_rot(q_e).T @ np.asarray(w_d, dtype=float)  # R_e^T w_d
        out = self._rates(state, rate_sp, qd, thrust_n, dt_s, np.zeros(3), np.zeros(3), Limits(),
                          np.asarray(w_d, dtype=float))
        return out if out.valid else self._invalid()

    def _rates(self, state, rate_sp, q_sp, thrust_n, dt_s, e_pos, e_vel, limits, w_d) -> ControlOutput:
        if rate_sp is None:
            return ControlOutput(False, 0.0, 0.0, np.zeros(3), np.zeros(3), np.asarray(q_sp, dtype=float))
        w = state.rate_frd_rad_s
        ro = self.rate.update(w, rate_sp, self._angular_acceleration(w, dt_s), dt_s)
        q, qd = state.q_wxyz, q_sp
        q_e = q_mul(q_conj(qd), q)
        if q_e[0] < 0.0:
            q_e = -q_e
        valid = ro.valid and math.isfinite(thrust_n + float(ro.torque_frd_nm.sum()))
        return ControlOutput(valid, float(thrust_n), self.curve.to_norm(thrust_n) if valid else 0.0,
                             ro.torque_frd_nm, np.asarray(rate_sp, dtype=float), np.asarray(q_sp, dtype=float),
                             e_pos_ned_m=np.asarray(e_pos, dtype=float), e_vel_ned_m_s=np.asarray(e_vel, dtype=float),
                             e_att=q_e[1:].copy(), e0=float(q_e[0]), w_d_frd_rad_s=w_d,
                             limits=Limits(limits.tilt_clamped, limits.thrust_clamped,
                                           torque_clamped=bool(ro.saturated.any())))

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            from dataclasses import replace
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))
