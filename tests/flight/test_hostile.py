"""Hostile input: random bytes and random well-formed messages (random field values, NaN
and Inf included) into the controller's codec and telemetry aggregator and into the bundled
vehicle's sans-I/O packet handling; random YAML into the config loader. Nothing may raise,
no handler may fail, and a rejected message never moves the physics (the plant's state and
input, and the autopilot's setpoints, are unchanged by anything it rejects)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.mavlink import link as L
from conftest import REPO

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
M = L._mavlink  # noqa: SLF001 - the dialect the codec uses

_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
               "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-2**63, 2**63 - 1)}


def _field(ftype: str, length: int):
    if ftype in ("float", "double"):
        one = st.one_of(st.floats(width=32 if ftype == "float" else 64), st.sampled_from([0.0, 1.0, -1.0]))
    elif ftype == "char":
        return st.binary(max_size=length or 1)
    else:
        lo, hi = _INT_RANGES[ftype]
        one = st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, 1]))
    return st.lists(one, min_size=length, max_size=length) if length else one


def message(name: str):
    """A strategy for a pymavlink message of type ``name`` with random field values."""
    cls = getattr(M, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.fieldnames, cls.array_lengths)) if hasattr(cls, "array_lengths") else {}
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    fields = {f: _field(types[f], lengths.get(f, 0)) for f in cls.fieldnames}
    return st.fixed_dictionaries(fields).map(lambda kw: cls(**kw))


TELEMETRY = ("ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY", "HEARTBEAT", "EXTENDED_SYS_STATE",
             "SYS_STATUS", "COMMAND_ACK", "NAMED_VALUE_INT", "STATUSTEXT")
TO_VEHICLE = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
              "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "TIMESYNC", "HEARTBEAT")


def _frames(codec: L.Codec, msgs) -> bytes:
    out = b""
    for m in msgs:
        try:
            out += codec.pack(m)
        except (struct.error, OverflowError, ValueError, TypeError):  # a value the wire format cannot carry
            pass
    return out


# --- the controller -----------------------------------------------------------------------

@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=20))
def test_codec_parse_random_bytes_never_raises(chunks):
    c = L.Codec()
    for b in chunks:
        assert isinstance(c.parse(b), list)


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(TELEMETRY), st.data()), min_size=1, max_size=15), st.binary(max_size=64))
def test_aggregator_takes_random_telemetry_and_keeps_a_valid_state(items, noise):
    agg = L.TelemetryAggregator((1, 1))
    tx, rx = L.Codec(1, 1), L.Codec()
    t = 0.0
    for name, data in items:
        msg = data.draw(message(name))
        frame = _frames(tx, [msg])
        for m in rx.parse(frame + noise[: len(noise) // 2]):
            t += 0.01
            agg.update(m, t)
        st_ = agg.state()
        if st_ is not None:
            assert st_.is_finite()
            assert abs(float(np.linalg.norm(st_.q_wxyz)) - 1.0) < 1e-6
    c = agg.counters
    assert c.received >= c.accepted


# --- the vehicle's sans-I/O layer -----------------------------------------------------------

@pytest.fixture(scope="module")
def face():
    from offboard.process.children import free_udp_port
    from offboard.config import load_config
    from sim_bridge.faces.mavlink_face import MavlinkFace
    from sim_bridge.autopilots.vehicle import SimVehicle

    cfg = load_config(REPO / "config" / "default.yaml", ["sim.initial.rpy_deg=[0,0,0]", "sim.initial.pos_ned_m=[0,0,0]"])
    f = MavlinkFace(SimVehicle(cfg, "px4"), f"udpout:127.0.0.1:{free_udp_port()}")
    for _ in range(10):
        f.v.step()
    yield f
    f.close()


def _snapshot(face):
    ap = face.ap
    return (list(face.v.plant.x), list(face.v.plant.u), face.v.k, ap.attitude_sp, ap.actuator_sp, ap.armed, ap.mode,
            dict(ap.params.values), ap.accepted, sum(ap.counters.values()))


@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=10))
def test_vehicle_random_bytes_change_nothing(face, chunks):
    before = _snapshot(face)
    errs = face.handler_errors
    for b in chunks:
        face.receive(face.v.t, b)
    assert face.handler_errors == errs
    assert _snapshot(face) == before


@FUZZ
@given(st.sampled_from(TO_VEHICLE), st.data())
def test_vehicle_random_messages_never_crash_and_rejections_never_move_it(face, name, data):
    msg = data.draw(message(name))
    frame = _frames(L.Codec(255, 190), [msg])
    ap = face.ap
    before = _snapshot(face)
    errs = face.handler_errors
    face.receive(face.v.t, frame)
    after = _snapshot(face)
    assert face.handler_errors == errs
    # the plant is never stepped or driven by a message handler
    assert after[0] == before[0] and after[1] == before[1] and after[2] == before[2]
    if name in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET") and after[8] == before[8]:
        # not accepted: the setpoints the autopilot flies are the same objects as before
        assert after[3] is before[3] and after[4] is before[4]
    if after[8] > before[8]:  # an accepted setpoint is finite and in range
        sp = ap.attitude_sp or ap.actuator_sp
        vals = [*(sp.rate_frd_rad_s if hasattr(sp, "rate_frd_rad_s") else sp.torque_norm)]
        assert all(math.isfinite(v) for v in vals)
    # arming or a mode change can only come from a well-formed, addressed command
    if ap.armed and not before[5]:
        assert name in ("COMMAND_LONG", "COMMAND_INT") and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM
        ap.cmd_arm(face.v.t, False, True, face.v.state_in())  # back to disarmed for the next example
        face.v.drain_events()


# --- the YAML loader -------------------------------------------------------------------------

yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(), st.text(max_size=12))
yaml_trees = st.recursive(yaml_scalars, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                               st.dictionaries(st.text(max_size=10), kids, max_size=4)),
                          max_leaves=20)
KEYS = ["controller", "position", "attitude", "sim", "vehicle", "trajectory", "acceptance", "extends", "mission",
        "safety", "link"]


@FUZZ
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
                 st.dictionaries(st.sampled_from(KEYS), yaml_trees, max_size=4).map(repr)))
def test_yaml_loader_errors_are_one_line(tmp_path_factory, text):
    from offboard.config import ConfigError, load_config
    from offboard.flight.params import load_flight_config

    p = tmp_path_factory.mktemp("y") / "fuzz.yaml"
    p.write_text(text, encoding="utf-8", errors="surrogateescape")
    for loader in (load_config, load_flight_config):
        try:
            loader(p)
        except ConfigError as exc:
            assert "\n" not in str(exc) and "\r" not in str(exc), str(exc)


@FUZZ
@given(st.dictionaries(st.sampled_from(KEYS), yaml_trees, max_size=4))
def test_yaml_loader_random_trees(tmp_path_factory, tree):
    import yaml

    from offboard.config import ConfigError
    from offboard.flight.params import load_flight_config

    p = tmp_path_factory.mktemp("y") / "tree.yaml"
    p.write_text(yaml.safe_dump(tree), encoding="utf-8")
    try:
        load_flight_config(p)
    except ConfigError as exc:
        assert "\n" not in str(exc) and "\r" not in str(exc), str(exc)


@pytest.fixture(scope="module")
def signed_face():
    from offboard.process.children import free_udp_port
    from offboard.config import load_config
    from sim_bridge.faces.mavlink_face import MavlinkFace
    from sim_bridge.autopilots.vehicle import SimVehicle

    cfg = load_config(REPO / "config" / "default.yaml", ["sim.initial.rpy_deg=[0,0,0]"])
    f = MavlinkFace(SimVehicle(cfg, "px4"), f"udpout:127.0.0.1:{free_udp_port()}",
                    signing_key=bytes(range(32)), require_signing=True)
    yield f
    f.close()


@FUZZ
@given(st.sampled_from(TO_VEHICLE), st.data())
def test_vehicle_requiring_signing_handles_no_unsigned_message(signed_face, name, data):
    face = signed_face
    before = _snapshot(face)
    face.receive(face.v.t, _frames(L.Codec(255, 190), [data.draw(message(name))]))
    assert face.received == 0 and face.handler_errors == 0 and _snapshot(face) == before
