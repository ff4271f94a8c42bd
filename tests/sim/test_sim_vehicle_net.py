"""The bundled vehicle over real UDP on 127.0.0.1, started as a subprocess (docs/autopilots.md).

Times measured against the vehicle's own clock (``time_boot_ms``), so that the tests hold
at ``--speed K``; every wait is bounded by a deadline."""

from __future__ import annotations

import math
import time

import pytest

from pymavlink import mavutil
from conftest import REPO

ml = mavutil.mavlink
pytestmark = pytest.mark.network

PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_RTL = (4 << 16) | (5 << 24)
APM_GUIDED, APM_LAND = 4, 9


def _boot_s(c) -> float:
    m = c.latest.get("ATTITUDE")
    return m.time_boot_ms / 1000.0 if m is not None else float("nan")


def _alt_m(c) -> float:
    return -c.latest["LOCAL_POSITION_NED"].z


def _stream(c, mask, q, rates, thrust, period_s=0.02):
    """An ``idle`` callback for MavClient.wait that sends a setpoint every period (wall)."""
    state = {"next": 0.0}

    def idle():
        now = time.monotonic()
        if now >= state["next"]:
            c.mav.set_attitude_target_send(0, c.target[0], c.target[1], mask, q, *rates, thrust)
            state["next"] = now + period_s
    return idle


def _counters(c, names, timeout=5.0) -> dict:
    got: dict = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not all(n in got for n in names):
        m = c.recv(0.05)
        if m is not None and m.get_type() == "NAMED_VALUE_INT":
            got[m.name] = m.value
    return got


def test_px4_offboard_without_setpoints_is_selectable_disarmed_but_not_armable(sim_vehicle, mav_client):
    """As PX4 v1.17 (tests/conformance_px4.py): the mode is selected, arming in it is refused."""
    v = sim_vehicle(speed=2.0)
    c = mav_client(v.port)
    hb = c.discover()
    assert hb.autopilot == ml.MAV_AUTOPILOT_PX4 and hb.type == ml.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == PX4_HOLD and hb.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ml.MAV_RESULT_ACCEPTED
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.wait_text("Arming denied", 3.0).startswith("Arming denied: Resolve system health failures firs")
    assert c.command(31999) == ml.MAV_RESULT_UNSUPPORTED  # an unknown command is ACKed too


def test_px4_offboard_climb_then_rtl_on_stream_loss(sim_vehicle, mav_client):
    """PX4's offboard loss with its defaults (COM_OBL_RC_ACT 0, no manual control): RTL."""
    v = sim_vehicle(speed=2.0)
    c = mav_client(v.port)
    c.discover()
    assert c.set_interval("LOCAL_POSITION_NED", 50.0) == ml.MAV_RESULT_ACCEPTED
    stream = _stream(c, 128, [1, 0, 0, 0], (0.0, 0.0, 0.0), 0.8)  # rates + thrust
    c.wait("ATTITUDE", lambda m: True, 2.0, stream)
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:  # warm up the stream
        c.recv(0.01)
        stream()
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, idle=stream) == ml.MAV_RESULT_ACCEPTED
    assert c.command(ml.MAV_CMD_DO_SET_MODE, 1 | 128, 6, 0, idle=stream) == ml.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD and m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED,
           3.0, stream)
    alt0 = _alt_m(c)
    c.wait("LOCAL_POSITION_NED", lambda m: -m.z > alt0 + 1.0, 10.0, stream)  # climbs
    t_stop = _boot_s(c)  # the vehicle has seen setpoints at least until here
    hb = c.wait("HEARTBEAT", lambda m: m.custom_mode != PX4_OFFBOARD, 5.0)
    c.wait("ATTITUDE", timeout=1.0)
    t_hold = _boot_s(c)  # an upper bound of the vehicle time of the switch
    assert hb.custom_mode == PX4_RTL
    # COM_OF_LOSS_T = 1.0 s plus one heartbeat period at most (the switch itself sends one)
    print(f"stream stop -> RTL seen: {t_hold - t_stop:.3f} s (vehicle clock)")
    assert 0.9 <= t_hold - t_stop <= 1.0 + 1.0, (t_stop, t_hold)
    assert c.wait_text("Failsafe activated", 3.0) == "Failsafe activated: switching to RTL"
    v.stop()
    events = [r for r in v.jsonl() if r["type"] == "event" and r["kind"] == "mode"]
    loss = [e for e in events if "failsafe" in e["text"]]
    assert len(loss) == 1 and loss[0]["data"]["new"] == "RTL"
    # the .tlog has what was sent and what was received, and reads back with mavutil
    tl = mavutil.mavlink_connection(str(v.log_dir / "vehicle.tlog"))
    kinds = set()
    while (m := tl.recv_match()) is not None:
        kinds.add((m.get_type(), m.get_srcSystem()))
    tl.close()
    assert ("HEARTBEAT", 1) in kinds and ("SET_ATTITUDE_TARGET", 255) in kinds and ("COMMAND_LONG", 255) in kinds


