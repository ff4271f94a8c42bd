"""The bundled vehicle's ArduPilot flavour against ArduCopter's own behaviour
(sim_bridge.autopilots.ardupilot cites the source of each rule): the rate-input wind-up on the ground,
SET_ATTITUDE_TARGET acceptance, arming in LAND, REQUEST_DATA_STREAM, SET_ACTUATOR_CONTROL_TARGET,
the angle boost and the 4.0.x firmware. The first half is pure (SimVehicle stepped in-process),
the second runs the vehicle over UDP on 127.0.0.1 with bounded waits."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from offboard.config import load_config
from offboard.core.geometry import q_from_euler_rpy, q_to_euler_rpy, yaw_of_q
from sim_bridge.autopilots import autopilot as apm
from sim_bridge.autopilots.ardupilot import (GROUND_IDLE, THROTTLE_UNLIMITED, Firmware, request_data_stream,
                                  throttle_boosted)
from sim_bridge.autopilots.autopilot import StateIn
from sim_bridge.autopilots.vehicle import SimVehicle

from conftest import REPO

LEVEL = [1.0, 0.0, 0.0, 0.0]
RATES_THRUST, ATTITUDE_THRUST, ATTITUDE_YAW_RATE = 128, 7, 3  # type_mask values


def _vehicle(flavour="ardupilot", *sets, firmware=None):
    cfg = load_config(REPO / "config" / "default.yaml",
                      ["sim.initial.rpy_deg=[0,0,0]", "sim.param_variation.enabled=false", *sets])
    return SimVehicle(cfg, flavour, firmware=firmware)


def _run(v, until_s, feed=None, every=20):
    """Step the physics to ``until_s``; ``feed(v)`` every ``every`` steps (50 Hz at 1 kHz)."""
    on_ground = True
    while v.t < until_s - 1e-9:
        if feed is not None and v.k % every == 0:
            feed(v)
        v.step()
        on_ground &= v.plant.on_ground
    return on_ground


def _guided_armed_on_ground(*sets):
    v = _vehicle("ardupilot", *sets)
    ap = v.ap
    assert ap.param_set(0.0, "GUID_OPTIONS", 8)[0]  # thrust is thrust
    assert ap.cmd_set_mode(0.0, "GUIDED", v.state_in())[0] == apm.ACCEPTED
    assert ap.cmd_arm(0.0, True, False, v.state_in())[0] == apm.ACCEPTED
    # make_safe_ground_handling: the motors spin up to ground idle (MOT_SPIN_ARM / MOT_SPIN_MIN)
    _run(v, 1.0)
    assert ap.spool == GROUND_IDLE and ap.land_complete
    return v


# --- 1. rate input integrates into the attitude target; land_complete ---------------------

def test_rates_on_the_ground_wind_up_the_attitude_target_and_flip_the_vehicle_at_liftoff():
    v = _guided_armed_on_ground()
    ap = v.ap
    weight = v.cfg.vehicle.mass_kg * v.cfg.gravity_m_s2
    assert ap.curve.to_newton(0.3) < weight < ap.curve.to_newton(0.9)
    t0 = v.t
    stream = lambda v: ap.on_attitude_target(v.t, 1, 1, RATES_THRUST, LEVEL, (0.5, 0.0, 0.0), 0.3)  # noqa: E731
    assert _run(v, t0 + 2.0, stream)  # the ground held it all along
    assert not ap.land_complete and ap.spool == THROTTLE_UNLIMITED
    # positive thrust: spool up from ground idle (1 - 0.10/0.15) * 0.5 s, then land_complete
    # is cleared and the 0.5 rad/s are integrated into the target for the rest of the 2 s
    t_spool = ap.params["MOT_SPOOL_TIME"] * (1.0 - ap.params["MOT_SPIN_ARM"] / ap.params["MOT_SPIN_MIN"])
    roll, pitch, _ = q_to_euler_rpy(ap.target_q)
    assert roll == pytest.approx(0.5 * (2.0 - t_spool), abs=0.01)  # a few 4 ms ticks of lag
    assert 0.85 < roll < 1.0 and abs(pitch) < 1e-9  # about 1 rad of desired roll
    # then zero rates and more than the weight: the wound-up target is released at lift-off
    lift = {"t": None, "roll": 0.0}

    def takeoff(v):
        ap.on_attitude_target(v.t, 1, 1, RATES_THRUST, LEVEL, (0.0, 0.0, 0.0), 0.9)
    while v.t < t0 + 4.0:
        if v.k % 20 == 0:
            takeoff(v)
        v.step()
        if lift["t"] is None and not v.plant.on_ground:
            lift["t"] = v.t
        if lift["t"] is not None and v.t <= lift["t"] + 1.0:
            lift["roll"] = max(lift["roll"], abs(q_to_euler_rpy(np.array(v.plant.x[6:10]))[0]))
    assert lift["t"] is not None
    assert math.degrees(lift["roll"]) > 45.0  # rolls past 45 deg within 1 s of lift-off


def test_px4_flavour_takes_rates_directly_and_does_not_wind_up_on_the_ground():
    v = _vehicle("px4")
    ap = v.ap
    feed = {"thr": 0.3, "rate": 0.5}
    stream = lambda v: ap.on_attitude_target(v.t, 1, 1, RATES_THRUST, LEVEL, (feed["rate"], 0, 0), feed["thr"])  # noqa: E731
    stream(v)
    assert ap.cmd_set_mode(0.0, "OFFBOARD", v.state_in())[0] == apm.ACCEPTED
    assert ap.cmd_arm(0.0, True, False, v.state_in())[0] == apm.ACCEPTED
    assert _run(v, 2.0, stream)
    # PX4 resets the rate integrators on the ground every tick (one tick's worth remains)
    assert np.all(np.abs(ap.rate.integral) < 1e-3)
    feed.update(thr=0.9, rate=0.0)
    _run(v, 4.0, stream)
    assert not v.plant.on_ground
    assert abs(math.degrees(q_to_euler_rpy(np.array(v.plant.x[6:10]))[0])) < 5.0


def test_zero_rates_on_the_ground_wind_nothing_and_no_positive_thrust_keeps_it_landed():
    # zero rates, positive thrust below the weight: spooled up, not landed, but nothing to integrate
    v = _guided_armed_on_ground()
    ap = v.ap
    assert _run(v, 3.0, lambda v: ap.on_attitude_target(v.t, 1, 1, RATES_THRUST, LEVEL, (0, 0, 0), 0.3))
    assert not ap.land_complete
    assert np.allclose(q_to_euler_rpy(ap.target_q)[:2], 0.0, atol=1e-12)
    assert np.allclose(ap.rate.integral, 0.0, atol=1e-9)
    # rates without positive thrust: land_complete holds, make_safe_ground_handling every tick
    v = _guided_armed_on_ground()
    ap = v.ap
    assert _run(v, 3.0, lambda v: ap.on_attitude_target(v.t, 1, 1, RATES_THRUST, LEVEL, (0.5, 0.3, 0), 0.0))
    assert ap.land_complete and ap.spool == GROUND_IDLE and not ap.auto_armed
    assert np.allclose(q_to_euler_rpy(ap.target_q)[:2], 0.0, atol=1e-12)
    assert np.allclose(ap.rate.integral, 0.0)


# --- 2. SET_ATTITUDE_TARGET acceptance ----------------------------------------------------

def test_set_attitude_target_acceptance_follows_handle_message_set_attitude_target():
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]")
    ap = v.ap
    assert ap.mode == "STABILIZE"
    assert not ap.on_attitude_target(0.0, 1, 1, ATTITUDE_THRUST, LEVEL, (0, 0, 0), 0.5)
    assert ap.counters["not_guided"] == 1 and ap.accepted == 0  # ignored outside GUIDED
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    # attitude with only the yaw rate (mask 3): rates partly used -> re-init, every time
    for i in range(10):
        assert not ap.on_attitude_target(0.01 * i, 1, 1, ATTITUDE_YAW_RATE, LEVEL, (0, 0, 0.2), 0.5)
    assert ap.accepted == 0 and ap.counters["partial_rates"] == 10
    assert ap.guided_submode == "velaccel" and ap.attitude_sp is None
    # all three used (0) or all ignored (7, and 135 with the attitude ignored too): accepted
    for k, mask in enumerate((0, 7, 128, 135), start=1):
        assert ap.on_attitude_target(0.2, 1, 1, mask, LEVEL, (0, 0, 0), 0.5), mask
        assert ap.accepted == k and ap.guided_submode == "angle"
    assert ap.angle.q is None and np.array_equal(ap.angle.ang_vel_body, np.zeros(3))  # 135: hold, zero rates
    # throttle ignored: re-init (the attitude target dropped, position hold)
    assert not ap.on_attitude_target(0.3, 1, 1, 64 | 7, LEVEL, (0, 0, 0), 0.5)
    assert ap.counters["throttle_ignored"] == 1 and ap.guided_submode == "velaccel" and ap.attitude_sp is None
    # unit length is | |q|^2 - 1 | < 1e-3: |q| = 1.0008 fails here though |q| - 1 < 1e-3
    assert not ap.on_attitude_target(0.4, 1, 1, 7, [1.0008, 0, 0, 0], (0, 0, 0), 0.5)
    assert ap.counters["non_unit_q"] == 1 and ap.guided_submode == "velaccel"
    assert ap.on_attitude_target(0.4, 1, 1, 7, [1.0004, 0, 0, 0], (0, 0, 0), 0.5)
    px4 = _vehicle("px4").ap
    assert px4.on_attitude_target(0.0, 1, 1, 7, [1.0008, 0, 0, 0], (0, 0, 0), 0.5)  # PX4: | |q| - 1 | <= 1e-3
    # climb rate from the thrust field (GUID_OPTIONS bit 3 clear): WPNAV_SPEED_UP 250, _DN 150 cm/s
    ap.param_set(0.5, "GUID_OPTIONS", 0)
    for thrust, climb in ((0.5, 0.0), (0.8, 1.5), (0.2, -0.9), (1.5, 2.5), (-1.0, -1.5), (math.nan, 0.0)):
        assert ap.on_attitude_target(0.5, 1, 1, 7, LEVEL, (0, 0, 0), thrust)
        assert not ap.angle.use_thrust and ap.angle.climb_m_s == pytest.approx(climb), thrust
    ap.param_set(0.5, "GUID_OPTIONS", 8)
    for thrust, expect in ((0.4, 0.4), (-2.0, -1.0), (math.nan, 0.0)):
        assert ap.on_attitude_target(0.5, 1, 1, 7, LEVEL, (0, 0, 0), thrust)
        assert ap.angle.use_thrust and ap.angle.thrust == pytest.approx(expect), thrust


def test_a_rejected_target_in_flight_makes_guided_hold_position():
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]")
    ap = v.ap
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    tilted = q_from_euler_rpy(0.2, 0.0, 0.0)
    _run(v, 1.0, lambda v: ap.on_attitude_target(v.t, 1, 1, ATTITUDE_THRUST, tilted, (0, 0, 0), 0.5))
    assert q_to_euler_rpy(np.array(v.plant.x[6:10]))[0] == pytest.approx(0.2, abs=0.02)
    p0 = np.array(v.plant.x[0:3])
    _run(v, 5.0, lambda v: ap.on_attitude_target(v.t, 1, 1, ATTITUDE_YAW_RATE, tilted, (0, 0, 0.1), 0.5))
    assert ap.accepted == 50 and ap.counters["partial_rates"] == 200
    # velaccel control with zero targets: level and (nearly) still again, not drifting on at 0.2 rad
    assert abs(q_to_euler_rpy(np.array(v.plant.x[6:10]))[0]) < 0.02
    assert np.linalg.norm(v.plant.x[3:6]) < 0.2 and np.linalg.norm(np.array(v.plant.x[0:3]) - p0) < 3.0


def test_mask_0_body_rates_are_a_feed_forward_that_advances_the_attitude():
    """input_quaternion(q, w_body): the target is q, the feed-forward R(q) w_body, and the stored
    q advances by it each tick until the next message (the source passes it by reference)."""
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]")
    ap = v.ap
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    assert ap.on_attitude_target(v.t, 1, 1, 0, LEVEL, (0.0, 0.0, 0.3), 0.5)
    dt_ctl = v.dt * v.div
    ticks = 0
    while ticks < 50:
        if v.k % v.div == 0:
            ticks += 1
        v.step()
    assert yaw_of_q(ap.angle.q) == pytest.approx(0.3 * dt_ctl * 50, abs=1e-9)
    assert yaw_of_q(ap.target_q) == pytest.approx(0.3 * dt_ctl * 49, abs=1e-9)  # the target is q of the tick
    assert np.allclose(ap.target_rate, (0.0, 0.0, 0.3)) and ap.target_mask == 0
    # mask 7 (rates ignored): the attitude stays where it was sent
    assert ap.on_attitude_target(v.t, 1, 1, 7, LEVEL, (0.0, 0.0, 0.3), 0.5)
    _run(v, v.t + 0.2)
    assert yaw_of_q(ap.angle.q) == 0.0 and np.allclose(ap.target_rate, 0.0)


# --- 3. arming ----------------------------------------------------------------------------

def test_boots_in_stabilize_arms_in_stabilize_guided_loiter_and_not_in_land():
    v = _vehicle("ardupilot")
    ap = v.ap
    st = v.state_in()
    assert ap.mode == "STABILIZE" and ap.custom_mode == 0
    for mode in ("STABILIZE", "GUIDED", "LOITER"):
        assert ap.cmd_set_mode(0.0, mode, st)[0] == apm.ACCEPTED
        assert ap.cmd_arm(0.0, True, False, st) == (apm.ACCEPTED, "armed"), mode
        assert ap.cmd_arm(0.0, False, False, st)[0] == apm.ACCEPTED
    assert ap.cmd_set_mode(0.0, "LAND", st)[0] == apm.ACCEPTED
    ap.drain_events()
    assert ap.cmd_arm(0.0, True, False, st) == (apm.FAILED, "Arm: LAND mode not armable")
    texts = [e for e in ap.drain_events() if e.kind == "text"]
    assert [(e.text, e.data["severity"]) for e in texts] == [("Arm: LAND mode not armable", 2)]
    assert not ap.armed
    assert ap.cmd_arm(0.0, True, True, st)[0] == apm.ACCEPTED  # forced: the arm checks are skipped


def test_land_disarms_once_landed_and_stays_in_land():
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-1.5]")
    ap = v.ap
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    ap.cmd_land(0.0, v.state_in())
    _run(v, 15.0)
    disarm = [e for e in v.drain_events() if e.kind == "disarm"]
    assert not ap.armed and ap.mode == "LAND" and len(disarm) == 1 and "LAND" in disarm[0].text
    assert ap.cmd_arm(v.t, True, False, v.state_in())[0] == apm.FAILED


# --- 5. SET_ACTUATOR_CONTROL_TARGET -------------------------------------------------------

def test_actuator_control_target_is_ignored_by_ardupilot_and_taken_by_px4():
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]")
    ap = v.ap
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    ap.cmd_arm(0.0, True, False, v.state_in())
    _run(v, 1.0, lambda v: ap.on_attitude_target(v.t, 1, 1, 7, LEVEL, (0, 0, 0), 0.5))
    n = ap.accepted
    _run(v, 2.0, lambda v: ap.on_actuator_target(v.t, 1, 1, 0, [0.5, 0.0, 0.0, 1.0] + [0.0] * 4))
    assert ap.counters["ignored_actuator"] == 50 and ap.accepted == n and ap.actuator_sp is None
    assert abs(q_to_euler_rpy(np.array(v.plant.x[6:10]))[0]) < 0.02  # no effect on the plant
    px4 = _vehicle("px4").ap
    assert px4.on_actuator_target(0.0, 1, 1, 0, [0.5, 0.0, 0.0, 1.0] + [0.0] * 4) and px4.actuator_sp is not None


# --- 6. angle boost -----------------------------------------------------------------------

@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 60.0])
def test_angle_boost_matches_throttle_over_cos_tilt(tilt_deg):
    c = math.cos(math.radians(tilt_deg))
    for q in (q_from_euler_rpy(math.radians(tilt_deg), 0.0, 0.7), q_from_euler_rpy(0.0, math.radians(tilt_deg), -1.2)):
        assert throttle_boosted(0.4, q, True) == pytest.approx(0.4 / c, rel=1e-12)
        assert throttle_boosted(0.4, q, False) == 0.4
    # through the vehicle: GUIDED thrust mode, attitude held at the tilt, motors as (F, tau)
    v = _vehicle("ardupilot", "sim.motors=false", "sim.initial.pos_ned_m=[0,0,-20]")
    ap = v.ap
    q = q_from_euler_rpy(math.radians(tilt_deg), 0.0, 0.0)
    st = StateIn(0.0, np.array([0.0, 0.0, -20.0]), np.zeros(3), q, np.zeros(3), False)
    ap.param_set(0.0, "GUID_OPTIONS", 8)
    ap.cmd_set_mode(0.0, "GUIDED", st)
    ap.cmd_arm(0.0, True, False, st)  # in the air: spooled up
    for boost, expect in ((1, 0.4 / c), (0, 0.4)):
        ap.param_set(0.0, "ATC_ANGLE_BOOST", boost)
        assert ap.on_attitude_target(0.0, 1, 1, 7, q, (0, 0, 0), 0.4)
        act = ap.update(st, 0.004)
        assert act.thrust_n == pytest.approx(ap.curve.to_newton(expect), rel=1e-9), boost
    assert ap.params.specs["ATC_ANGLE_BOOST"].default == 1


def test_angle_boost_inverted_factor_and_clamps():
    for tilt in (84.0, 88.0, 90.0, 120.0):
        c = math.cos(math.radians(tilt))
        expect = 0.4 * min(max(10.0 * c, 0.0), 1.0) / min(max(c, 0.1), 1.0)
        assert throttle_boosted(0.4, q_from_euler_rpy(math.radians(tilt), 0.0, 0.0), True) == pytest.approx(expect, abs=1e-12)
    assert throttle_boosted(0.4, q_from_euler_rpy(math.radians(88.0), 0, 0), True) == pytest.approx(
        0.4 * 10.0 * math.cos(math.radians(88.0)) * 10.0)


# --- 4. / 7. helpers that need no network ----------------------------------------------------

def test_request_data_stream_groups_and_intervals():
    assert request_data_stream(0, 4, 1) == {"SYS_STATUS": 0.25, "GLOBAL_POSITION_INT": 0.25,
                                            "LOCAL_POSITION_NED": 0.25, "ATTITUDE": 0.25}
    assert request_data_stream(6, 3, 1) == {"GLOBAL_POSITION_INT": 0.333, "LOCAL_POSITION_NED": 0.333}
    assert request_data_stream(10, 50, 0) == {"ATTITUDE": None}
    assert request_data_stream(6, 4, 2) is None and request_data_stream(5, 4, 1) is None
    assert all("ATTITUDE_QUATERNION" not in request_data_stream(s, 4, 1) for s in (0, 1, 2, 3, 4, 6, 10, 11, 12))


def test_firmware_4_0_7_has_no_guid_options_and_reads_a_climb_rate():
    assert Firmware.parse(None).sw_version == (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev
    fw = Firmware.parse("4.0.7")
    assert fw.legacy and fw.sw_version == (4 << 24) | (0 << 16) | (7 << 8) | 255
    assert 31 in fw.no_ap_message and 30 not in fw.no_ap_message
    for bad in ("3.6.12", "4.x", ""):
        with pytest.raises(ValueError):
            Firmware.parse(bad)
    with pytest.raises(ValueError):
        _vehicle("px4", firmware="4.0.7")
    v = _vehicle("ardupilot", "sim.initial.pos_ned_m=[0,0,-20]", firmware="4.0.7")
    ap = v.ap
    assert "GUID_OPTIONS" not in ap.params.specs and not ap.param_set(0.0, "GUID_OPTIONS", 8)[0]
    ap.cmd_set_mode(0.0, "GUIDED", v.state_in())
    assert ap.on_attitude_target(0.0, 1, 1, 7, LEVEL, (0, 0, 0), 0.8)
    assert not ap.angle.use_thrust and ap.angle.climb_m_s == pytest.approx(1.5)


# --- over UDP ---------------------------------------------------------------------------

def _ml():
    from pymavlink import mavutil
    return mavutil.mavlink


def _rates(c, names, window_s):
    """Message rates [Hz] on the vehicle's clock over ``window_s`` of wall time."""
    stamps = {n: [] for n in names}
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        m = c.recv(0.01)
        if m is not None and m.get_type() in stamps:
            stamps[m.get_type()].append(m.time_boot_ms / 1e3)
    return {n: ((len(s) - 1) / (s[-1] - s[0]) if len(s) > 2 else 0.0) for n, s in stamps.items()}


