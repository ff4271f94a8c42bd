"""A controller written outside the package: a PD position loop on the thrust vector and a
proportional attitude loop that asks for body rates (the textbook cascade of Mellinger &
Kumar 2011, without the integral). It flies the bundled vehicle and the real firmware with

    offboard demo --controller docs/examples/pd_controller.py:PDController
    offboard fly --url udpin://127.0.0.1:14540 --controller docs/examples/pd_controller.py:PDController

It implements offboard.control.base.Controller: ``name``, ``reset()``, ``update(state, ref,
dt_s, *, hold=False)`` and ``update_attitude(...)``, each returning an offboard.ControlOutput.
Frames: NED world, FRD body, quaternions w, x, y, z (docs/architecture.md).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from offboard import ControlOutput, ThrustCurve


class PDController:
    name = "pd_example"

    def __init__(self, mass_kg: float, inertia_kg_m2, gravity_m_s2: float, curve: ThrustCurve,
                 kp_s2: float = 4.0, kd_s: float = 3.0, k_att_s: float = 6.0, k_rate_s: float = 20.0):
        self.mass_kg, self.g = mass_kg, gravity_m_s2
        self.inertia = np.asarray(inertia_kg_m2, dtype=float)
        self.curve = curve
        self.kp, self.kd, self.k_att, self.k_rate = kp_s2, kd_s, k_att_s, k_rate_s

    @classmethod
    def from_config(cls, cfg) -> "PDController":
        """What --controller calls: the vehicle of the preset (offboard.Config)."""
        v = cfg.vehicle
        return cls(v.mass_kg, v.inertia_kg_m2, cfg.gravity_m_s2, ThrustCurve.for_vehicle(v, cfg.gravity_m_s2))

    def reset(self) -> None:
        pass  # no state: nothing to forget (nothing winds up on the ground either)

    def update(self, state, ref, dt_s: float, *, hold: bool = False) -> ControlOutput:
        e_p = state.pos_ned_m - ref.pos_ned_m
        e_v = state.vel_ned_m_s - ref.vel_ned_m_s
        acc = ref.acc_ned_m_s2 - self.kp * e_p - self.kd * e_v
        force = self.mass_kg * (acc - np.array([0.0, 0.0, self.g]))  # NED: the thrust points up, -z
        b3 = -force / np.linalg.norm(force)  # body z (down) of the desired attitude is -force
        yaw = ref.yaw_rad
        b1c = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        b2 = np.cross(b3, b1c)
        b2 /= np.linalg.norm(b2)
        q_xyzw = Rotation.from_matrix(np.column_stack([np.cross(b2, b3), b2, b3])).as_quat()
        q_d = np.roll(q_xyzw, 1)
        body_z = Rotation.from_quat(np.roll(state.q_wxyz, -1)).apply([0.0, 0.0, 1.0])  # scipy: x, y, z, w
        thrust_n = float(-force @ body_z)  # the part of the force the current tilt can make
        out = self.update_attitude(state, q_d, np.zeros(3), np.zeros(3), max(thrust_n, 0.0), dt_s)
        out.e_pos_ned_m, out.e_vel_ned_m_s = e_p, e_v
        return out

    def update_attitude(self, state, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        r = Rotation.from_quat(np.roll(state.q_wxyz, -1))
        r_e = r.inv() * Rotation.from_quat(np.roll(np.asarray(q_d, dtype=float), -1))  # body -> desired
        e = r_e.as_quat()  # x, y, z, w
        sign = 1.0 if e[3] >= 0.0 else -1.0  # the shorter way round
        rate_cmd = 2.0 * self.k_att * sign * e[:3] + np.asarray(w_d, dtype=float)
        torque = self.inertia * self.k_rate * (rate_cmd - state.rate_frd_rad_s)
        return ControlOutput(valid=bool(np.isfinite(torque).all() and np.isfinite(thrust_n)),
                             thrust_n=thrust_n, thrust_norm=self.curve.to_norm(thrust_n),
                             torque_frd_nm=torque, rate_cmd_frd_rad_s=rate_cmd,
                             q_d_wxyz=np.asarray(q_d, dtype=float), e_att=sign * e[:3], e0=abs(e[3]),
                             w_d_frd_rad_s=np.asarray(w_d, dtype=float))
