"""sim_bridge.autopilot (pure): offboard acceptance, rejection counters, failsafe timings,
ArduPilot thrust semantics. Time is passed in; the plant is stepped by SimVehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import load_config
from sim_bridge import autopilot as apm
from sim_bridge.vehicle import SimVehicle

from conftest import REPO

LEVEL = [1.0, 0.0, 0.0, 0.0]


def _vehicle(flavour="px4", *sets):
    cfg = load_config(REPO / "config" / "default.yaml",
                      ["sim.initial.rpy_deg=[0,0,0]", "sim.param_variation.enabled=false", *sets])
    return SimVehicle(cfg, flavour)


def _run(v, until_s, feed=None, every=20):
    while v.t < until_s - 1e-9:
        if feed is not None and v.k % every == 0:
            feed(v)
        v.step()


def test_offboard_needs_a_fresh_setpoint():
    v = _vehicle()
    ap, st = v.ap, v.state_in()
    assert ap.cmd_set_mode(0.0, "OFFBOARD", st)[0] == apm.TEMPORARILY_REJECTED
    assert ap.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0, 0, 0), 0.5)
    # fresher than COM_OF_LOSS_T = 1.0 s: accepted (no warm-up demanded, MAVSDK sends the mode 2 ms later)
    assert ap.cmd_set_mode(0.002, "OFFBOARD", st)[0] == apm.ACCEPTED
    ap.cmd_set_mode(0.01, "HOLD", st)
    assert ap.cmd_set_mode(1.01, "OFFBOARD", st)[0] == apm.TEMPORARILY_REJECTED  # 1.01 s old
    assert ap.cmd_set_mode(0.0, "MISSION", st)[0] == apm.DENIED  # not a mode the bundled vehicle has


def test_rejections_are_counted_and_never_become_the_setpoint():
    v = _vehicle()
    ap = v.ap
    assert ap.on_attitude_target(0.0, 1, 1, 7, LEVEL, (0, 0, 0), 0.4)
    good = ap.attitude_sp
    cases = [
        ((3, 1, 7, LEVEL, (0, 0, 0), 0.5), "wrong_target"),
        ((1, 9, 7, LEVEL, (0, 0, 0), 0.5), "wrong_target"),
        ((1, 1, 7, [1, 0, 0.05, 0], (0, 0, 0), 0.5), "non_unit_q"),  # |q| - 1 = 1.25e-3
        ((1, 1, 7, [math.nan, 0, 0, 0], (0, 0, 0), 0.5), "nonfinite"),
        ((1, 1, 128, LEVEL, (0, math.inf, 0), 0.5), "nonfinite"),
        ((1, 1, 128 | 7, LEVEL, (0, 0, 0), 0.5), "unsupported_mask"),
        ((1, 1, 128, LEVEL, (0, 0, 0), 1.5), "out_of_range"),
    ]
    for args, kind in cases:
        before = ap.counters[kind]
        assert not ap.on_attitude_target(0.1, *args)
        assert ap.counters[kind] == before + 1
        assert ap.attitude_sp is good and ap.last_sp_t == 0.0
    # unused fields may be anything: NaN rates with mask 7, NaN q with mask 128 are fine
    assert ap.on_attitude_target(0.2, 0, 0, 7, LEVEL, (math.nan,) * 3, 0.5)
    assert ap.on_attitude_target(0.3, 1, 1, 128, [math.nan] * 4, (0, 0, 0.1), 0.5)
    # |q| within 1e-3 is accepted (and normalised); ignore-throttle keeps the previous thrust
    assert ap.on_attitude_target(0.4, 1, 1, 7 | 64, [1.0009, 0, 0, 0], (0, 0, 0), math.nan)
    assert np.linalg.norm(ap.attitude_sp.q_wxyz) == pytest.approx(1.0) and ap.attitude_sp.thrust_norm is None
    assert not ap.on_actuator_target(0.5, 1, 1, 2, [0] * 8) and ap.counters["bad_group"] == 1
    assert not ap.on_actuator_target(0.5, 1, 1, 0, [1.2, 0, 0, 0.5]) and ap.counters["out_of_range"] == 2
    assert ap.accepted == 4


def test_ardupilot_partial_rates_rejected_px4_accepts():
    apx = _vehicle("px4").ap
    v = _vehicle("ardupilot")
    ard = v.ap
    assert apx.on_attitude_target(0.0, 1, 1, 128 | 4, LEVEL, (0.1, 0.0, 0.0), 0.5)
    # ArduCopter boots in STABILIZE and takes SET_ATTITUDE_TARGET in GUIDED only
    assert not ard.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0.1, 0.0, 0.0), 0.5)
    assert ard.counters["not_guided"] == 1
    ard.cmd_set_mode(0.0, "GUIDED", v.state_in())
    assert not ard.on_attitude_target(0.0, 1, 1, 128 | 4, LEVEL, (0.1, 0.0, 0.0), 0.5)
    assert ard.counters["partial_rates"] == 1
    assert ard.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0.1, 0.0, 0.0), 0.5)


def test_px4_stream_loss_hold_then_land_then_disarm_timings():
    v = _vehicle("px4")
    ap = v.ap
    ap.params.set("SIM_FS_LAND_T", 2.0)
    ap.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0, 0, 0), 0.75)
    ap.cmd_set_mode(0.0, "OFFBOARD", v.state_in())
    assert ap.cmd_arm(0.0, True, False, v.state_in())[0] == apm.ACCEPTED
    last = {"t": 0.0}

    def feed(v):
        if v.t <= 1.5:
            ap.on_attitude_target(v.t, 1, 1, 128, LEVEL, (0, 0, 0), 0.75)
            last["t"] = v.t
    _run(v, 1.5 + 1.0 - 0.01, feed)
    assert ap.mode == "OFFBOARD" and v.truth().pos_ned_m[2] < -1.0  # climbed
    _run(v, 1.5 + 1.0 + 0.01)
    assert ap.mode == "HOLD"
    ev = [e for e in v.drain_events() if e.kind == "mode"]
    assert ev[-1].data["new"] == "HOLD"
    # the switch happens on the first control tick after COM_OF_LOSS_T (250 Hz ticks)
    assert ev[-1].t_s - last["t"] == pytest.approx(1.0, abs=0.005)
    # disarming in the air needs the force
    assert ap.cmd_arm(v.t, False, False, v.state_in())[0] == apm.DENIED
    t_hold = ev[-1].t_s
    _run(v, t_hold + 2.0 + 0.01)
    assert ap.mode == "LAND"
    z_land = v.truth().pos_ned_m[2]
    _run(v, v.t + 60.0)
    assert not ap.armed and v.truth().on_ground  # landed, then COM_DISARM_LAND
    disarm = [e for e in v.drain_events() if e.kind == "disarm"][0]
    assert "auto-disarm" in disarm.text and z_land < -1.0


def test_ardupilot_guid_options_thrust_semantics():
    """Thrust 0.5 holds altitude in climb-rate mode (default); with GUID_OPTIONS bit 3 the
    same 0.5 is a thrust, below hover for this vehicle (hover = 0.632), so it descends."""
    results = {}
    for opts in (0, 8):
        v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]")
        ap = v.ap
        assert ap.param_set(0.0, "GUID_OPTIONS", opts)[0]
        ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
        ap.cmd_arm(0.0, True, False, v.state_in())
        _run(v, 3.0, lambda v: ap.on_attitude_target(v.t, 1, 1, 7, LEVEL, (0, 0, 0), 0.5))
        results[opts] = v.truth().vel_ned_m_s[2]
    assert abs(results[0]) < 0.1
    assert results[8] > 2.0  # falling


def test_ardupilot_guid_timeout_levels_and_holds_climb_rate():
    v = _vehicle("ardupilot")
    ap = v.ap
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    tilted = [math.cos(0.05), math.sin(0.05), 0, 0]
    _run(v, 2.0, lambda v: ap.on_attitude_target(v.t, 1, 1, 7, tilted, (0, 0, 0), 0.8))
    assert v.truth().vel_ned_m_s[2] == pytest.approx(-1.5, abs=0.2)  # (0.8 - 0.5) * 2 * 2.5 m/s
    _run(v, 2.0 + 3.0 + 0.02)  # GUID_TIMEOUT = 3 s
    assert ap.guided_timed_out and ap.mode == "GUIDED"
    _run(v, 9.0)
    tr = v.truth()
    assert abs(tr.vel_ned_m_s[2]) < 0.1 and abs(tr.q_wxyz[1]) < 0.01  # level, zero climb
    _run(v, 2.0 + 3.0 + 10.0 + 0.02)  # SIM_FS_LAND_T = 10 s
    assert ap.mode == "LAND"


def test_param_table_types_and_bounds():
    ap = _vehicle("ardupilot").ap
    assert not ap.params.set("GUID_OPTIONS", 8.5)[0]
    assert not ap.params.set("GUID_TIMEOUT", 50.0)[0]
    assert not ap.params.set("NOPE", 1.0)[0]
    spec = ap.params.specs["GUID_OPTIONS"]
    # PX4 sends INT32 bytewise in the float, ArduPilot casts
    assert apm.decode_param_value("px4", spec, apm.encode_param_value("px4", spec, 8)) == 8
    assert apm.encode_param_value("ardupilot", spec, 8) == 8.0
    px = _vehicle("px4").ap
    assert px.params["MPC_THR_HOVER"] == pytest.approx(math.sqrt(3.0 * 9.8 / 73.6), rel=1e-3)  # THR_MDL_FAC = 1