@pytest.mark.network
def test_request_data_stream_overrides_set_message_interval_of_its_group(sim_vehicle, mav_client):
    mav = _ml()
    v = sim_vehicle(autopilot="ardupilot", speed=2.0)
    c = mav_client(v.port)
    c.discover()
    names = ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "GLOBAL_POSITION_INT"]
    assert c.set_interval("LOCAL_POSITION_NED", 100.0) == mav.MAV_RESULT_ACCEPTED
    assert c.set_interval("ATTITUDE_QUATERNION", 100.0) == mav.MAV_RESULT_ACCEPTED
    c.wait("LOCAL_POSITION_NED", timeout=2.0)
    before = _rates(c, names[:2], 1.5)
    assert before["LOCAL_POSITION_NED"] == pytest.approx(100.0, rel=0.1)
    assert before["ATTITUDE_QUATERNION"] == pytest.approx(100.0, rel=0.1)
    # another ground station (MAVProxy does this every 15 s): all streams at 4 Hz
    c.mav.request_data_stream_send(c.target[0], c.target[1], mav.MAV_DATA_STREAM_ALL, 4, 1)
    c.wait("ATTITUDE", timeout=2.0)
    after = _rates(c, names, 3.0)
    print(f"before {before}, after REQUEST_DATA_STREAM(ALL, 4 Hz) {after}")
    for name in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"):
        assert after[name] == pytest.approx(4.0, rel=0.1), name
    assert after["ATTITUDE_QUATERNION"] == pytest.approx(100.0, rel=0.1)  # in no stream group
    # start_stop 0 stops a group: POSITION (6)
    c.mav.request_data_stream_send(c.target[0], c.target[1], mav.MAV_DATA_STREAM_POSITION, 0, 0)
    c.wait("ATTITUDE", timeout=2.0)
    stopped = _rates(c, names, 1.5)
    assert stopped["LOCAL_POSITION_NED"] == 0.0 and stopped["GLOBAL_POSITION_INT"] == 0.0
    assert stopped["ATTITUDE"] == pytest.approx(4.0, rel=0.2)


