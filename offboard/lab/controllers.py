"""The controllers ``offboard compare`` and ``offboard tune`` fly, each built by name from one
config (docs/comparison.md): the paper's cascade (as tuned, and as published), the Euler-angle
FTSMC, the PX4 cascade, the geometric SE(3) controller with and without its integral, INDI with
flatness feed-forward; and the actuator limits every one of them meets alike.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from offboard.config import load_config


CONTROLLERS = ("abc_aftsmc", "abc_aftsmc_paper", "euler_ftsmc", "px4_cascade", "geometric", "geometric_integral",
               "indi")
OURS = "abc_aftsmc"
OURS_PUBLISHED = "abc_aftsmc_paper"  # ours too: never the "best baseline"
# "ours as published": the cascade with the position and attitude sections of this preset
PAPER_PRESET = Path(__file__).resolve().parents[2] / "config" / "paper.yaml"


def paper_laws(cfg):
    """``cfg`` with its ``position`` and ``attitude`` sections (the laws and their gains)
    replaced by those of the paper preset (``config/paper.yaml``): the paper's Step 4
    position law, no bias, no thrust projection, its switch of Delta, Table 3's gains, no
    anti-windup; the vehicle, the rates and the plant stay the scenario's."""
    from dataclasses import replace

    path = PAPER_PRESET
    if not path.exists():  # installed package: the presets ship as offboard/presets
        path = Path(__file__).resolve().parents[1] / "presets" / "paper.yaml"
    paper = load_config(path)
    return replace(cfg, position=paper.position, attitude=paper.attitude)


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
        from offboard.control.px4 import torque_max_nm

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
        from sim_bridge.closed_loop import attitude_step

        return self._limit(attitude_step(self.inner, state, q_d, w_d, w_d_dot, thrust_n, dt_s))

    def reset(self):
        self.inner.reset()


def make_controller(name: str, cfg):
    """A controller of ``CONTROLLERS`` built from ``cfg`` (its gains: see docs/comparison.md)."""
    if name == "abc_aftsmc":
        from offboard.control.cascade import Cascade
        return Cascade(cfg)
    if name == "abc_aftsmc_paper":
        from offboard.control.cascade import Cascade
        c = Cascade(paper_laws(cfg))
        c.name = "abc_aftsmc_paper"
        return c
    if name == "euler_ftsmc":
        from offboard.control.euler_ftsmc import EulerFTSMC
        return EulerFTSMC(cfg)
    if name == "px4_cascade":
        from offboard.control.px4_cascade import PX4Cascade
        return PX4Cascade(cfg)
    if name == "geometric":
        from offboard.control.geometric import GeometricSE3
        return GeometricSE3(cfg)
    if name == "geometric_integral":
        from offboard.control.geometric import GeometricIntegral
        return GeometricIntegral(cfg)
    if name == "indi":
        from offboard.control.indi import IndiFlatness
        return IndiFlatness(cfg)
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")


def limited_controller(name: str, cfg):
    """``make_controller`` behind the actuator limits every row of compare flies with
    (``ActuatorLimit``: only with ``sim.motors`` off; with the motors on, the mixer)."""
    ctrl = make_controller(name, cfg)
    return ctrl if cfg.sim.motors else ActuatorLimit(ctrl, cfg)
