"""The actuator limits every controller ``offboard compare`` and ``offboard tune`` fly meets
alike (the controllers themselves are built by name in ``offboard.controllers``).
"""

from __future__ import annotations

import numpy as np

from offboard.controllers import make_controller


class ActuatorLimit:
    """The same actuator limits for every controller: with ``sim.motors`` off the plant
    takes the wrench as commanded, so the torque is clamped per axis to the rotors'
    authority (``px4.torque_max_nm``, what the mixer could make about mid-range thrust) and
    the thrust to [0, the rotors' maximum]; with the motors on the mixer limits every
    controller alike and nothing is clamped here. The PX4 cascade clamps to the same
    authority itself (its normalized output); the others did not, so on a motors-off base
    the PX4 and geometric rows met limits the others did not."""

    def __init__(self, ctrl, cfg):
        from offboard.core.allocation import ThrustCurve, allocation_matrix
        from offboard.control.px4_loops import torque_max_nm

        v = cfg.vehicle
        self.inner = ctrl
        self.name = ctrl.name
        self.tau_max = torque_max_nm(allocation_matrix(v), v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s)
        self.thrust_max_n = min(v.thrust_max_n, ThrustCurve.for_vehicle(v, cfg.gravity_m_s2).thrust_max_n)

    def _limit(self, out):
        tq = np.clip(out.torque_frd_nm, -self.tau_max, self.tau_max)
        F = min(max(out.thrust_n, 0.0), self.thrust_max_n)
        if F == out.thrust_n and np.array_equal(tq, out.torque_frd_nm):
            return out
        from dataclasses import replace

        return replace(out, torque_frd_nm=tq, thrust_n=F,
                       limits=out.limits._replace(torque_clamped=True) if hasattr(out.limits, "_replace") else out.limits)

    def update(self, state, ref, dt_s):
        return self._limit(self.inner.update(state, ref, dt_s))

    def update_attitude(self, state, q_d, w_d, w_d_dot, thrust_n, dt_s):
        return self._limit(self.inner.update_attitude(state, q_d, w_d, w_d_dot, thrust_n, dt_s))

    def reset(self):
        self.inner.reset()


def limited_controller(name: str, cfg):
    """``make_controller`` behind the actuator limits every row of compare flies with
    (``ActuatorLimit``: only with ``sim.motors`` off; with the motors on, the mixer)."""
    ctrl = make_controller(name, cfg)
    return ctrl if cfg.sim.motors else ActuatorLimit(ctrl, cfg)
