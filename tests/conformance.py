"""MAVLink protocol conformance: the same script against any vehicle, observations out.

Run against the real ArduCopter SITL and against the bundled ArduPilot flavour, the two
dicts of observations are compared key by key (:func:`differences`); the test
(tests/sitl/test_sitl_ardupilot.py) keeps the list of differences it explains.

    python tests/conformance.py --url udpin://127.0.0.1:14550 [--json] [--against OTHER.json]

Steps (each a top-level key of the result):

- ``discover``: the first autopilot HEARTBEAT (type, autopilot, base_mode and its flags,
  custom_mode: the mode at boot when nobody changed it, system_status).
- ``unrequested``: message types that arrive within 2 s without being asked for (answers
  and events such as COMMAND_ACK and STATUSTEXT left out).
- ``intervals``: SET_MESSAGE_INTERVAL for ATTITUDE (30), ATTITUDE_QUATERNION (31),
  LOCAL_POSITION_NED (32) at 20 Hz and EXTENDED_SYS_STATE (245) at 5 Hz: ACK results and
  the measured rates.
- ``params``: PARAM_REQUEST_READ of GUID_OPTIONS and MOT_THST_HOVER; PARAM_SET of
  GUID_OPTIONS to 8 (its echo and a read-back), restored afterwards.
- ``arm_in_land``: LAND, then arm: the ACK result and the STATUSTEXTs about arming that
  follow within 1.5 s (disarmed again, forced, if it did arm).
- ``modes``: DO_SET_MODE to GUIDED, LOITER, STABILIZE, ALT_HOLD, GUIDED_NOGPS, LAND, GUIDED:
  ACK results and the custom_mode of the next HEARTBEAT.
- ``attitude_target``: in GUIDED (disarmed), SET_ATTITUDE_TARGET with type_mask 128, 7, 3,
  0 at 25 Hz, each after LOITER -> GUIDED; whether the vehicle takes it, from what it shows:
  its NAMED_VALUE_INT setpoint counters if it has them (the bundled vehicle), the
  ATTITUDE_TARGET (83) echo, and POSITION_TARGET_LOCAL_NED (85), which ArduCopter sends in
  GUIDED only while it is not flying an attitude target (its "angle" sub-mode).
- ``unknown_command``: the ACK of a command id nobody implements.
- ``command_ack_targets``: the target_system/target_component of every ACK we got.
- ``data_stream``: REQUEST_DATA_STREAM(all, 4 Hz), then the rates of LOCAL_POSITION_NED and
  ATTITUDE_QUATERNION (both at 20 Hz before).

Keys starting with ``_`` are information (raw values, timings) and not compared; rates are
compared as the nearest of a few nominal rates (:func:`rate_class`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil

if __name__ == "__main__" and __package__ in (None, ""):  # run as a script from anywhere
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink import mavutil  # noqa: E402

from offboard.mavlink import modes as _mode_table  # noqa: E402
from offboard.mavlink import px4_events  # noqa: E402
from offboard.mavlink.link import parse_url  # noqa: E402

mavlink = mavutil.mavlink

OWN_SYSID, OWN_COMPID = 255, 190
ARDUCOPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "GUIDED": 4, "LOITER": 5, "LAND": 9, "GUIDED_NOGPS": 20}
MODE_SEQUENCE = ("GUIDED", "LOITER", "STABILIZE", "ALT_HOLD", "GUIDED_NOGPS", "LAND", "GUIDED")
MASKS = (128, 7, 3, 0)
NOMINAL_HZ = (1.0, 2.0, 4.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0)
MAV_MODE_FLAGS = {1: "CUSTOM_MODE_ENABLED", 2: "TEST_ENABLED", 4: "AUTO_ENABLED", 8: "GUIDED_ENABLED",
                  16: "STABILIZE_ENABLED", 32: "HIL_ENABLED", 64: "MANUAL_INPUT_ENABLED", 128: "SAFETY_ARMED"}
UNKNOWN_COMMAND = 31999  # MAV_CMD_USER_5 range end: implemented by neither autopilot
SENT_RPY = (math.radians(10.0), math.radians(-5.0))  # roll, pitch of the attitude sent
SENT_RATES = (0.2, -0.1, 0.05)


class ConformanceError(Exception):
    """The vehicle did not answer at all (no HEARTBEAT)."""


def rate_class(hz: float) -> float:
    """The nearest nominal rate (log scale); 0 below 0.3 Hz."""
    if hz < 0.3:
        return 0.0
    return min(NOMINAL_HZ, key=lambda n: abs(math.log(hz / n)))


def _q_from_rpy(r: float, p: float, y: float) -> list[float]:
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2), math.cos(y / 2),
                              math.sin(y / 2))
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]


def _q_angle_deg(a, b) -> float:
    d = abs(sum(x * y for x, y in zip(a, b)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def _text(m) -> str:
    t = m.text
    if isinstance(t, bytes):
        t = t.decode(errors="replace")
    return t.rstrip("\x00").strip()


class Session:
    """One pymavlink connection; every message read is timestamped and kept by type."""

    def __init__(self, url: str, log: Callable[[str], None]) -> None:
        self.url = url
        self.log = log
        lu = parse_url(url)
        self.conn = mavutil.mavlink_connection(lu.pymavlink(), source_system=OWN_SYSID, source_component=OWN_COMPID)
        self.mav = self.conn.mav
        self.target = (1, 1)
        self.arrivals: dict[str, list[float]] = {}
        self.latest: dict[str, Any] = {}
        self.texts: list[tuple[float, str]] = []
        self.acks: list[Any] = []
        self.heartbeats: list[tuple[float, Any]] = []
        self.named: dict[str, int] = {}
        self.param_values: list[tuple[float, Any]] = []
        self._last_hb_tx = -math.inf
        self._on_tick: Optional[Callable[[float], None]] = None
        self.flavour = "ardupilot"
        self.events = px4_events.EventStream(px4_events.default_metadata())  # PX4's EVENTs as texts
        self.sys_status: list[tuple[float, Any]] = []
        self._chunks: dict[int, list[str]] = {}

    def close(self) -> None:
        self.conn.close()

    def now(self) -> float:
        return time.monotonic()

    def _take(self, m) -> None:
        t = self.now()
        ty = m.get_type()
        if ty == "BAD_DATA":
            return
        if ty == f"UNKNOWN_{px4_events.EVENT_MSG_ID}":  # PX4's EVENT (pymavlink 2.4.50 lacks it)
            buf = bytes(m.data)
            if buf[0] == 0xFD and (buf[5], buf[6]) == self.target:
                hb = self.latest.get("HEARTBEAT")
                r = self.events.take(px4_events.parse_event(buf[10:10 + buf[1]]),
                                     None if hb is None else int(hb.custom_mode))
                if r is not None and not r.hidden:
                    self.texts.append((t, r.text))
            return
        from_target = (m.get_srcSystem(), m.get_srcComponent()) == self.target
        if ty == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.heartbeats.append((t, m))
        if not from_target:
            return
        self.arrivals.setdefault(ty, []).append(t)
        self.latest[ty] = m
        if ty == "STATUSTEXT":
            sid, chunk = int(getattr(m, "id", 0) or 0), int(getattr(m, "chunk_seq", 0) or 0)
            if not sid:
                self.texts.append((t, _text(m)))
                return
            parts = self._chunks.setdefault(sid, [])  # a text in 50-character chunks (PX4): kept once whole
            if chunk == 0:
                parts.clear()
            raw = m.text.decode(errors="replace") if isinstance(m.text, bytes) else m.text
            parts.append(raw.split("\x00", 1)[0])
            if len(parts[-1]) < 50:
                self.texts.append((t, "".join(self._chunks.pop(sid)).strip()))
        elif ty == "COMMAND_ACK":
            self.acks.append(m)
        elif ty == "NAMED_VALUE_INT":
            name = m.name.decode(errors="replace") if isinstance(m.name, bytes) else m.name
            self.named[name.rstrip("\x00")] = int(m.value)
        elif ty == "PARAM_VALUE":
            self.param_values.append((t, m))
        elif ty == "SYS_STATUS":
            self.sys_status.append((t, m))

    def stream_attitude_target(self, mask: int, q_wxyz, rates_rad_s, thrust: float, warmup_s: float,
                               window_s: float) -> tuple[float, float]:
        """SET_ATTITUDE_TARGET at 25 Hz while pumping: ``warmup_s`` first, then a window of
        ``window_s`` whose (start, end) it returns."""
        state = {"next": 0.0}

        def send(now: float) -> None:
            if now >= state["next"]:
                self.mav.set_attitude_target_send(int((now * 1000) % 2**32), self.target[0], self.target[1], mask,
                                                  q_wxyz, *rates_rad_s, thrust)
                state["next"] = now + 0.04

        self._on_tick = send
        try:
            self.pump(warmup_s)
            t0 = self.now()
            self.pump(window_s)
            return t0, self.now()
        finally:
            self._on_tick = None

    def pump(self, seconds: float, until: Optional[Callable[[], bool]] = None) -> bool:
        """Read for ``seconds`` (or until ``until()``), sending our HEARTBEAT at 1 Hz and
        calling the tick hook (setpoint streams) in between."""
        deadline = self.now() + seconds
        while True:
            now = self.now()
            if now - self._last_hb_tx >= 1.0:
                self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self._last_hb_tx = now
            if self._on_tick is not None:
                self._on_tick(now)
            if until is not None and until():
                return True
            if now >= deadline:
                return False
            m = self.conn.recv_match(blocking=True, timeout=min(0.01, max(deadline - now, 0.0)))
            while m is not None:
                self._take(m)
                m = self.conn.recv_match(blocking=False)

    def rate(self, mtype: str, t0: float, t1: float) -> float:
        n = sum(1 for t in self.arrivals.get(mtype, ()) if t0 <= t < t1)
        return n / (t1 - t0) if t1 > t0 else 0.0

    def discover(self, timeout_s: float):
        hb: list = []

        def found() -> bool:
            for _, m in self.heartbeats:
                if m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    hb.append(m)
                    return True
            return False

        if not self.pump(timeout_s, found):
            raise ConformanceError(f"no autopilot HEARTBEAT on {self.url} within {timeout_s:g} s")
        m = hb[0]
        self.target = (m.get_srcSystem(), m.get_srcComponent())
        self.flavour = "px4" if m.autopilot == mavlink.MAV_AUTOPILOT_PX4 else "ardupilot"
        return m

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0) -> Optional[int]:
        """COMMAND_LONG; the result of the ACK for that command from the target (whatever
        its target fields: they are observed), None without one (one re-send halfway)."""
        p = (list(params) + [0.0] * 7)[:7]
        n0 = len(self.acks)
        self.mav.command_long_send(self.target[0], self.target[1], cmd, 0, *p)
        got: list = []

        def acked() -> bool:
            for a in self.acks[n0:]:
                if a.command == cmd:
                    got.append(a)
                    return True
            return False

        if not self.pump(timeout_s / 2, acked):
            self.mav.command_long_send(self.target[0], self.target[1], cmd, 1, *p)
            self.pump(timeout_s / 2, acked)
        return int(got[0].result) if got else None

    def set_interval(self, mid: int, hz: float) -> Optional[int]:
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz if hz > 0 else -1)

    def set_mode(self, name: str) -> Optional[int]:
        if self.flavour == "px4":
            return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                                *_mode_table.do_set_mode_params("px4", name, bool(self.armed())))
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES[name])

    def next_heartbeat(self, after: float, timeout_s: float = 2.5):
        got: list = []

        def seen() -> bool:
            for t, m in self.heartbeats:
                if t > after and (m.get_srcSystem(), m.get_srcComponent()) == self.target:
                    got.append(m)
                    return True
            return False

        self.pump(timeout_s, seen)
        return got[0] if got else None

    def param_read(self, name: str, timeout_s: float = 2.0):
        n0 = len(self.param_values)
        got: list = []

        def seen() -> bool:
            for _, m in self.param_values[n0:]:
                pid = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else m.param_id
                if pid.rstrip("\x00") == name:
                    got.append(m)
                    return True
            return False

        for attempt in range(2):
            self.mav.param_request_read_send(self.target[0], self.target[1], name.encode(), -1)
            if self.pump(timeout_s / 2, seen):
                break
        return got[0] if got else None

    def param_set(self, name: str, value: float, ptype: int, timeout_s: float = 2.0):
        n0 = len(self.param_values)
        got: list = []

        def seen() -> bool:
            for _, m in self.param_values[n0:]:
                pid = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else m.param_id
                if pid.rstrip("\x00") == name:
                    got.append(m)
                    return True
            return False

        self.mav.param_set_send(self.target[0], self.target[1], name.encode(), float(value), ptype)
        self.pump(timeout_s, seen)
        return got[0] if got else None

    def armed(self) -> Optional[bool]:
        hb = self.latest.get("HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


# --- the steps ----------------------------------------------------------------------------------

def _discover(s: Session, timeout_s: float) -> dict:
    hb = s.discover(timeout_s)
    return {"type": int(hb.type), "autopilot": int(hb.autopilot), "base_mode": int(hb.base_mode),
            "base_mode_flags": [n for bit, n in MAV_MODE_FLAGS.items() if hb.base_mode & bit],
            "custom_mode": int(hb.custom_mode), "system_status": int(hb.system_status),
            "mavlink_version": int(hb.mavlink_version),
            "_sysid": s.target[0], "_compid": s.target[1]}


EVENT_TYPES = ("COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE")  # answers and events, not streams


def _unrequested(s: Session) -> dict:
    t0 = s.now()
    s.pump(2.0)
    t1 = s.now()
    types = sorted(k for k, v in s.arrivals.items() if k not in EVENT_TYPES and any(t0 <= t < t1 for t in v))
    return {"types": types, "_rates_hz": {k: round(s.rate(k, t0, t1), 1) for k in types}}


def _intervals(s: Session) -> dict:
    asked = ((30, "ATTITUDE", 20.0), (31, "ATTITUDE_QUATERNION", 20.0), (32, "LOCAL_POSITION_NED", 20.0),
             (245, "EXTENDED_SYS_STATE", 5.0))
    out: dict = {}
    acks = {mid: s.set_interval(mid, hz) for mid, _, hz in asked}
    s.pump(0.5)
    t0 = s.now()
    s.pump(3.0)
    t1 = s.now()
    for mid, name, hz in asked:
        r = s.rate(name, t0, t1)
        out[str(mid)] = {"ack": acks[mid], "requested_hz": hz, "rate_class": rate_class(r), "_measured_hz": round(r, 2)}
    return out


def _params(s: Session) -> dict:
    out: dict = {}
    for name in ("GUID_OPTIONS", "MOT_THST_HOVER"):
        m = s.param_read(name)
        out[name] = ({"present": False} if m is None else
                     {"present": True, "type": int(m.param_type),
                      "value": m.param_value if name == "GUID_OPTIONS" else None,
                      "in_0_1": 0.0 < m.param_value < 1.0 if name == "MOT_THST_HOVER" else None,
                      "_value": m.param_value, "_count": int(m.param_count), "_index": int(m.param_index)})
    g = s.param_read("GUID_OPTIONS")
    if g is None:
        out["set"] = {"done": False}
        return out
    old, ptype = g.param_value, int(g.param_type)
    echo = s.param_set("GUID_OPTIONS", 8.0, ptype)
    back = s.param_read("GUID_OPTIONS")
    restored = s.param_set("GUID_OPTIONS", old, ptype)
    out["set"] = {"done": True, "echo_value": None if echo is None else echo.param_value,
                  "echo_type": None if echo is None else int(echo.param_type),
                  "read_back": None if back is None else back.param_value,
                  "restored": None if restored is None else restored.param_value == old}
    return out


def _arm_in_land(s: Session) -> dict:
    mode_ack = s.set_mode("LAND")
    hb = s.next_heartbeat(s.now())
    n0 = len(s.texts)
    t_send = s.now()
    ack = s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    s.pump(max(0.0, t_send + 1.5 - s.now()))
    hb2 = s.next_heartbeat(s.now())
    armed = None if hb2 is None else bool(hb2.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    if armed:
        s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    texts = [t for _, t in s.texts[n0:] if "ARM" in t.upper()]  # not unrelated news in that window
    return {"mode_ack": mode_ack, "in_land": None if hb is None else int(hb.custom_mode) == ARDUCOPTER_MODES["LAND"],
            "ack": ack, "armed": armed, "statustext": texts,
            "statustext_says_land": any("LAND" in t.upper() for t in texts)}


def _modes(s: Session) -> dict:
    out: dict = {}
    for i, name in enumerate(MODE_SEQUENCE):
        ack = s.set_mode(name)
        hb = s.next_heartbeat(s.now())
        out[f"{i}_{name}"] = {"ack": ack, "custom_mode": None if hb is None else int(hb.custom_mode)}
    return out


def _attitude_target(s: Session) -> dict:
    out: dict = {"ack_83": s.set_interval(83, 10.0), "ack_85": s.set_interval(85, 10.0)}
    att = s.latest.get("ATTITUDE")
    yaw = float(att.yaw) if att is not None else 0.0
    q_sent = _q_from_rpy(SENT_RPY[0], SENT_RPY[1], yaw)
    for mask in MASKS:
        s.set_mode("LOITER")
        s.set_mode("GUIDED")
        s.pump(0.3)
        t0 = s.now()
        s.pump(1.0)
        t1 = s.now()
        named0 = dict(s.named)
        base85 = s.rate("POSITION_TARGET_LOCAL_NED", t0, t1)
        t2, t3 = s.stream_attitude_target(mask, q_sent, SENT_RATES, 0.5, warmup_s=0.5, window_s=1.0)
        s.pump(0.3)  # counters sent soon after a change
        during85 = s.rate("POSITION_TARGET_LOCAL_NED", t2, t3)
        echo = s.latest.get("ATTITUDE_TARGET") if s.rate("ATTITUDE_TARGET", t2, t3) > 0 else None
        d_ok = s.named.get("SP_OK", 0) - named0.get("SP_OK", 0)
        d_rej = sum(v - named0.get(k, 0) for k, v in s.named.items() if k.startswith("REJ_"))
        use_att, rates_used = not mask & 128, [not mask & b for b in (1, 2, 4)]
        echo_q = None if echo is None else _q_angle_deg(list(echo.q), q_sent)
        echo_rates = None if echo is None else max(abs(a - b) for a, b, u in zip(
            (echo.body_roll_rate, echo.body_pitch_rate, echo.body_yaw_rate), SENT_RATES, rates_used) if u) \
            if any(rates_used) else None
        echo_match = echo is not None and ((use_att and echo_q is not None and echo_q < 2.0)
                                           or (not use_att and echo_rates is not None and echo_rates < 0.02))
        if named0 and (d_ok or d_rej):
            taken, evidence = d_ok > 0 and d_rej == 0, "setpoint counters"
        elif echo_match:
            taken, evidence = True, "ATTITUDE_TARGET echo"
        elif base85 > 0:
            taken, evidence = during85 == 0, "POSITION_TARGET_LOCAL_NED"
        else:
            taken, evidence = None, "nothing observable"
        out[str(mask)] = {"taken": taken, "_evidence": evidence, "_echo_q_err_deg": echo_q,
                          "_echo_rate_err": echo_rates, "_echo_mask": None if echo is None else int(echo.type_mask),
                          "_echo_thrust": None if echo is None else round(float(echo.thrust), 3),
                          "_pos_target_hz_before": round(base85, 1), "_pos_target_hz_during": round(during85, 1),
                          "_sp_ok": d_ok, "_rejected": d_rej}
    return out


def _unknown_command(s: Session) -> dict:
    return {"ack": s.command(UNKNOWN_COMMAND)}


def _ack_targets(s: Session) -> dict:
    pairs = sorted({(int(a.target_system), int(a.target_component)) for a in s.acks})
    return {"pairs": [list(p) for p in pairs]}


def _data_stream(s: Session) -> dict:
    s.set_interval(31, 20.0)
    s.set_interval(32, 20.0)
    s.pump(0.5)
    t0 = s.now()
    s.pump(1.5)
    t1 = s.now()
    before = {k: s.rate(k, t0, t1) for k in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")}
    s.mav.request_data_stream_send(s.target[0], s.target[1], mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    s.pump(1.0)
    t2 = s.now()
    s.pump(3.0)
    t3 = s.now()
    out: dict = {}
    for k in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"):
        r = s.rate(k, t2, t3)
        out[k] = {"rate_class_before": rate_class(before[k]), "rate_class_after": rate_class(r),
                  "_before_hz": round(before[k], 2), "_after_hz": round(r, 2)}
    return out


STEPS: tuple[tuple[str, Callable[[Session], dict]], ...] = (
    ("unrequested", _unrequested), ("intervals", _intervals), ("params", _params), ("arm_in_land", _arm_in_land),
    ("modes", _modes), ("attitude_target", _attitude_target), ("unknown_command", _unknown_command),
    ("data_stream", _data_stream), ("command_ack_targets", _ack_targets),
)


def run(url: str, *, discover_timeout_s: float = 15.0, log: Callable[[str], None] = lambda s: None,
        steps: Optional[tuple] = None, before: Optional[Callable[[Session], None]] = None) -> dict:
    """Run every step against the vehicle on ``url``; the observations (``completed`` True
    when every step ran; a step that raised is recorded under ``errors``). ``steps``:
    :data:`STEPS` (ArduPilot's script) unless given (tests/conformance_px4.py has PX4's);
    ``before(session)`` runs after the discovery (e.g. waiting for pre-arm checks)."""
    s = Session(url, log)
    t_start = time.monotonic()
    obs: dict = {"_url": url}
    errors: dict = {}
    try:
        obs["discover"] = _discover(s, discover_timeout_s)
        if before is not None:
            before(s)
        for name, step in (STEPS if steps is None else steps):
            t = time.monotonic()
            try:
                obs[name] = step(s)
            except Exception as exc:  # keep going: the other steps still say something
                errors[name] = f"{type(exc).__name__}: {exc}"
            log(f"{name}: {time.monotonic() - t:.1f} s")
    finally:
        s.close()
    obs["_errors"] = errors
    obs["_wall_s"] = round(time.monotonic() - t_start, 1)
    obs["_texts"] = [t for _, t in s.texts]
    obs["completed"] = not errors
    return obs


def flatten(obs: dict, prefix: str = "") -> dict[str, Any]:
    """Dotted keys of every compared value (keys starting with ``_`` are left out)."""
    out: dict[str, Any] = {}
    for k, v in obs.items():
        if k.startswith("_"):
            continue
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differences(a: dict, b: dict) -> dict[str, tuple[Any, Any]]:
    """Compared keys whose values differ (or that only one side has): key -> (a, b)."""
    fa, fb = flatten(a), flatten(b)
    missing = object()
    out = {}
    for k in sorted(set(fa) | set(fb)):
        va, vb = fa.get(k, missing), fb.get(k, missing)
        if va != vb:
            out[k] = (None if va is missing else va, None if vb is missing else vb)
    return out


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", required=True, help="e.g. udpin://127.0.0.1:14550 (where the vehicle sends)")
    p.add_argument("--json", action="store_true", help="the observations as one JSON object")
    p.add_argument("--against", default=None, metavar="FILE", help="observations (JSON) to list differences from")
    args = p.parse_args(argv)
    try:
        obs = run(args.url, log=lambda m: print(m, file=sys.stderr))
    except ConformanceError as exc:
        print(f"conformance: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(obs))
    else:
        for k, v in flatten(obs).items():
            print(f"{k} = {v}")
    if args.against:
        other = json.loads(Path(args.against).read_text())
        for k, (va, vb) in differences(obs, other).items():
            print(f"differs: {k}: {va!r} here, {vb!r} there")
    return 0 if obs["completed"] else 1


if __name__ == "__main__":
    sys.exit(main())
