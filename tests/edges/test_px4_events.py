"""PX4's events: offboard.mavlink.px4_events (pure) and their way through offboard.mavlink.link into
``TelemetryAggregator.statustexts``.

The frames below were captured from the PX4 SITL of ../shared/sitl/px4 (v1.17 alpha, SIH,
instance 5, so sysid 6) with tools/px4_sih/events_probe.py. The metadata they need is
reduced from that firmware's own etc/extras/all_events.json.xz into a small JSON written by
the test (nothing of PX4's is kept in the repository); without the firmware those tests skip
(one line), with CI=true they fail (tests/conftest.py, require_sitl_binary).
"""

from __future__ import annotations

import json
import lzma
import struct

import pytest

from conftest import require_sitl_binary
from offboard.mavlink import link as L
from offboard.mavlink import px4_events as P

SYSID = 6  # PX4 SITL instance 5

# (name in PX4's metadata, frame hex) in the order PX4 sent them
REPORT_AT_BOOT = [  # a health and arming report: summary, the checks, health summary
    ("commander_arming_check_summary",
     "fd1e0000ab06019a0100e093a80128080000f7ff000088000000120180000000802a0180803a01800eb7"),
    ("check_estimator_heading_not_stable", "fd120000ac06019a0100edf2fd0128080000f8ff0000337ed17e001135f4"),
    ("check_modes_local_pos", "fd120000ad06019a0100b91bd30128080000f9ff0000337c007e0011ffdd"),
    ("check_modes_offboard_signal", "fd120000b006019a0100c71d2f0128080000fcff00003300400000149012"),
    ("check_modes_manual_control", "fd120000b106019a010029ed060128080000fdff000044ffffffff07440d"),
    ("commander_health_summary", "fd120000b306019a010027371d0128080000ffff00008800020c0238309b"),
]
REPORT_AT_LOSS = [  # the report PX4 sent 1 s after the offboard setpoints stopped, before the failsafe
    ("commander_arming_check_summary",
     "fd1e0000f506019a0100e093a801e07f00000d00000088000000100080000000b03a7f80b03a7f80e5d6"),
    ("check_modes_mission", "fd120000f606019a0100d9c20501e07f00000e0000006608000000144e34"),
    ("check_modes_offboard_signal", "fd120000f706019a0100c71d2f01e07f00000f000000330040000014c1be"),
    ("check_modes_manual_control", "fd120000f806019a010029ed0601e07f00001000000044ffffffff074fa3"),
    ("commander_health_summary", "fd120000f906019a010027371d01e07f00001100000088000a1c0238845e"),
]
ARM_DENIED = ("commander_arm_denied_resolve_failures",
              "fd0d0000c706019a01009d0802018c0d00000000000062a23a")
ARMED_BY = ("commander_armed_by", "fd0e00003906019a0100f3ca9001942c0000060000006604698f")
TAKEOFF_ALT = ("navigator_takeoff_default_alt", "fd1100000206019a0100c72f3b01343800000700000066000020401260")
FAILSAFE_RTL = ("commander_failsafe_enter_generic",
                "fd1200000306019a0100d0dbde01ec7f0000120000004200000600067bfc")
RTL_RETURN_AT = ("vrtl_return_at", "fd1200000406019a010094265201ec7f00001300000066ed010000019c81")
ALL = REPORT_AT_BOOT + REPORT_AT_LOSS + [ARM_DENIED, ARMED_BY, TAKEOFF_ALT, FAILSAFE_RTL, RTL_RETURN_AT]

HOLD = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16


def payload_of(frame_hex: str) -> bytes:
    f = bytes.fromhex(frame_hex)
    return f[10:10 + f[1]]


@pytest.fixture(scope="module")
def px4_metadata(tmp_path_factory) -> P.EventMetadata:
    """PX4's metadata reduced to the events above and the enums they use, as a small JSON."""
    found = require_sitl_binary("px4")
    src = found.path.parent.parent / P.METADATA_IN_FIRMWARE
    if not src.is_file():
        pytest.fail(f"{src}: the PX4 build has no event metadata", pytrace=False)
    full = json.load(lzma.open(src, "rt"))
    names = {n for n, _ in ALL}
    comps = {}
    for cid, comp in full["components"].items():
        groups, enums = {}, set()
        for gname, g in comp.get("event_groups", {}).items():
            ev = {k: e for k, e in g["events"].items() if e["name"] in names}
            if ev:
                groups[gname] = {"events": ev}
                enums |= {a["type"].split("::")[-1] for e in ev.values() for a in e.get("arguments", [])}
        comps[cid] = {"namespace": comp["namespace"], "event_groups": groups,
                      "enums": {k: v for k, v in comp.get("enums", {}).items() if k in enums}}
        if "navigation_mode_groups" in comp:
            comps[cid]["navigation_mode_groups"] = comp["navigation_mode_groups"]
    path = tmp_path_factory.mktemp("px4meta") / "events.json"
    path.write_text(json.dumps({"version": full["version"], "components": comps}))
    meta = P.EventMetadata.load(path)
    assert len(meta) == len(names), "an event of the captured frames is no longer in PX4's metadata"
    return meta


