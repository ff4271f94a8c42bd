"""sim_bridge.autopilots.autopilot (pure): offboard acceptance, rejection counters, failsafe timings,
ArduPilot thrust semantics. Time is passed in; the plant is stepped by SimVehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import load_config
from sim_bridge.autopilots import autopilot as apm
from sim_bridge.autopilots.vehicle import SimVehicle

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


def test_offboard_needs_a_fresh_setpoint_in_the_air():
    """PX4 v1.17 selects OFFBOARD while disarmed without setpoints (arming is refused then);
    armed, the switch needs a setpoint fresher than COM_OF_LOSS_T."""
    v = _vehicle()
    ap, st = v.ap, v.state_in()
    assert ap.cmd_set_mode(0.0, "OFFBOARD", st)[0] == apm.ACCEPTED
    res, why = ap.cmd_arm(0.0, True, False, st)
    assert res == apm.TEMPORARILY_REJECTED and why == "Arming denied: Resolve system health failures first " \
                                                       "(No offboard signal)"
    ap.cmd_set_mode(0.0, "HOLD", st)
    assert ap.cmd_arm(0.0, True, False, st)[0] == apm.ACCEPTED
    assert ap.cmd_set_mode(0.0, "OFFBOARD", st)[0] == apm.TEMPORARILY_REJECTED
    assert ap.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0, 0, 0), 0.5)
    # fresher than COM_OF_LOSS_T = 1.0 s: accepted (no warm-up demanded, MAVSDK sends the mode 2 ms later)
    assert ap.cmd_set_mode(0.002, "OFFBOARD", st)[0] == apm.ACCEPTED
    ap.cmd_set_mode(0.01, "HOLD", st)
    assert ap.cmd_set_mode(1.01, "OFFBOARD", st)[0] == apm.TEMPORARILY_REJECTED  # 1.01 s old
    assert ap.cmd_set_mode(1.01, "POSCTL", st)[0] == apm.TEMPORARILY_REJECTED  # no manual control
    assert ap.cmd_set_mode(1.01, "MISSION", st)[0] == apm.TEMPORARILY_REJECTED  # no mission to fly
    assert ap.cmd_set_mode(1.01, "ACRO", st)[0] == apm.DENIED  # not a mode the bundled vehicle has
    assert ap.cmd_set_mode(1.1, "HOLD", st)[0] == apm.ACCEPTED and ap.cmd_arm(1.1, False, False, st)[0] == 0
    ap.cmd_set_mode(1.2, "LAND", st)
    assert ap.cmd_arm(1.2, True, False, st)[0] == apm.TEMPORARILY_REJECTED  # PX4 does not arm in LAND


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


def _offboard_flight(*sets, manual=False, lose_at=1.5):
    """The PX4 flavour armed in OFFBOARD on rate setpoints that climb, until ``lose_at``."""
    v = _vehicle("px4", *sets)
    ap = v.ap
    ap.on_attitude_target(0.0, 1, 1, 128, LEVEL, (0, 0, 0), 0.75)
    ap.cmd_set_mode(0.0, "OFFBOARD", v.state_in())
    assert ap.cmd_arm(0.0, True, False, v.state_in())[0] == apm.ACCEPTED
    last = {"t": 0.0}

    def feed(v):
        if v.t <= lose_at:
            ap.on_attitude_target(v.t, 1, 1, 128, LEVEL, (0, 0, 0), 0.75 if v.t < 1.2 else 0.63)
            last["t"] = v.t
        if manual:
            ap.on_manual_control(v.t, 1)
    return v, ap, last, feed


# COM_OBL_RC_ACT -> the mode after the offboard loss (no pilot; with a pilot's MANUAL_CONTROL)
OBL_EXPECTED = {0: ("RTL", "POSCTL"), 1: ("RTL", "ALTCTL"), 2: ("RTL", "STABILIZED"), 3: ("RTL", "RTL"),
                4: ("LAND", "LAND"), 5: ("HOLD", "HOLD"), 6: ("TERMINATION", "TERMINATION"),
                7: ("OFFBOARD", "OFFBOARD")}


@pytest.mark.parametrize("act", sorted(OBL_EXPECTED))
@pytest.mark.parametrize("manual", [False, True])
def test_px4_offboard_loss_follows_com_obl_rc_act_and_the_fallback_chain(act, manual):
    v, ap, last, feed = _offboard_flight(manual=manual)
    ap.params.set("COM_OBL_RC_ACT", act)
    _run(v, 1.5 + 1.0 - 0.01, feed)
    assert ap.mode == "OFFBOARD" and ap.armed and v.truth().pos_ned_m[2] < -1.0  # climbed
    _run(v, 1.5 + 1.0 + 0.01, feed)
    assert ap.mode == OBL_EXPECTED[act][manual], ap.mode
    fs = [e for e in v.drain_events() if e.kind == "failsafe"][-1]
    # the switch happens on the first control tick after COM_OF_LOSS_T (250 Hz ticks)
    assert fs.t_s - last["t"] == pytest.approx(1.0, abs=0.005)
    action = {"RTL": "RTL", "LAND": "Land", "HOLD": "Hold", "POSCTL": "Position mode", "ALTCTL": "Altitude mode",
              "STABILIZED": "Stabilized mode", "TERMINATION": "terminate", "OFFBOARD": "disarm"}
    assert fs.text == f"Failsafe activated: switching to {action[OBL_EXPECTED[act][manual]]}"
    assert ap.armed == (act not in (6, 7))  # terminate and disarm cut the motors in the air


def test_px4_manual_control_counts_only_as_com_rc_in_mode_says():
    for rc_in_mode, mode in ((1, "POSCTL"), (3, "POSCTL"), (0, "RTL"), (4, "RTL")):
        v, ap, last, feed = _offboard_flight("sim.duration_s=10", manual=True)
        ap.params.set("COM_RC_IN_MODE", rc_in_mode)
        _run(v, 2.51, feed)
        assert ap.mode == mode, (rc_in_mode, ap.mode)


def test_px4_rtl_returns_home_lands_disarms_and_shows_the_users_mode_again():
    v, ap, last, feed = _offboard_flight()
    tilt = [math.cos(0.1), 0, math.sin(0.1), 0]  # pitch forward: away from home
    _run(v, 3.0, lambda v: ap.on_attitude_target(v.t, 1, 1, 7, tilt if v.t > 1.0 else LEVEL, (0, 0, 0), 0.66))
    away = v.truth().pos_ned_m.copy()
    assert math.hypot(away[0], away[1]) > 1.0 and ap.mode == "OFFBOARD"
    _run(v, 4.01)
    assert ap.mode == "RTL"
    texts = [e.text for e in v.drain_events() if e.kind == "text"]
    assert texts[0].startswith("RTL: start return at ")
    _run(v, 40.0)
    tr = v.truth()
    assert not ap.armed and tr.on_ground and math.hypot(tr.pos_ned_m[0], tr.pos_ned_m[1]) < 0.5
    # disarming clears the failsafe: the user's mode again, as the real SITL shows it
    assert ap.mode == "OFFBOARD"
    ev = v.drain_events()
    assert "RTL: land at destination" in [e.text for e in ev if e.kind == "text"]
    assert any(e.kind == "disarm" and "auto-disarm" in e.text for e in ev)


def test_px4_fallback_is_cleared_by_setpoints_or_a_commanded_mode():
    v, ap, last, feed = _offboard_flight()
    _run(v, 2.6, feed)
    assert ap.mode == "RTL"
    ap.on_attitude_target(v.t, 1, 1, 128, LEVEL, (0, 0, 0), 0.63)
    _run(v, v.t + 0.01)
    assert ap.mode == "OFFBOARD"  # the offboard signal is back: PX4 clears the mode fallback
    _run(v, v.t + 1.1)
    assert ap.mode == "RTL"
    assert ap.cmd_set_mode(v.t, "LAND", v.state_in())[0] == apm.ACCEPTED  # a user takeover
    ap.on_attitude_target(v.t, 1, 1, 128, LEVEL, (0, 0, 0), 0.63)
    _run(v, v.t + 0.1)
    assert ap.mode == "LAND" and ap.fallback is None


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
    _run(v, 2.0 + 3.0 + 10.0 + 0.02)  # SIM_FS_LAND_T = 10 s (the ArduPilot flavour's)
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