def test_bad_setpoints_rejected_and_counted(sim_vehicle, mav_client):
    v = sim_vehicle(speed=2.0)
    c = mav_client(v.port)
    c.discover()
    sys_, comp = c.target
    c.mav.set_attitude_target_send(0, sys_, comp, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, math.nan)  # NaN thrust
    c.mav.set_attitude_target_send(0, sys_, comp, 7, [1, 0.1, 0, 0], 0.0, 0.0, 0.0, 0.5)  # |q| = 1.005
    c.mav.set_attitude_target_send(0, 7, comp, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)  # someone else's
    c.mav.set_attitude_target_send(0, sys_, comp, 128 | 7, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)  # nothing used
    c.mav.set_actuator_control_target_send(0, 1, sys_, comp, [0.0] * 8)  # group 1
    names = ["REJ_NAN", "REJ_QNORM", "REJ_TARGET", "REJ_MASK", "REJ_GROUP", "SP_OK"]
    deadline = time.monotonic() + 5.0
    got: dict = {}
    while time.monotonic() < deadline and not (got and all(got.get(n, 0) >= 1 for n in names[:-1])):
        got.update(_counters(c, names, 2.0))
    assert {n: got.get(n) for n in names} == {"REJ_NAN": 1, "REJ_QNORM": 1, "REJ_TARGET": 1, "REJ_MASK": 1,
                                              "REJ_GROUP": 1, "SP_OK": 0}
    # rejected setpoints are no proof of life: arming in OFFBOARD still refused
    assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ml.MAV_RESULT_ACCEPTED
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_TEMPORARILY_REJECTED
    v.stop()
    end = [r for r in v.jsonl() if r["type"] == "end"][0]
    assert end["counters"]["nonfinite"] == 1 and end["accepted"] == 0


def test_ardupilot_guided_climb_then_timeout_and_land(sim_vehicle, mav_client):
    v = sim_vehicle(autopilot="ardupilot", speed=2.0)
    c = mav_client(v.port)
    hb = c.discover()
    assert hb.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert c.set_interval("LOCAL_POSITION_NED", 20.0) == ml.MAV_RESULT_ACCEPTED  # ArduCopter streams nothing unasked
    for name, value in (("GUID_TIMEOUT", 1.0), ("SIM_FS_LAND_T", 1.0)):
        c.mav.param_set_send(c.target[0], c.target[1], name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)
        pv = c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n, 3.0)
        assert pv.param_value == pytest.approx(value)
    c.mav.param_request_read_send(c.target[0], c.target[1], b"GUID_OPTIONS", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_OPTIONS", 3.0).param_value == 0
    assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, APM_GUIDED) == ml.MAV_RESULT_ACCEPTED
    # ArduPilot takes all three body rates or none
    c.mav.set_attitude_target_send(0, c.target[0], c.target[1], 128 | 4, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)
    assert _counters(c, ["REJ_RATES"]).get("REJ_RATES") == 1
    stream = _stream(c, 7, [1, 0, 0, 0], (0.0, 0.0, 0.0), 0.8)  # attitude + thrust = climb 1.5 m/s
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, idle=stream) == ml.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == APM_GUIDED and m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, stream)
    c.wait("LOCAL_POSITION_NED", lambda m: -m.z > 1.0, 10.0, stream)
    vz = c.latest["LOCAL_POSITION_NED"].vz
    assert -vz == pytest.approx(0.8 * 2 * 2.5 - 2.5, abs=0.5)  # climb rate from thrust (WPNAV_SPEED_UP)
    c.wait_text("GUID_TIMEOUT", 4.0)
    c.wait("LOCAL_POSITION_NED", lambda m: abs(m.vz) < 0.2, 6.0)  # zero climb rate held
    c.wait("HEARTBEAT", lambda m: m.custom_mode == APM_LAND, 4.0)


