"""D16 in closed loop: on the half-authority vehicle (about 10.4 N m of roll/pitch torque at
hover, config/vehicles/half_authority_3kg.yaml) a start 60 degrees rolled and 30 degrees
pitched releases the tilt clamp of the position loop while the vehicle is still far off.
With the limited reference the commanded roll/pitch torque stays within 1.5 times that
authority and the vehicle recovers; with the filtered q_d of D12 it asks for hundreds of
N m and tumbles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import load_config
from sim_bridge.physics.closed_loop import run_closed_loop

HOVER_AUTHORITY_NM = 4 * (3.0 * 9.8 / 4) * 0.5 / math.sqrt(2.0)  # 10.4 N m
START = ["vehicle=half_authority_3kg", "trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -20]",
         "sim.initial.pos_ned_m=[0, 0, -20]", "sim.initial.rpy_deg=[60, 30, 0]"]
# D16 was measured with the gains the vehicle rule gave before D19-D22 (docs/control.md, D16):
# on half_authority_3kg mu1 2.29, phi 0.1, m 0.613 / 0.766, n_hat0 1.5 / 2, stiffness 1, bias 1 / 1.5,
# and before D23 (the torque recorded is the one the law asks for)
D16_GAINS = ["attitude.mu1=2.29", "attitude.phi=0.1", "attitude.dead_zone=0.02", "position.m=[0.613, 0.613, 0.766]",
             "position.n_hat0=[1.5, 1.5, 2.0]", "position.stiffness=[1, 1, 1]", "position.bias_gamma=[1, 1, 1.5]",
             "position.disturbance_observer=false", "attitude.desaturation=none"]
LIMITED = D16_GAINS + ["attitude.rate_ff=limited", "position.thrust_projection_clamped=true", "attitude.ref_rate_max_rad_s=[3, 3, 0.6]",
           "attitude.ref_acc_max_rad_s2=[5.5, 5.5, 0.35]", "position.approach_speed_m_s=null"]  # D16 alone


def _run(extra):
    r = run_closed_loop(load_config("config/default.yaml", START + extra), duration_s=12.0)
    a = r.record.array
    t, q = a("t"), a("q")
    ang = 2.0 * np.arccos(np.clip(np.abs(q[:, 0]), 0.0, 1.0))  # from level, heading 0 (the hover's q_d)
    return t, ang, np.abs(a("torque")[:, :2]).max(), np.linalg.norm(a("e_pos"), axis=1)


@pytest.mark.slow
def test_limited_reference_keeps_the_torque_within_the_vehicle_authority():
    t, ang, tq_max, e_pos = _run(LIMITED)
    assert tq_max < 1.5 * HOVER_AUTHORITY_NM
    # and it recovers: level within 0.01 rad by 8 s, never again above 2 degrees, on station
    k = np.nonzero(ang < 0.01)[0][0]
    assert t[k] < 8.0 and np.degrees(ang[k:].max()) < 2.0
    assert e_pos[-1] < 0.05


@pytest.mark.slow
def test_filtered_q_d_asks_for_many_times_the_authority():
    t, ang, tq_max, _ = _run(D16_GAINS + ["attitude.rate_ff=filter", "position.approach_speed_m_s=null"])  # D18 off
    assert tq_max > 10.0 * HOVER_AUTHORITY_NM
    assert np.degrees(ang[t > 6.0].max()) > 20.0  # and still far from level after 6 s


def _recovery(extra, duration_s=15.0):
    """The issue's figures against the controller's own q_d: when the attitude error first
    comes below 0.01 rad, and its largest value after that [deg]."""
    r = run_closed_loop(load_config("config/default.yaml", extra), duration_s=duration_s)
    a = r.record.array
    t, q, qd = a("t"), a("q"), a("q_d")
    err = 2.0 * np.arccos(np.clip(np.abs(np.sum(q * qd, axis=1)) / np.linalg.norm(qd, axis=1), 0.0, 1.0))
    k = np.nonzero(err < 0.01)[0][0]
    return float(t[k]), float(np.degrees(err[k:].max())), float(np.linalg.norm(a("e_pos")[-1]))


@pytest.mark.slow
@pytest.mark.parametrize("mixer", ["priority", "clip"])
def test_D18_half_authority_recovers_from_60_30_without_a_second_flip(mixer):
    """Default preset, nothing else set: within 0.01 rad by 3 s, never again above 10 deg.
    (Without D18 the position loop's tilt reverses at the clamp: 8 degrees after converging;
    with the `clip` mixer it holds because D23 sends only a wrench the rotors can make.)"""
    t_ok, after_deg, e_end = _recovery(START + [f"sim.mixer={mixer}"])
    assert t_ok < 3.0 and after_deg < 10.0 and e_end < 0.1


@pytest.mark.slow
def test_D23_off_the_clip_mixer_costs_the_half_authority_recovery():
    """The same flight on the clipping mixer without D23: the clipped torque also costs thrust
    and yaw, and the attitude error comes back above 10 degrees after converging."""
    _, after_deg, _ = _recovery(START + ["sim.mixer=clip", "attitude.desaturation=none"])
    assert after_deg > 10.0


def _lowest_down_m(extra, duration_s=8.0):
    r = run_closed_loop(load_config("config/default.yaml", extra), duration_s=duration_s)
    return float(r.record.array("pos")[:, 2].max())


PAPER_60_30 = ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -20]", "sim.initial.pos_ned_m=[0, 0, -20]",
               "sim.initial.rpy_deg=[60, 30, 0]", "sim.mixer=clip"]


@pytest.mark.slow
def test_D23_paper_vehicle_on_the_clip_mixer_keeps_its_altitude_from_60_30():
    """paper_3kg from 60/30 on the clipping mixer: it fell to the ground from 20 m without
    D23 (the saturated roll torque also cut the thrust); with it, it loses under 3 m."""
    assert _lowest_down_m(PAPER_60_30) < -17.0
    assert _lowest_down_m(PAPER_60_30 + ["attitude.desaturation=none"]) > -1.0


ZOO_HARDEST = [(v, sc) for v in ("x500", "ardupilot_sitl_quad", "px4_sih_quad", "racer_250", "heavy_8kg",
                                 "half_authority_3kg", "paper_3kg") for sc in ("start_60_30", "attitude_178deg")]


@pytest.mark.slow
@pytest.mark.parametrize("vehicle,scenario", ZOO_HARDEST)
def test_every_zoo_vehicle_recovers_within_3_s(vehicle, scenario):
    """docs/vehicles.md's recoveries, default preset, nothing else set: the attitude error
    below 0.01 rad within 3 s and never again above 10 degrees. The one exception the docs
    name: paper_3kg from 60/30 needs 4.5 s for its heading (0.15 rad/s^2 of yaw authority;
    every other controller in the comparison takes 7.5 s or more there)."""
    if scenario == "start_60_30":
        extra = ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -20]", "sim.initial.pos_ned_m=[0, 0, -20]",
                 "sim.initial.rpy_deg=[60, 30, 0]"]
    else:
        extra = ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -50]", "sim.initial.pos_ned_m=[0, 0, -50]",
                 "sim.initial.rpy_deg=[178, 0, 0]"]
    t_ok, after_deg, _ = _recovery([f"vehicle={vehicle}"] + extra, duration_s=8.0)
    limit = 5.0 if (vehicle, scenario) == ("paper_3kg", "start_60_30") else 3.0
    assert t_ok < limit and after_deg < 10.0


@pytest.mark.slow
@pytest.mark.parametrize("mixer", ["priority", "clip"])
def test_D18_half_authority_rights_itself_from_178_deg_and_stays(mixer):
    t_ok, after_deg, e_end = _recovery(["vehicle=half_authority_3kg", "trajectory.type=hover",
                                        "trajectory.center_ned_m=[0, 0, -50]", "sim.initial.pos_ned_m=[0, 0, -50]",
                                        "sim.initial.rpy_deg=[178, 0, 0]", f"sim.mixer={mixer}"])
    assert t_ok < 3.0 and after_deg < 10.0 and e_end < 0.5


@pytest.mark.slow
def test_D18_off_the_half_authority_178_deg_recovery_flips_again():
    """The same flight with D18 off: the recovery converges, then the attitude error grows
    past 90 degrees (the tilt reversal at the clamp), the case D18 is for."""
    _, after_deg, _ = _recovery(["vehicle=half_authority_3kg", "trajectory.type=hover",
                                 "trajectory.center_ned_m=[0, 0, -50]", "sim.initial.pos_ned_m=[0, 0, -50]",
                                 "sim.initial.rpy_deg=[178, 0, 0]", "position.approach_speed_m_s=null"])
    assert after_deg > 90.0


def test_D23_steps_count_as_saturated_where_the_law_asked_beyond_the_rotors():
    """With D23 the wrench sent is one the rotors can make, so the vehicle's mixer has nothing
    to desaturate; the step still counts as saturated from the controller's own flag. On the
    priority mixer the flight is the same with and without D23, so is the fraction (about a
    third of the steps from 60/30), where the mixer's count alone would give nearly none."""
    start = PAPER_60_30[:-1]  # the vehicle's priority mixer
    fractions = [run_closed_loop(load_config("config/default.yaml", start + [f"attitude.desaturation={d}"]),
                                 duration_s=6.0).figures.saturated_fraction for d in ("priority", "none")]
    assert fractions[0] == pytest.approx(fractions[1], abs=0.02) and fractions[0] > 0.2