@pytest.mark.network
def test_px4_ignores_request_data_stream(sim_vehicle, mav_client):
    mav = _ml()
    v = sim_vehicle(speed=2.0)
    c = mav_client(v.port)
    c.discover()
    assert c.set_interval("LOCAL_POSITION_NED", 50.0) == mav.MAV_RESULT_ACCEPTED
    c.mav.request_data_stream_send(c.target[0], c.target[1], mav.MAV_DATA_STREAM_ALL, 4, 1)
    c.wait("LOCAL_POSITION_NED", timeout=2.0)
    assert _rates(c, ["LOCAL_POSITION_NED"], 1.5)["LOCAL_POSITION_NED"] == pytest.approx(50.0, rel=0.1)


@pytest.mark.network
def test_arming_in_land_is_failed_with_the_reason_as_statustext(sim_vehicle, mav_client):
    mav = _ml()
    v = sim_vehicle(autopilot="ardupilot", speed=2.0)
    c = mav_client(v.port)
    hb = c.discover()
    assert hb.custom_mode == 0  # STABILIZE
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, 9) == mav.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == 9, 3.0)
    order = []
    c.on_message = lambda m: order.append(m) if m.get_type() in ("COMMAND_ACK", "STATUSTEXT") else None
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    text = c.wait_text("not armable", 2.0)
    assert text == "Arm: LAND mode not armable"
    kinds = [(m.get_type(), getattr(m, "text", None)) for m in order]
    assert kinds.index(("STATUSTEXT", text)) == kinds.index(("COMMAND_ACK", None)) + 1  # right after the ACK
    assert [m.severity for m in order if m.get_type() == "STATUSTEXT"] == [mav.MAV_SEVERITY_CRITICAL]
    c.on_message = None
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED  # GUIDED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED


@pytest.mark.network
def test_actuator_control_target_gets_no_answer_and_is_counted(sim_vehicle, mav_client):
    mav = _ml()
    v = sim_vehicle(autopilot="ardupilot", speed=2.0)
    c = mav_client(v.port)
    c.discover()
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
    for _ in range(3):
        c.mav.set_actuator_control_target_send(0, 0, c.target[0], c.target[1], [0.2, 0, 0, 0.7, 0, 0, 0, 0])
    deadline = time.monotonic() + 3.0
    acks, ign = [], None
    while time.monotonic() < deadline and ign != 3:
        m = c.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "COMMAND_ACK":
            acks.append(m)
        if m.get_type() == "NAMED_VALUE_INT" and m.name == "IGN_ACT":
            ign = m.value
    assert ign == 3 and acks == []


@pytest.mark.network
def test_firmware_4_0_7_over_mavlink(sim_vehicle, mav_client):
    mav = _ml()
    v = sim_vehicle("--firmware", "4.0.7", autopilot="ardupilot", speed=2.0)
    assert v.ready["firmware"] == "4.0.7"
    c = mav_client(v.port)
    c.discover()

    def command(cmd, *params):  # 4.0.x: the ACK goes to 0/0, MavClient.command would not match it
        p = list(params) + [0.0] * (7 - len(params))
        c.mav.command_long_send(c.target[0], c.target[1], cmd, 0, *p)
        return c.wait("COMMAND_ACK", lambda m: m.command == cmd, 3.0)

    ack = command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert (ack.result, ack.target_system, ack.target_component) == (mav.MAV_RESULT_ACCEPTED, 0, 0)
    av = c.wait("AUTOPILOT_VERSION", timeout=2.0)
    assert av.flight_sw_version == (4 << 24) | (0 << 16) | (7 << 8) | 255
    # no GUID_OPTIONS: nothing comes back (GCS_Param.cpp sends nothing for an unknown name)
    c.mav.param_request_read_send(c.target[0], c.target[1], b"GUID_OPTIONS", -1)
    c.mav.param_request_read_send(c.target[0], c.target[1], b"GUID_TIMEOUT", -1)
    got = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        m = c.recv(0.05)
        if m is not None and m.get_type() == "PARAM_VALUE":
            got.append(m.param_id)
    assert got == ["GUID_TIMEOUT"]
    # ATTITUDE_QUATERNION has no ap_message in 4.0: FAILED; ATTITUDE is fine
    ack = command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20000)
    assert ack.result == mav.MAV_RESULT_FAILED
    assert c.wait_text("No ap_message for mavlink id (31)", 2.0)
    ack = command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 20000)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    c.wait("ATTITUDE", timeout=2.0)
    r = _rates(c, ["ATTITUDE", "ATTITUDE_QUATERNION"], 1.5)
    assert r["ATTITUDE"] == pytest.approx(50.0, rel=0.1) and r["ATTITUDE_QUATERNION"] == 0.0


def test_firmware_flag_is_validated():
    for args in (["--firmware", "4.0.7"], ["--autopilot", "ardupilot", "--firmware", "3.6"]):
        p = subprocess.run([sys.executable, "-m", "sim_bridge", *args], capture_output=True, text=True, timeout=30)
        assert p.returncode == 2 and "--firmware" in p.stderr, (args, p.stderr)