# 2.5, not more: with rotors on, the vehicle takes about 40 % of a core at real time, so at 5x
# it needs two cores and measured 3.9x on the CI machine (the speed-up is then not the protocol's)
@pytest.mark.parametrize("speed", [1.0, 2.5])
def test_telemetry_rates_follow_set_message_interval(sim_vehicle, mav_client, speed):
    args = ("--set", "sim.initial.pos_ned_m=[0,0,0]")
    v = sim_vehicle(*args, speed=speed)
    c = mav_client(v.port)
    c.discover()
    wanted = {"LOCAL_POSITION_NED": 40.0, "ATTITUDE": 100.0, "ODOMETRY": 20.0}
    for name, hz in wanted.items():
        assert c.set_interval(name, hz) == ml.MAV_RESULT_ACCEPTED
    assert c.set_interval("HIGHRES_IMU", -1) == ml.MAV_RESULT_ACCEPTED
    c.wait("ATTITUDE", timeout=2.0)
    stamps: dict = {n: [] for n in [*wanted, "HIGHRES_IMU"]}
    wall: dict = {n: [] for n in wanted}
    window = 2.0
    end = time.monotonic() + window
    while time.monotonic() < end:
        m = c.recv(0.01)
        if m is None or m.get_type() not in stamps:
            continue
        ts = m.time_usec / 1e6 if hasattr(m, "time_usec") else m.time_boot_ms / 1e3
        stamps[m.get_type()].append(ts)
        if m.get_type() in wall:
            wall[m.get_type()].append(time.monotonic())
    assert stamps["HIGHRES_IMU"] == []
    for name, hz in wanted.items():
        ts = stamps[name]
        rate_vehicle = (len(ts) - 1) / (ts[-1] - ts[0])
        print(f"speed {speed} {name}: requested {hz} Hz, vehicle clock {rate_vehicle:.2f} Hz")
        assert rate_vehicle == pytest.approx(hz, rel=0.10), (name, rate_vehicle)
        if speed == 1.0:
            w = wall[name]
            rate_wall = (len(w) - 1) / (w[-1] - w[0])
            print(f"speed {speed} {name}: wall clock {rate_wall:.2f} Hz")
            assert rate_wall == pytest.approx(hz, rel=0.10), (name, rate_wall)
        else:  # the vehicle clock runs K times faster than the wall
            span = ts[-1] - ts[0]
            assert span == pytest.approx(speed * (wall[name][-1] - wall[name][0]), rel=0.15)


