"""offboard.mavlink.link and offboard.mavlink.modes: URLs, codec round trips, telemetry, and a real UDP
conversation with a fake autopilot on 127.0.0.1."""

from __future__ import annotations

import importlib
import math
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from offboard.mavlink import link as L
from offboard.mavlink import modes
from conftest import FakeClock
from offboard.process.children import free_tcp_port, free_udp_port
from offboard.core.geometry import q_from_axis_angle, q_from_euler_rpy

# the dialect the link itself encodes with, used here as an independent decoder/encoder
M = importlib.import_module(L.DIALECT)


# =========================================================================================
# helpers
# =========================================================================================

class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


class Vehicle:
    """Encodes messages as a vehicle (default sysid 1 / compid 1) would send them."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.sink = _Sink()
        self.mav = M.MAVLink(self.sink, srcSystem=sysid, srcComponent=compid)

    def frame(self, msg) -> bytes:
        self.mav.send(msg)
        return self.sink.frames.pop()


def decode_one(data: bytes):
    """Decode with a fresh, independent pymavlink MAVLink object."""
    rx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = rx.parse_buffer(data)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def as_msg(vehicle: Vehicle, msg):
    """The message as the link would see it: encoded by the vehicle, parsed by a Codec."""
    out = L.Codec().parse(vehicle.frame(msg))
    assert len(out) == 1
    return out[0]


# =========================================================================================
# URLs
# =========================================================================================

GOOD_URLS = [
    ("udpin:0.0.0.0:14540", L.LinkUrl("udpin", "0.0.0.0", 14540)),
    ("udpin://0.0.0.0:14540", L.LinkUrl("udpin", "0.0.0.0", 14540)),
    ("udp://:14540", L.LinkUrl("udpin", "0.0.0.0", 14540)),
    ("udp:127.0.0.1:14550", L.LinkUrl("udpin", "127.0.0.1", 14550)),
    ("udpin://:14540", L.LinkUrl("udpin", "0.0.0.0", 14540)),
    ("udpout:127.0.0.1:14540", L.LinkUrl("udpout", "127.0.0.1", 14540)),
    ("udpout://127.0.0.1:14540", L.LinkUrl("udpout", "127.0.0.1", 14540)),
    ("udpout://localhost:1", L.LinkUrl("udpout", "localhost", 1)),
    ("tcp:127.0.0.1:5760", L.LinkUrl("tcp", "127.0.0.1", 5760)),
    ("tcp://sitl.local:5760", L.LinkUrl("tcp", "sitl.local", 5760)),
    ("tcpout://10.0.0.2:5760", L.LinkUrl("tcp", "10.0.0.2", 5760)),
    ("tcpin:0.0.0.0:5760", L.LinkUrl("tcpin", "0.0.0.0", 5760)),
    ("tcpin://:5760", L.LinkUrl("tcpin", "0.0.0.0", 5760)),
    ("/dev/ttyACM0,921600", L.LinkUrl("serial", device="/dev/ttyACM0", baud=921600)),
    ("/dev/ttyUSB0", L.LinkUrl("serial", device="/dev/ttyUSB0", baud=L.DEFAULT_BAUD)),
    ("serial:///dev/ttyACM0:921600", L.LinkUrl("serial", device="/dev/ttyACM0", baud=921600)),
    ("serial:///dev/ttyAMA0", L.LinkUrl("serial", device="/dev/ttyAMA0", baud=L.DEFAULT_BAUD)),
    ("  UDPIN://0.0.0.0:65535 ", L.LinkUrl("udpin", "0.0.0.0", 65535)),
]

BAD_URLS = [
    "udpx:foo",
    "",
    "14540",
    "localhost:14540",
    "udpin://0.0.0.0",
    "udpin://0.0.0.0:0",
    "udpin://0.0.0.0:65536",
    "udpin://0.0.0.0:-1",
    "udpin://0.0.0.0:port",
    "udpout://:14540",
    "udpout:0.0.0.0:14540",
    "tcp://:5760",
    "tcp:5760",
    "udp://[::1]:14540",
    "udpin://bad host:14540",
    "serial://dev/ttyACM0:57600",
    "serial:///dev/ttyACM0:fast",
    "serial:///dev/ttyACM0:0",
    "/dev/ttyACM0,abc",
    "http://example.com:80",
    "udpin:0.0.0.0:14540\nudpout:1.2.3.4:5",
]


@pytest.mark.parametrize("text,expected", GOOD_URLS)
def test_parse_url_accepts_both_spellings(text, expected):
    url = L.parse_url(text)
    assert url == expected
    # both renderings parse back to the same thing
    assert L.parse_url(url.pymavlink()) == url
    assert L.parse_url(url.mavsdk()) == url


def test_url_renderings():
    assert L.parse_url("udp://:14540").pymavlink() == "udpin:0.0.0.0:14540"
    assert L.parse_url("udpin:0.0.0.0:14540").mavsdk() == "udpin://0.0.0.0:14540"
    assert L.parse_url("tcp:h:5760").mavsdk() == "tcpout://h:5760"
    assert L.parse_url("tcp://h:5760").pymavlink() == "tcp:h:5760"
    assert L.parse_url("/dev/ttyACM0,921600").mavsdk() == "serial:///dev/ttyACM0:921600"
    assert L.parse_url("serial:///dev/ttyACM0:921600").pymavlink() == "/dev/ttyACM0,921600"


@pytest.mark.parametrize("text", BAD_URLS)
def test_parse_url_rejects_with_one_line_naming_the_url(text):
    with pytest.raises(L.LinkUrlError) as info:
        L.parse_url(text)
    msg = str(info.value)
    assert "\n" not in msg
    assert repr(text) in msg
    assert "udpin://HOST:PORT" in msg and "serial:///dev/PATH:BAUD" in msg
    assert isinstance(info.value, ValueError)


def test_parse_url_example_message():
    with pytest.raises(L.LinkUrlError, match=r"^bad URL 'udpx:foo': .*expected udpin://HOST:PORT"):
        L.parse_url("udpx:foo")


# =========================================================================================
# Codec: encode with ours, decode with an independent pymavlink object
# =========================================================================================

def test_type_mask_constants_match_common_xml():
    assert L.MASK_RATES_THRUST == M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE == 128
    assert L.MASK_ATTITUDE_THRUST == (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                                      | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                                      | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE) == 7
    assert L.MASK_ATTITUDE_THRUST_YAW_RATE == 3


def test_rates_thrust_round_trip():
    c = L.Codec()
    data = c.rates_thrust(1, 1, 123456, [0.25, -0.5, 1.5], 0.625)
    assert data[0] == 0xFD  # MAVLink 2
    m = decode_one(data)
    assert m.get_type() == "SET_ATTITUDE_TARGET"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
    assert (m.target_system, m.target_component) == (1, 1)
    assert m.time_boot_ms == 123456
    assert m.type_mask == 128
    assert list(m.q) == [1.0, 0.0, 0.0, 0.0]
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == (0.25, -0.5, 1.5)
    assert m.thrust == 0.625


def test_rates_thrust_clips_thrust_and_rejects_nan():
    c = L.Codec()
    assert decode_one(c.rates_thrust(1, 1, 0, [0, 0, 0], 1.2)).thrust == 1.0
    assert decode_one(c.rates_thrust(1, 1, 0, [0, 0, 0], -0.1)).thrust == 0.0
    with pytest.raises(ValueError):
        c.rates_thrust(1, 1, 0, [0, float("nan"), 0], 0.5)
    with pytest.raises(ValueError):
        c.rates_thrust(1, 1, 0, [0, 0, 0], float("inf"))


def test_attitude_thrust_masks_and_normalisation():
    c = L.Codec()
    m = decode_one(c.attitude_thrust(1, 1, 10, [1.0, 1.0, 1.0, 1.0], 0.5))
    assert m.type_mask == 7
    assert list(m.q) == [0.5, 0.5, 0.5, 0.5]  # normalised
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == (0.0, 0.0, 0.0)
    assert m.thrust == 0.5
    m = decode_one(c.attitude_thrust(1, 1, 10, [2.0, 0.0, 0.0, 0.0], 0.75, yaw_rate_ff=-0.25))
    assert m.type_mask == 3
    assert list(m.q) == [1.0, 0.0, 0.0, 0.0]
    assert m.body_yaw_rate == -0.25
    for bad in ([float("nan"), 0, 0, 1], [0, 0, 0, 0], [1, 0, 0]):
        with pytest.raises(ValueError):
            c.attitude_thrust(1, 1, 0, bad, 0.5)
    with pytest.raises(ValueError):
        c.attitude_thrust(1, 1, 0, [1, 0, 0, 0], 0.5, yaw_rate_ff=float("nan"))


def test_actuator_controls_round_trip():
    c = L.Codec(sysid=42, compid=191)
    m = decode_one(c.actuator_controls(1, 1, 9_876_543_210, 0.25, -0.5, 2.0, 0.75))
    assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (42, 191)
    assert (m.target_system, m.target_component) == (1, 1)
    assert m.time_usec == 9_876_543_210
    assert m.group_mlx == 0
    assert list(m.controls) == [0.25, -0.5, 1.0, 0.75, 0.0, 0.0, 0.0, 0.0]  # yaw clipped


def test_command_encoders_round_trip():
    c = L.Codec()
    m = decode_one(c.command_long(1, 1, 400, (1, 21196), confirmation=2))
    assert (m.command, m.confirmation, m.param1, m.param2, m.param7) == (400, 2, 1.0, 21196.0, 0.0)
    assert (m.target_system, m.target_component) == (1, 1)
    m = decode_one(c.set_message_interval(1, 1, 31, 20000))
    assert (m.command, m.param1, m.param2) == (511, 31.0, 20000.0)
    m = decode_one(c.request_message(1, 1, 148))
    assert (m.command, m.param1) == (512, 148.0)
    with pytest.raises(ValueError):
        c.command_long(1, 1, 400, [0] * 8)


def test_heartbeat_and_param_encoders():
    c = L.Codec()
    m = decode_one(c.heartbeat())
    assert (m.type, m.autopilot, m.base_mode, m.custom_mode) == (M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0)
    assert m.system_status == M.MAV_STATE_ACTIVE
    assert decode_one(c.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER)).type == 18
    m = decode_one(c.param_set(1, 1, "MPC_THR_HOVER", 0.375, L.PARAM_TYPE_REAL32))
    assert (m.param_id, m.param_value, m.param_type, m.target_system) == ("MPC_THR_HOVER", 0.375, 9, 1)
    m = decode_one(c.param_request_read(1, 1, "GUID_OPTIONS"))
    assert (m.param_id, m.param_index) == ("GUID_OPTIONS", -1)
    with pytest.raises(ValueError):
        c.param_request_read(1, 1, "A_NAME_LONGER_THAN_16")


def test_sequence_numbers_advance():
    c = L.Codec()
    rx = M.MAVLink(None, 1, 1)
    seqs = [rx.parse_buffer(c.heartbeat())[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_parse_split_frames_and_garbage():
    v = Vehicle()
    a = v.frame(v.mav.heartbeat_encode(2, 12, 1, 0, 4))
    b = v.frame(v.mav.attitude_quaternion_encode(5, 1, 0, 0, 0, 0, 0, 0))
    c = L.Codec()
    assert c.parse(a[:7]) == []
    got = c.parse(a[7:] + b"\x00garbage" + b)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE_QUATERNION"]
    assert c.bad_data >= 1


def test_thrust_field_refuses_ardupilot_climb_rate_semantics():
    with pytest.raises(L.ThrustSemanticsError, match="GUID_OPTIONS"):
        L.thrust_field("ardupilot", 0.4, guid_options_thrust=False)
    assert L.thrust_field("ardupilot", 0.4, guid_options_thrust=True) == 0.4
    assert L.thrust_field("px4", 0.4, guid_options_thrust=False) == 0.4
    assert L.thrust_field("px4", 1.5, guid_options_thrust=False) == 1.0
    with pytest.raises(ValueError):
        L.thrust_field("px4", float("nan"), guid_options_thrust=False)
    with pytest.raises(ValueError):
        L.thrust_field("betaflight", 0.4, guid_options_thrust=True)  # type: ignore[arg-type]


def test_param_wire_encoding():
    # PX4: the int32's bytes travel as they are; ArduPilot: a plain float
    wire = L.param_to_wire("px4", 3, L.PARAM_TYPE_INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", 3)
    assert L.param_from_wire("px4", wire, L.PARAM_TYPE_INT32) == 3
    assert L.param_from_wire("px4", L.param_to_wire("px4", -7, L.PARAM_TYPE_INT32), L.PARAM_TYPE_INT32) == -7
    assert L.param_to_wire("ardupilot", 8, L.PARAM_TYPE_INT32) == 8.0
    assert L.param_to_wire("px4", 0.5, L.PARAM_TYPE_REAL32) == 0.5
    with pytest.raises(ValueError):
        L.param_to_wire("px4", 0.5, L.PARAM_TYPE_INT32)


# =========================================================================================
# TelemetryAggregator
# =========================================================================================

Q_YAW90 = q_from_axis_angle(np.array([0.0, 0.0, 1.0]), math.pi / 2)


def aq(v: Vehicle, t_ms: int, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    return as_msg(v, v.mav.attitude_quaternion_encode(t_ms, *q, *rates))


def lpn(v: Vehicle, t_ms: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    return as_msg(v, v.mav.local_position_ned_encode(t_ms, *pos, *vel))


def odom(v: Vehicle, t_us: int, pos, q, vel, rates=(0.0, 0.0, 0.0), frame=1, child=12):
    nan21 = [float("nan")] + [0.0] * 20
    return as_msg(v, v.mav.odometry_encode(t_us, frame, child, *pos, list(q), *vel, *rates, nan21, nan21))


def hb(v: Vehicle, autopilot: int, custom_mode: int, armed: bool, mav_type: int = 2):
    base = 1 | (128 if armed else 0)
    return as_msg(v, v.mav.heartbeat_encode(mav_type, autopilot, base, custom_mode, 4))


def test_state_none_until_attitude_and_position_then_passthrough():
    v = Vehicle()
    agg = L.TelemetryAggregator()
    agg.set_target(1, 1)
    assert agg.state() is None
    q = np.array(Q_YAW90, dtype=np.float32).astype(float)
    assert agg.update(aq(v, 2000, q, (0.125, -0.25, 0.5)), rx_time_s=10.0)
    assert agg.state() is None
    assert agg.update(lpn(v, 2010, (1.0, 2.0, -3.0), (0.5, -0.25, 1.0)), rx_time_s=10.01)
    s = agg.state()
    assert s is not None and s.is_finite()
    assert s.t_s == pytest.approx(2.000)  # the attitude's vehicle timestamp
    # NED as sent, moved to the attitude's time: velocity x (2.000 - 2.010) s
    np.testing.assert_allclose(s.pos_ned_m, np.array([1.0, 2.0, -3.0]) - 0.01 * np.array([0.5, -0.25, 1.0]),
                               atol=1e-12)
    np.testing.assert_array_equal(agg.position.pos_ned_m, [1.0, 2.0, -3.0])  # the sample itself unchanged
    np.testing.assert_array_equal(s.vel_ned_m_s, [0.5, -0.25, 1.0])
    np.testing.assert_allclose(s.q_wxyz, Q_YAW90, atol=1e-7)  # [w,x,y,z] as sent
    np.testing.assert_array_equal(s.rate_frd_rad_s, [0.125, -0.25, 0.5])  # FRD as sent
    assert agg.attitude.rx_s == 10.0 and agg.position.rx_s == 10.01
    assert agg.attitude.t_s == pytest.approx(2.0)
    c = agg.counters
    assert (c.received, c.accepted) == (2, 2)


def test_non_finite_and_non_unit_quaternions_rejected_and_counted():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1))
    assert not agg.update(lpn(v, 100, (float("nan"), 0.0, 0.0)), 1.0)
    assert not agg.update(aq(v, 100, (1.0, 0.0, 0.0, 0.0), (0.0, float("inf"), 0.0)), 1.0)
    assert not agg.update(aq(v, 100, (1.01, 0.0, 0.0, 0.0)), 1.0)
    assert not agg.update(aq(v, 100, (0.0, 0.0, 0.0, 0.0)), 1.0)
    c = agg.counters
    assert (c.non_finite, c.bad_quaternion, c.accepted) == (2, 2, 0)
    assert agg.attitude is None and agg.position is None
    # a small error is normalised away
    assert agg.update(aq(v, 100, (1.0005, 0.0, 0.0, 0.0)), 1.0)
    assert np.linalg.norm(agg.attitude.q_wxyz) == pytest.approx(1.0, abs=1e-12)


def test_wrong_source_ignored_and_counted():
    agg = L.TelemetryAggregator()
    assert not agg.update(aq(Vehicle(1, 1), 100), 1.0)  # no target yet
    agg.set_target(1, 1)
    assert not agg.update(aq(Vehicle(2, 1), 100), 1.0)  # other vehicle
    assert not agg.update(aq(Vehicle(1, 100), 100), 1.0)  # other component of ours
    assert not agg.update(hb(Vehicle(255, 190), modes.MAV_AUTOPILOT_PX4, 0, True), 1.0)
    assert agg.counters.wrong_source == 4
    assert agg.attitude is None and agg.heartbeat is None
    assert agg.update(aq(Vehicle(1, 1), 100), 1.0)


def test_backwards_timestamp_is_a_reboot_small_step_is_out_of_order():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1))
    agg.update(aq(v, 100_000), 1.0)
    agg.update(lpn(v, 100_000, (5.0, 0.0, 0.0)), 1.0)
    assert agg.state() is not None
    assert not agg.update(aq(v, 99_500), 1.1)  # 0.5 s back: a late packet
    assert agg.counters.out_of_order == 1 and agg.counters.reboots == 0
    assert agg.attitude.t_s == pytest.approx(100.0)
    assert agg.update(aq(v, 3_000), 1.2)  # 97 s back: rebooted
    assert agg.counters.reboots == 1
    assert agg.attitude.t_s == pytest.approx(3.0)
    assert agg.position is None and agg.state() is None  # old position discarded
    assert agg.update(lpn(v, 3_010), 1.21)  # the new boot's position is accepted
    assert agg.state().t_s == pytest.approx(3.0)  # the attitude's time (the position is moved to it)


def test_heartbeat_armed_and_mode_both_flavours():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1))
    assert agg.update(hb(v, modes.MAV_AUTOPILOT_PX4, modes.custom_mode_of("px4", "OFFBOARD"), True), 1.0)
    assert (agg.flavour, agg.armed, agg.mode) == ("px4", True, "OFFBOARD")
    assert agg.heartbeat.custom_mode == 0x60000 and agg.heartbeat.system_status == 4
    assert not agg.update(hb(v, modes.MAV_AUTOPILOT_PX4, 0x60000, True), 2.0)  # nothing new
    assert agg.update(hb(v, modes.MAV_AUTOPILOT_PX4, modes.custom_mode_of("px4", "HOLD"), False), 3.0)
    assert (agg.armed, agg.mode) == (False, "HOLD")
    agg2 = L.TelemetryAggregator((1, 1))
    agg2.update(hb(v, modes.MAV_AUTOPILOT_ARDUPILOTMEGA, 4, False), 1.0)
    assert (agg2.flavour, agg2.armed, agg2.mode) == ("ardupilot", False, "GUIDED")
    agg2.update(hb(v, modes.MAV_AUTOPILOT_ARDUPILOTMEGA, 9, True), 2.0)
    assert (agg2.armed, agg2.mode) == (True, "LAND")
    agg2.update(hb(v, M.MAV_AUTOPILOT_GENERIC, 4, True), 3.0)  # not an autopilot we know
    assert agg2.mode == "LAND"


def test_odometry_body_velocity_rotated_and_used_only_as_fallback():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1), fallback_after_s=0.5)
    q = np.array(Q_YAW90, dtype=np.float32).astype(float)
    # PX4 style: pose in LOCAL_NED, velocity in BODY_FRD; heading east, moving forward
    assert agg.update(odom(v, 5_000_000, (1.0, 2.0, -3.0), q, (2.0, 0.0, 0.0), (0.0, 0.0, 0.25)), 1.0)
    s = agg.state()
    assert s.t_s == pytest.approx(5.0)
    np.testing.assert_allclose(s.vel_ned_m_s, [0.0, 2.0, 0.0], atol=1e-6)  # east in NED
    np.testing.assert_array_equal(s.pos_ned_m, [1.0, 2.0, -3.0])
    np.testing.assert_array_equal(s.rate_frd_rad_s, [0.0, 0.0, 0.25])
    # velocity already in the world frame
    agg.update(odom(v, 5_010_000, (0.0, 0.0, 0.0), q, (2.0, 0.0, 0.0), child=1), 1.01)
    np.testing.assert_array_equal(agg.state().vel_ned_m_s, [2.0, 0.0, 0.0])
    # frames we do not use
    assert not agg.update(odom(v, 5_020_000, (0, 0, 0), q, (0, 0, 0), frame=M.MAV_FRAME_BODY_FRD), 1.02)
    assert not agg.update(odom(v, 5_020_000, (0, 0, 0), q, (0, 0, 0), frame=1, child=20), 1.02)
    assert agg.counters.bad_frame == 2
    # LOCAL_POSITION_NED and ATTITUDE_QUATERNION take over and win while fresh
    assert agg.update(lpn(v, 5_030, (9.0, 9.0, 9.0)), 1.03)
    assert agg.update(aq(v, 5_030), 1.03)
    assert not agg.update(odom(v, 5_040_000, (0, 0, 0), q, (0, 0, 0)), 1.04)
    assert agg.position.source == "LOCAL_POSITION_NED" and agg.attitude.source == "ATTITUDE_QUATERNION"
    # ... until they have been silent longer than fallback_after_s
    assert agg.update(odom(v, 5_600_000, (7.0, 0, 0), q, (0, 0, 0)), 1.6)
    assert agg.position.source == "ODOMETRY" and agg.state().pos_ned_m[0] == 7.0


def test_attitude_message_is_a_fallback_for_the_quaternion():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1))
    assert agg.update(as_msg(v, v.mav.attitude_encode(100, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)), 1.0)
    np.testing.assert_allclose(agg.attitude.q_wxyz, q_from_euler_rpy(0.1, -0.2, 0.3), atol=1e-6)
    np.testing.assert_allclose(agg.attitude.rate_frd_rad_s, [0.01, 0.02, 0.03], atol=1e-7)
    assert agg.update(aq(v, 110), 1.01)
    assert not agg.update(as_msg(v, v.mav.attitude_encode(120, 0, 0, 0, 0, 0, 0)), 1.02)
    assert agg.attitude.source == "ATTITUDE_QUATERNION"


def test_ack_landed_battery():
    v = Vehicle()
    agg = L.TelemetryAggregator((1, 1))
    assert agg.update(as_msg(v, v.mav.command_ack_encode(400, 0, 0, 0, 255, 190)), 1.0)
    assert agg.acks[400].result == 0
    assert not agg.update(as_msg(v, v.mav.command_ack_encode(176, 0, 0, 0, 254, 1)), 1.0)
    assert agg.counters.not_for_us == 1 and 176 not in agg.acks
    assert agg.update(as_msg(v, v.mav.extended_sys_state_encode(0, M.MAV_LANDED_STATE_IN_AIR)), 1.0)
    assert agg.landed.landed_state == 2
    assert agg.update(as_msg(v, v.mav.sys_status_encode(0, 0, 0, 0, 16_200, 1_250, 87, 0, 0, 0, 0, 0, 0)), 1.0)
    assert (agg.battery.voltage_v, agg.battery.current_a, agg.battery.remaining_pct) == (16.2, 12.5, 87)
    agg.update(as_msg(v, v.mav.sys_status_encode(0, 0, 0, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0)), 2.0)
    assert (agg.battery.voltage_v, agg.battery.current_a, agg.battery.remaining_pct) == (None, None, None)
    assert not agg.update(as_msg(v, v.mav.vfr_hud_encode(0, 0, 0, 0, 0, 0)), 2.0)
    assert agg.counters.unused == 1


# =========================================================================================
# modes
# =========================================================================================

@pytest.mark.parametrize("flavour", modes.FLAVOURS)
def test_mode_table_round_trips(flavour):
    seen = set()
    for name in modes.mode_names(flavour):
        cm = modes.custom_mode_of(flavour, name)
        assert modes.mode_name(flavour, cm) == name
        assert cm not in seen
        seen.add(cm)
        p1, p2, p3 = modes.do_set_mode_params(flavour, name, armed=False)
        assert modes.mode_from_do_set_mode(flavour, p1, p2, p3) == name


def test_px4_custom_mode_numbers():
    assert modes.custom_mode_of("px4", "OFFBOARD") == 6 << 16 == 0x60000
    assert modes.custom_mode_of("px4", "POSCTL") == 3 << 16
    assert modes.custom_mode_of("px4", "ALTCTL") == 2 << 16
    assert modes.custom_mode_of("px4", "MANUAL") == 1 << 16
    assert modes.custom_mode_of("px4", "HOLD") == modes.custom_mode_of("px4", "AUTO.LOITER") == 4 << 16 | 3 << 24
    assert modes.custom_mode_of("px4", "AUTO.LAND") == 4 << 16 | 6 << 24
    assert modes.custom_mode_of("px4", "auto.takeoff") == 4 << 16 | 2 << 24
    assert modes.px4_main_sub(0x60000) == (6, 0)
    assert modes.mode_name("px4", 4 << 16 | 3 << 24) == "HOLD"
    assert modes.mode_name("px4", 6 << 16 | 3 << 24) == "OFFBOARD"  # stray sub byte outside AUTO
    assert modes.mode_name("px4", 4 << 16 | 77 << 24).startswith("UNKNOWN(")


def test_ardupilot_mode_numbers():
    expected = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                "LAND": 9, "BRAKE": 17, "GUIDED_NOGPS": 20}
    for name, number in expected.items():
        assert modes.custom_mode_of("ardupilot", name) == number
        assert modes.mode_name("ardupilot", number) == name
    assert modes.mode_name("ardupilot", 8) == "UNKNOWN(8)"


def test_do_set_mode_params():
    assert modes.do_set_mode_params("px4", "OFFBOARD", armed=True) == (129, 6, 0)
    assert modes.do_set_mode_params("px4", "OFFBOARD", armed=False) == (1, 6, 0)
    assert modes.do_set_mode_params("px4", "HOLD", armed=True) == (129, 4, 3)
    assert modes.do_set_mode_params("px4", "LAND", armed=True) == (129, 4, 6)
    assert modes.do_set_mode_params("ardupilot", "GUIDED", armed=False) == (1, 4, 0)
    assert modes.do_set_mode_params("ardupilot", "GUIDED", armed=True) == (1, 4, 0)
    assert modes.mode_from_do_set_mode("px4", 0, 6, 0) is None  # no custom-mode flag


def test_named_modes_and_errors():
    assert (modes.offboard_mode("px4"), modes.offboard_mode("ardupilot")) == ("OFFBOARD", "GUIDED")
    assert (modes.hold_mode("px4"), modes.hold_mode("ardupilot")) == ("HOLD", "LOITER")
    assert (modes.land_mode("px4"), modes.land_mode("ardupilot")) == ("LAND", "LAND")
    assert modes.flavour_of_autopilot(12) == "px4" and modes.flavour_of_autopilot(3) == "ardupilot"
    assert modes.flavour_of_autopilot(0) is None
    with pytest.raises(modes.ModeError, match="OFFBOARD"):
        modes.custom_mode_of("px4", "GUIDED")
    with pytest.raises(modes.ModeError):
        modes.mode_name("inav", 0)  # type: ignore[arg-type]


def test_modes_does_not_import_pymavlink():
    code = "import sys, offboard.mavlink.modes; sys.exit(1 if any(m.startswith('pymavlink') for m in sys.modules) else 0)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


# =========================================================================================
# Real sockets: a fake autopilot on 127.0.0.1
# =========================================================================================

class FakeAutopilot(threading.Thread):
    """A PX4-flavoured autopilot (sysid 1 / compid 1) made of plain pymavlink.

    Sends HEARTBEATs (and a decoy from compid 100) and ATTITUDE_QUATERNION every 50 ms.
    ARM_DISARM: drops the first attempt, then answers with an ACK addressed to another GCS,
    an ACK from another component, and finally the real ACK. DO_SET_MODE: ACK at once.
    REQUEST_MESSAGE: never answered. One INT32 parameter with PX4's bytewise encoding.
    """

    PARAM = "COM_OBL_RC_ACT"

    def __init__(self, url: str, lifetime_s: float = 20.0) -> None:
        super().__init__(daemon=True)
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        self.ap = M.MAVLink(self.conn, srcSystem=1, srcComponent=1)
        self.camera = M.MAVLink(self.conn, srcSystem=1, srcComponent=100)
        self.rx = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx.robust_parsing = True
        self.stop_event = threading.Event()
        self.deadline = time.monotonic() + lifetime_s
        self.commands: list[tuple[int, int, tuple]] = []  # (command, confirmation, params)
        self.param_value = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            next_tx = 0.0
            t0 = time.monotonic()
            while not self.stop_event.is_set() and time.monotonic() < self.deadline:
                now = time.monotonic()
                if now >= next_tx:
                    next_tx = now + 0.05
                    if self.conn.udp_server and not self.conn.clients:
                        pass  # udpin: nobody to talk to yet
                    else:
                        self.camera.heartbeat_send(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_PX4, 0, 0, 4)
                        self.ap.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0x60000, 4)
                        self.ap.attitude_quaternion_send(int((now - t0) * 1000), 1, 0, 0, 0, 0, 0, 0)
                data = self.conn.recv()
                if not data:
                    time.sleep(0.002)
                    continue
                for m in self.rx.parse_buffer(data) or []:
                    self.handle(m)
        except BaseException as exc:  # surfaced by the test
            self.error = exc
        finally:
            self.conn.close()

    def handle(self, m) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG" and (m.target_system, m.target_component) == (1, 1):
            params = (m.param1, m.param2, m.param3)
            self.commands.append((m.command, m.confirmation, params))
            src = (m.get_srcSystem(), m.get_srcComponent())
            if m.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.confirmation == 0:
                    return  # lost: the link must re-send
                self.ap.command_ack_send(m.command, M.MAV_RESULT_DENIED, 0, 0, 254, 1)
                self.camera.command_ack_send(m.command, M.MAV_RESULT_FAILED, 0, 0, *src)
                self.ap.command_ack_send(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, *src)
            elif m.command == M.MAV_CMD_DO_SET_MODE:
                self.ap.command_ack_send(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, *src)
        elif t == "PARAM_REQUEST_READ" and m.param_id == self.PARAM:
            self.send_param()
        elif t == "PARAM_SET" and m.param_id == self.PARAM:
            self.param_value = struct.unpack("<i", struct.pack("<f", m.param_value))[0]
            self.send_param()

    def send_param(self) -> None:
        wire = struct.unpack("<f", struct.pack("<i", self.param_value))[0]
        self.ap.param_value_send(self.PARAM.encode(), wire, M.MAV_PARAM_TYPE_INT32, 1, 0)

    def stop(self) -> None:
        self.stop_event.set()
        if self.is_alive():
            self.join(timeout=5.0)
        if self.is_alive():  # pragma: no cover - the thread never ended
            self.conn.close()


@pytest.mark.network
def test_discovery_command_retry_ack_matching_and_params_over_udp():
    port = free_udp_port()
    received = []
    link = L.MavlinkLink(time.monotonic, on_message=received.append)
    fake = None
    try:
        link.open(f"udpin://127.0.0.1:{port}")
        fake = FakeAutopilot(f"udpout:127.0.0.1:{port}")
        fake.start()
        d = link.wait_heartbeat(timeout_s=5.0)
        assert d == L.Discovery(sysid=1, compid=1, flavour="px4", mav_type=M.MAV_TYPE_QUADROTOR)
        assert link.target == (1, 1) and link.flavour == "px4"
        # decoy heartbeat from compid 100 came first in every burst and was passed on, not taken
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 100 for m in received)

        n_before = len(received)
        t0 = time.monotonic()
        assert link.arm() == M.MAV_RESULT_ACCEPTED
        elapsed = time.monotonic() - t0
        arm_sends = [c for c in fake.commands if c[0] == M.MAV_CMD_COMPONENT_ARM_DISARM]
        assert [c[1] for c in arm_sends] == [0, 1]  # first dropped, re-sent with confirmation 1
        assert arm_sends[0][2][:2] == (1.0, 0.0)
        assert link.last_confirmation == 1
        assert 0.3 < elapsed < 1.5  # one re-send interval (1.5 s / 4), not a full timeout
        # the decoy ACKs (to 254/1, and from compid 100) were seen and not taken
        acks = [m for m in received[n_before:] if m.get_type() == "COMMAND_ACK"]
        assert {(m.target_system, m.get_srcComponent(), m.result) for m in acks} >= {
            (254, 1, M.MAV_RESULT_DENIED), (255, 100, M.MAV_RESULT_FAILED), (255, 1, M.MAV_RESULT_ACCEPTED)}
        # telemetry kept flowing to the callback during the wait
        assert any(m.get_type() == "ATTITUDE_QUATERNION" for m in received[n_before:])

        assert link.set_mode("px4", "OFFBOARD", armed=True) == M.MAV_RESULT_ACCEPTED
        assert fake.commands[-1] == (M.MAV_CMD_DO_SET_MODE, 0, (129.0, 6.0, 0.0))

        with pytest.raises(L.LinkTimeout) as info:
            link.command(M.MAV_CMD_REQUEST_MESSAGE, (148,), timeout_s=0.4, retries=1)
        assert "\n" not in str(info.value) and "512" in str(info.value)
        assert [c[1] for c in fake.commands if c[0] == M.MAV_CMD_REQUEST_MESSAGE] == [0, 1]

        assert link.param_get(FakeAutopilot.PARAM) == 0
        assert link.param_set(FakeAutopilot.PARAM, 2) == 2
        assert fake.param_value == 2  # decoded by the vehicle as the int32 it is

        polled = link.poll()
        assert isinstance(polled, list)
        assert fake.error is None
    finally:
        if fake is not None:
            fake.stop()
        link.close()
        link.close()
    assert fake.error is None


@pytest.mark.network
def test_udpout_link_finds_a_listening_vehicle():
    port = free_udp_port()
    fake = FakeAutopilot(f"udpin:127.0.0.1:{port}")
    link = L.MavlinkLink(time.monotonic)
    try:
        fake.start()
        link.open(f"udpout://127.0.0.1:{port}")  # sends a HEARTBEAT at once: the vehicle learns us
        d = link.wait_heartbeat(timeout_s=5.0)
        assert (d.sysid, d.compid, d.flavour) == (1, 1, "px4")
        # without a callback, what the wait read and did not take is kept for poll(): the
        # decoy HEARTBEAT from compid 100, sent just before the autopilot's
        kept = link.poll(max_msgs=10_000)
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 100 for m in kept)
        assert link.set_mode("px4", "HOLD", armed=False) == M.MAV_RESULT_ACCEPTED
        assert fake.commands[-1] == (M.MAV_CMD_DO_SET_MODE, 0, (1.0, 4.0, 3.0))
        types: set[str] = set()
        deadline = time.monotonic() + 3.0
        while "ATTITUDE_QUATERNION" not in types and time.monotonic() < deadline:
            types |= {m.get_type() for m in link.poll()}
            time.sleep(0.01)
        assert "ATTITUDE_QUATERNION" in types
    finally:
        fake.stop()
        link.close()
    assert fake.error is None


@pytest.mark.network
def test_wait_heartbeat_times_out_with_one_line_naming_url():
    port = free_udp_port()
    link = L.MavlinkLink(time.monotonic)
    try:
        link.open(f"udp://127.0.0.1:{port}")
        t0 = time.monotonic()
        with pytest.raises(L.LinkTimeout) as info:
            link.wait_heartbeat(timeout_s=0.3)
        assert time.monotonic() - t0 < 1.5
        msg = str(info.value)
        assert "\n" not in msg and f"127.0.0.1:{port}" in msg and "0.3 s" in msg
        assert isinstance(info.value, L.LinkError)
    finally:
        link.close()


@pytest.mark.network
def test_command_uses_the_given_clock_and_gives_up_after_all_retries():
    port = free_udp_port()
    clock = FakeClock(tick_s=0.5)  # 0.5 s at every reading: each wait of the link is at most 50 ms of real time
    link = L.MavlinkLink(clock)
    try:
        link.open(f"udpin://127.0.0.1:{port}")
        link.set_target(1, 1, "px4")
        t0 = time.monotonic()
        with pytest.raises(L.LinkTimeout, match="no COMMAND_ACK for command 400"):
            link.command(400, (1,), timeout_s=20.0, retries=3)  # 20 s of fake time
        assert time.monotonic() - t0 < 5.0
        assert link.last_confirmation == 3  # 4 sends: confirmation 0, 1, 2, 3
        assert clock.t - 1000.0 >= 20.0
    finally:
        link.close()


@pytest.mark.network
def test_open_errors_are_one_line_link_errors():
    port = free_udp_port()
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = L.MavlinkLink(time.monotonic)
    try:
        taken.bind(("127.0.0.1", port))
        with pytest.raises(L.LinkError) as info:
            link.open(f"udpin://127.0.0.1:{port}")
        assert "\n" not in str(info.value) and str(port) in str(info.value)
        assert not link.is_open
        with pytest.raises(L.LinkError) as info:
            link.open("/dev/ttyDOES_NOT_EXIST,57600")
        assert "\n" not in str(info.value) and "ttyDOES_NOT_EXIST" in str(info.value)
        with pytest.raises(L.LinkError) as info:
            link.open(f"tcp://127.0.0.1:{free_tcp_port()}")  # nobody listening
        assert "\n" not in str(info.value)
        with pytest.raises(L.LinkUrlError):
            link.open("udpx:foo")
        with pytest.raises(L.LinkError, match="not open"):
            link.poll()
        with pytest.raises(L.LinkError, match="wait_heartbeat"):
            link.open(f"udpin://127.0.0.1:{free_udp_port()}")
            link.command(400, (1,))
    finally:
        taken.close()
        link.close()
        link.close()
    L.MavlinkLink(time.monotonic).close()  # closing a link never opened is fine