# --- pure: the payload, the templates, the fallback -----------------------------------------

def test_a_trimmed_payload_is_padded_back_to_53_bytes():
    ev = P.parse_event(payload_of(ARM_DENIED[1]))
    assert len(payload_of(ARM_DENIED[1])) == 13 and len(ev.arguments) == 40
    assert ev.component_id == 1 and ev.sub_id == 133277 and ev.id == 0x0102089D
    assert ev.sequence == 0 and ev.time_boot_ms == 3468 and ev.destination_system == 0
    assert (ev.external_level, ev.internal_level) == (2, 6)  # critical for the ground station, info inside
    with pytest.raises(P.EventError):
        P.parse_event(bytes(54))


def test_without_metadata_the_text_names_namespace_id_and_argument_bytes():
    ev = P.parse_event(payload_of(FAILSAFE_RTL[1]))
    r = P.render_event(ev, None)
    assert r.text == "event 0x01dedbd0 (px4, 14605264, args 0000060006)"
    assert r.severity == 2 and not r.known
    assert P.fallback_text(P.parse_event(payload_of(ARM_DENIED[1]))).endswith("args -)")


def _meta(message: str, args=(), enums=None) -> P.EventMetadata:
    return P.EventMetadata({"version": 2, "components": {"1": {
        "namespace": "px4", "enums": enums or {},
        "event_groups": {"default": {"events": {"7": {"name": "t", "message": message,
                                                      "arguments": [{"name": f"a{i}", "type": t}
                                                                    for i, t in enumerate(args)]}}}}}}})


def _render(meta: P.EventMetadata, arg_bytes: bytes, level: int = 6) -> P.RenderedEvent:
    return meta.render(P.Event((1 << 24) | 7, 0, 0, 0, 0, level, arg_bytes + bytes(40 - len(arg_bytes))))


def test_templates_follow_libevents():
    m = _meta("v {1:.2} h {2m} d {3:.1m/s} z {4m_v} \\{x\\} <param>COM_OF_LOSS_T</param>"
              "<profile name=\"dev\"> dev</profile><profile name=\"!dev\"> user</profile><b>gone</b> {9}",
              ("float", "int32_t", "float", "int16_t"))
    raw = struct.pack("<fifh", 1.2345, -3, 2.25, 12)
    assert _render(m, raw).text == "v 1.23 h -3 m d 2.2 m/s z 12 m {x} COM_OF_LOSS_T dev {9}"
    enums = {"act_t": {"type": "uint8_t", "entries": {"6": {"name": "rtl", "description": "RTL"},
                                                      "7": {"name": "land", "description": ""}}},
             "bits_t": {"type": "uint16_t", "is_bitfield": True,
                        "entries": {"1": {"name": "a", "description": "A"}, "4": {"name": "c", "description": "C"}}}}
    m = _meta("{1}, {2}, {3}, {4}", ("px4::act_t", "act_t", "px4::act_t", "bits_t"), enums)
    assert _render(m, bytes([6, 7, 9]) + struct.pack("<H", 5 | 8)).text == \
        "RTL, land, (unknown: 9), A|C|(unknown: 13)"


def test_arguments_that_do_not_fit_fall_back_with_the_name():
    m = _meta("x {1}", ("no_such_enum",))
    r = _render(m, b"\x01")
    assert r.text.startswith("t: event 0x01000007 (px4, 7") and not r.known


def test_levels_map_to_mav_severity():
    assert [P.severity_of_level(x) for x in (0, 3, 6, 7, 8, 9)] == [0, 3, 6, 7, 7, 7]


def test_event_log_drops_duplicates_and_counts_gaps_across_the_wrap():
    log = P.EventLog()

    def ev(seq: int, eid: int = 5) -> P.Event:
        return P.Event(eid, seq, seq, 0, 0, 6, bytes(40))

    assert log.take(ev(65534)) and not log.take(ev(65534))
    assert log.take(ev(0))  # 65535 lost across the wrap
    log.current_sequence(3)  # 1, 2, 3 sent, none received
    assert log.take(ev(65530, eid=9)) is True  # a late frame: nothing counted, no resync
    log.current_sequence(4000)  # a jump (a reboot without the flag): resync only
    log.current_sequence(10, flags=1)  # reset
    assert log.take(ev(11))
    assert log.counters() == {"taken": 4, "duplicates": 1, "missed": 4}