def test_actuator_control_target_matches_plant_stepped_directly(sim_vehicle, mav_client):
    """The same thrust/torque sequence through SET_ACTUATOR_CONTROL_TARGET and through
    ``Plant`` stepped in-process gives the same trajectory. The input times are the vehicle's
    (from its log: network timing decides on which control tick a value lands); the values
    are the test's own. Both sides run the same RK4 on the same floats, so the only
    difference allowed is rounding (tolerance 1e-9 m, 1e-9 in q)."""
    import numpy as np
    from offboard.core.allocation import ThrustCurve
    from offboard.config import load_config
    from sim_bridge.physics.dynamics import Plant, PlantParams

    sets = ["sim.motors=false", "sim.initial.pos_ned_m=[0,0,-200]", "sim.initial.rpy_deg=[0,0,0]"]
    args = [a for s in sets for a in ("--set", s)]
    v = sim_vehicle(*args, speed=2.0)
    c = mav_client(v.port)
    c.discover()
    seq = [(0.0, 0.0, 0.0, 0.62), (0.05, 0.0, 0.0, 0.62), (-0.05, 0.03, 0.2, 0.5), (0.0, 0.0, -0.3, 0.7)]
    state = {"i": 0, "next": 0.0}

    def send():
        now = time.monotonic()
        if now >= state["next"]:
            ctrl = list(seq[state["i"]]) + [0.0] * 4
            c.mav.set_actuator_control_target_send(0, 0, c.target[0], c.target[1], ctrl)
            state["next"] = now + 0.02

    c.wait("ATTITUDE", timeout=2.0, idle=send)
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, idle=send) == ml.MAV_RESULT_ACCEPTED
    assert c.command(ml.MAV_CMD_DO_SET_MODE, 1 | 128, 6, 0, idle=send) == ml.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD, 3.0, send)
    t0 = _boot_s(c)
    for i in range(1, len(seq)):
        c.wait("ATTITUDE", lambda m, i=i: m.time_boot_ms / 1e3 >= t0 + 0.5 * i, 5.0, send)
        state["i"], state["next"] = i, 0.0
    c.wait("ATTITUDE", lambda m: m.time_boot_ms / 1e3 >= t0 + 0.5 * len(seq), 5.0, send)
    v.stop()
    rows = v.jsonl()
    inputs = [r for r in rows if r["type"] == "event" and r["kind"] == "input"]
    wire = {tuple(float(np.float32(x)) for x in s): s for s in seq}  # MAVLink floats are float32
    assert {tuple(e["data"]["controls"]) for e in inputs} == set(wire)
    cfg = load_config(_repo_config(), ["sim.initial.rpy_deg=[0,0,0]", *sets])
    curve = ThrustCurve.for_vehicle(cfg.vehicle, cfg.gravity_m_s2)
    # authority, computed here from the rotor data: quad_x roll/pitch arm = L / sqrt(2)
    vh = cfg.vehicle
    span = vh.rotor_speed_max_rad_s**2 - vh.rotor_speed_min_rad_s**2
    tmax = np.array([0.5 * 4 * vh.rotor_thrust_coeff * vh.arm_length_m / math.sqrt(2) * span] * 2
                    + [0.5 * 4 * vh.rotor_drag_coeff * span])
    first = inputs[0]["data"]
    plant = Plant(PlantParams.build(cfg.vehicle, cfg.sim, cfg.gravity_m_s2), first["x"], cfg.sim.ground,
                  cfg.sim.ground_down_m)
    plant.t = first["plant_t"]
    # the values replayed are the test's own (as float32 on the wire); only k comes from the log
    by_k = {e["data"]["k"]: [float(np.float32(x)) for x in wire[tuple(e["data"]["controls"])]] for e in inputs}
    truth = {r["k"]: r for r in rows if r["type"] == "truth" and r["k"] > first["k"] and r["armed"]}
    last_k = max(truth)
    dt = 1.0 / cfg.sim.physics_rate_hz
    err_p = err_q = 0.0
    compared = 0
    for k in range(first["k"], last_k + 1):
        if k in truth:
            r = truth[k]
            err_p = max(err_p, float(np.max(np.abs(np.array(plant.x[0:3]) - r["pos"]))))
            err_q = max(err_q, float(np.max(np.abs(np.array(plant.x[6:10]) - r["q"]))))
            compared += 1
        if k in by_k:
            u = by_k[k]
            plant.set_input((curve.to_newton(u[3]), *(np.array(u[:3]) * tmax)))
        plant.step(dt)
    assert compared > 50
    moved = np.linalg.norm(np.array(truth[last_k]["pos"]) - first["x"][0:3])
    assert moved > 0.1  # the inputs did something
    print(f"replay vs MAVLink: {compared} samples, max |dp| {err_p:.3g} m, max |dq| {err_q:.3g}, moved {moved:.2f} m")
    assert err_p < 1e-9 and err_q < 1e-9, (err_p, err_q)


def _repo_config():
    return REPO / "config" / "default.yaml"


def test_bad_url_and_config_exit_2():
    import subprocess
    import sys
    for args in (["--url", "tcp:127.0.0.1:5760"], ["--url", "nonsense"], ["--set", "sim.physics_rate_hz=-1"],
                 ["--speed", "0"]):
        p = subprocess.run([sys.executable, "-m", "sim_bridge", *args], capture_output=True, text=True, timeout=30)
        assert p.returncode == 2, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1 and "error" in p.stderr
        assert "READY" not in p.stdout