def test_default_metadata_path_comes_from_the_environment_or_the_firmware(tmp_path):
    assert P.default_metadata_path({P.ENV_METADATA: ""}) is None
    assert P.default_metadata_path({P.ENV_METADATA: str(tmp_path / "x.json")}) == tmp_path / "x.json"
    env = {"OFFBOARD_PX4_SITL": str(tmp_path / "nowhere" / "bin" / "px4")}
    assert P.default_metadata_path(env) is None
    with pytest.raises(P.EventError):
        P.EventMetadata.load(tmp_path / "missing.json.xz")


# --- the real frames ------------------------------------------------------------------------

def test_captured_frames_render_as_px4_says_them(px4_metadata):
    got = {name: px4_metadata.render(P.parse_event(payload_of(h))) for name, h in ALL}
    assert got["commander_arm_denied_resolve_failures"].text == "Arming denied: Resolve system health failures first"
    assert got["commander_arm_denied_resolve_failures"].severity == 2
    assert got["commander_failsafe_enter_generic"].text == "Failsafe activated: switching to RTL"
    assert got["vrtl_return_at"].text == "RTL: start return at 493 m (1 m above destination)"
    assert got["navigator_takeoff_default_alt"].text == "Using default takeoff altitude: 2.50 m"
    assert got["commander_armed_by"].text == "Armed by external command"
    assert got["check_modes_offboard_signal"].text == "No offboard signal"
    assert got["commander_arming_check_summary"].hidden and got["commander_health_summary"].hidden


def _feed(agg: L.TelemetryAggregator, codec: L.Codec, frames, t0: float = 1.0) -> None:
    for i, (_, h) in enumerate(frames):
        for m in codec.parse(bytes.fromhex(h)):
            agg.update(m, t0 + 0.01 * i)


def _heartbeat(agg: L.TelemetryAggregator, custom_mode: int, t: float) -> None:
    v = L.Codec(SYSID, 1)
    for m in L.Codec().parse(v.pack(v.mavlink.heartbeat_encode(2, 12, 1, custom_mode, 3))):
        agg.update(m, t)


def test_the_aggregator_keeps_events_as_texts_with_the_failing_checks(px4_metadata):
    codec = L.Codec()
    agg = L.TelemetryAggregator((SYSID, 1), event_metadata=px4_metadata)
    _heartbeat(agg, HOLD, 0.5)
    _feed(agg, codec, REPORT_AT_BOOT + [ARM_DENIED, ARM_DENIED])  # the second one a duplicate
    assert codec.bad_data == 0
    texts = [(t.severity, t.event, t.text) for t in agg.statustexts]
    # the report's checks are not news; the refusal names those that block arming in HOLD
    # ("No offboard signal" only concerns OFFBOARD, "No manual control input" is a warning)
    assert texts == [(2, "commander_arm_denied_resolve_failures",
                      "Arming denied: Resolve system health failures first (Heading estimate not stable; "
                      "Navigation error: No valid position estimate)")]
    # three checks of that report are left out of REPORT_AT_BOOT: their sequence numbers are a gap
    assert agg.event_counters == {"taken": 7, "duplicates": 1, "missed": 3}
    _heartbeat(agg, OFFBOARD, 2.0)
    _feed(agg, codec, REPORT_AT_LOSS + [FAILSAFE_RTL, RTL_RETURN_AT], t0=3.0)
    assert [t.text for t in agg.statustexts[-2:]] == [
        "Failsafe activated: switching to RTL (No offboard signal)",
        "RTL: start return at 493 m (1 m above destination)"]


def test_refusal_line_of_the_mission_names_px4s_reason(px4_metadata):
    from offboard.flight.mission import _Attempt, Observation

    agg = L.TelemetryAggregator((SYSID, 1), event_metadata=px4_metadata)
    _heartbeat(agg, HOLD, 0.0)
    att = _Attempt("arming", 400, (1.0,), 1.0, 0)
    att.step(Observation(now_s=0.9))
    _feed(agg, L.Codec(), REPORT_AT_BOOT + [ARM_DENIED], t0=1.0)
    _, err = att.step(Observation(now_s=2.0, texts=tuple((t.rx_s, t.text) for t in agg.statustexts)))
    assert err.startswith('arming not confirmed after 1 attempts (no COMMAND_ACK): the autopilot says '
                          '"Arming denied: Resolve system health failures first (Heading estimate')


def test_without_metadata_the_tab_marked_statustext_speaks_for_the_event():
    """PX4 ends a STATUSTEXT it also sends as an EVENT with a tab, in 50-character chunks."""
    agg = L.TelemetryAggregator((SYSID, 1), load_event_metadata=False)
    v, codec = L.Codec(SYSID, 1), L.Codec()
    frames = [v.pack(v.mavlink.statustext_encode(2, b"Arming denied: Resolve system health failures firs", 2, 0)),
              v.pack(v.mavlink.statustext_encode(2, b"t\t", 2, 1)), bytes.fromhex(ARM_DENIED[1]),
              bytes.fromhex(FAILSAFE_RTL[1])]
    for i, f in enumerate(frames):
        for m in codec.parse(f):
            agg.update(m, 1.0 + i)
    assert [t.text for t in agg.statustexts] == [
        "Arming denied: Resolve system health failures first",
        "event 0x01dedbd0 (px4, 14605264, args 0000060006)"]


def test_with_metadata_the_tab_marked_statustext_is_left_to_the_event(px4_metadata):
    agg = L.TelemetryAggregator((SYSID, 1), event_metadata=px4_metadata)
    _heartbeat(agg, HOLD, 0.0)
    v, codec = L.Codec(SYSID, 1), L.Codec()
    for f in (v.pack(v.mavlink.statustext_encode(2, b"Failsafe activated\t", 3, 0)), bytes.fromhex(FAILSAFE_RTL[1]),
              v.pack(v.mavlink.statustext_encode(2, b"Preflight Fail: heading estimate not stable", 4, 0))):
        for m in codec.parse(f):
            agg.update(m, 1.0)
    assert [t.text for t in agg.statustexts] == ["Failsafe activated: switching to RTL",
                                                 "Preflight Fail: heading estimate not stable"]


def test_a_corrupt_or_foreign_event_frame_is_not_taken():
    frame = bytearray(bytes.fromhex(FAILSAFE_RTL[1]))
    frame[12] ^= 0x01  # a payload bit: the CRC (with EVENT's CRC extra 160) no longer matches
    codec = L.Codec()
    assert codec.parse(bytes(frame)) == [] and codec.bad_data == 1
    # addressed to another system: ignored
    agg = L.TelemetryAggregator((SYSID, 1), load_event_metadata=False)
    p = bytearray(P.parse_event(payload_of(FAILSAFE_RTL[1])).arguments)
    ev = struct.pack("<IIHBBB", 0x01DEDBD0, 1, 5, 0, 42, 0x42) + bytes(p)
    f = _frame(SYSID, 1, 410, ev, 160)
    for m in L.Codec().parse(f):
        agg.update(m, 1.0)
    assert agg.statustexts == [] and agg.counters.not_for_us == 1


def _frame(sysid: int, compid: int, msgid: int, payload: bytes, crc_extra: int, seq: int = 0,
           key: bytes = b"", timestamp: int = 0) -> bytes:
    """A MAVLink 2 frame by hand (pymavlink 2.4.50 cannot encode EVENT), signed with ``key``."""
    import hashlib

    payload = payload.rstrip(b"\x00") or b"\x00"
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 1 if key else 0, 0, seq, sysid, compid, msgid & 0xFFFF,
                       msgid >> 16)
    crc = L._mavlink.x25crc(head[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    frame = head + payload + struct.pack("<H", crc.crc)
    if key:
        frame += bytes([0]) + struct.pack("<Q", timestamp)[:6]
        frame += hashlib.sha256(key + frame).digest()[:6]
    return frame


def test_signed_link_takes_only_signed_events():
    key = bytes(range(32))
    rx = L.Codec()
    rx.enable_signing(key, accept_unsigned=False, initial_timestamp=1000)
    assert rx.parse(bytes.fromhex(ARM_DENIED[1])) == [] and rx.bad_data == 1
    assert rx.signing_counters()["unsigned_rejected"] == 1
    pl = payload_of(ARM_DENIED[1])
    good = _frame(SYSID, 1, 410, pl, 160, key=key, timestamp=2000)
    (m,) = rx.parse(good)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (SYSID, 1) and m.payload == pl
    assert rx.parse(good) == []  # a replay
    assert rx.parse(_frame(SYSID, 1, 410, pl, 160, key=bytes(32), timestamp=3000)) == []  # another key
    assert rx.signing_counters()["good"] == 1 and rx.bad_data == 3
