"""The bundled vehicle's MAVLink face: UDP socket, encode/decode, the protocol conversations.

The only module of ``sim_bridge`` that imports pymavlink. pymavlink is used as a codec only
(``MAVLink.parse_buffer`` in, ``MAVLink.send`` into an in-memory sink out); the socket is a
plain UDP socket, so that the face knows every peer it answers and every byte it logs.

Protocol facts (docs/autopilots.md): HEARTBEAT at 1 Hz and at once on every arming or mode
change, ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_PX4`` / ``_ARDUPILOTMEGA``,
``base_mode = CUSTOM_MODE_ENABLED | SAFETY_ARMED``, ``custom_mode`` = the real mode;
COMMAND_ACK to the sender of every COMMAND_LONG / COMMAND_INT addressed to us or broadcast;
telemetry at PX4's onboard-link default rates, each changeable by
``MAV_CMD_SET_MESSAGE_INTERVAL`` (511: param1 message id, param2 interval us, -1 off,
0 default). All timestamps (``time_boot_ms``, ``time_usec``) are the vehicle's own boot
clock, i.e. the simulated time: with ``--speed K`` they advance K times faster than the wall.

ArduPilot flavour (``sim_bridge.autopilots.ardupilot``, which cites the sources): REQUEST_DATA_STREAM
(#66) sets the rate of every message of the stream group asked for (``MAV_DATA_STREAM_ALL``:
every group), overriding earlier SET_MESSAGE_INTERVAL values of those messages, as
``GCS_MAVLINK::handle_request_data_stream``; messages in no group (ATTITUDE_QUATERNION,
ATTITUDE_TARGET, HIGHRES_IMU, ODOMETRY, EXTENDED_SYS_STATE) keep their rate. PX4 has no such
handler and ignores it. The reason of a refused arming goes out as STATUSTEXT right after the
COMMAND_ACK (the real SITL's order: the ACK is sent at once, the text is queued). A PARAM_SET or PARAM_REQUEST_READ of an unknown name gets no answer at all
(``GCS_Param.cpp``). With ``--firmware 4.0.x``: COMMAND_ACKs addressed to 0/0, no
ATTITUDE_QUATERNION, ATTITUDE_TARGET, HIGHRES_IMU or ODOMETRY (SET_MESSAGE_INTERVAL for them is
FAILED with ``"No ap_message for mavlink id (N)"``), AUTOPILOT_VERSION 4.0.x official.

Bundled-vehicle extras (not in PX4 or ArduPilot): rejection counters as NAMED_VALUE_INT
(``REJ_NAN``, ``REJ_QNORM``, ``REJ_TARGET``, ``REJ_MASK``, ``REJ_RATES``, ``REJ_GROUP``,
``REJ_RANGE``, ``REJ_MODE`` (ArduPilot: not in GUIDED), ``REJ_THR`` (ArduPilot: throttle
ignored), ``IGN_ACT`` (ArduPilot: SET_ACTUATOR_CONTROL_TARGET ignored), ``SP_OK``; with a
signing key also ``REJ_NOSIG``, ``REJ_BADSIG``, the latter counting wrong-key, replayed and
stale frames) at 1 Hz and soon after a change, and a STATUSTEXT per transition.

MAVLink 2 signing (``signing_key``): every frame sent is signed; with ``require_signing``
a received frame is handled only if its signature is good and its timestamp is newer than
the last of its stream (link id, sysid, compid), so unsigned, forged and replayed frames
never reach the autopilot. Without ``require_signing`` unsigned frames are still handled
(and counted).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import sys
import traceback
from dataclasses import dataclass
from typing import BinaryIO, Callable, Optional

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink.mavutil import: MAVLink 2

try:
    from pymavlink.dialects.v20 import all as mavlink  # noqa: A004 - pymavlink's default dialect
except ImportError:  # pragma: no cover - older pymavlink
    from pymavlink.dialects.v20 import ardupilotmega as mavlink  # type: ignore[no-redef]

from offboard.mavlink import modes
from offboard.core.geometry import q_rotate, q_conj, q_to_euler_rpy
from sim_bridge.autopilots import px4
from sim_bridge.autopilots.autopilot import (ACCEPTED, DENIED, FAILED, SEVERITY_INFO, UNSUPPORTED, ARM_FORCE_MAGIC, Event,
                                  ParamSpec, StateIn, decode_param_value, encode_param_value)
from sim_bridge.autopilots.vehicle import SimVehicle

EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial, for the flat-earth GLOBAL_POSITION_INT


class FaceError(Exception):
    """The link cannot be opened (one line)."""


@dataclass(frozen=True)
class Home:
    lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_m: float = 488.0  # AMSL


# PX4 onboard-mode default rates [Hz] (docs/autopilots.md "Telemetry"); SYS_STATUS and
# GLOBAL_POSITION_INT as PX4's onboard mode streams them.
DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_TARGET": 10.0,
    "EXTENDED_SYS_STATE": 5.0,
    "SYS_STATUS": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
}
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}

COUNTER_NAMES = {"nonfinite": "REJ_NAN", "non_unit_q": "REJ_QNORM", "wrong_target": "REJ_TARGET",
                 "unsupported_mask": "REJ_MASK", "partial_rates": "REJ_RATES", "bad_group": "REJ_GROUP",
                 "out_of_range": "REJ_RANGE", "not_guided": "REJ_MODE", "throttle_ignored": "REJ_THR",
                 "ignored_actuator": "IGN_ACT"}

# PX4's version reported in AUTOPILOT_VERSION: major << 24 | minor << 16 | patch << 8 | type,
# FIRMWARE_VERSION_TYPE_OFFICIAL = 255 (ArduPilot's comes from sim_bridge.autopilots.ardupilot.Firmware).
# 1.13.3: the last PX4 release that took SET_ACTUATOR_CONTROL_TARGET, which this vehicle takes
# for the paper's torque loop (`fly` refuses the torque output on PX4 1.14 and newer).
_PX4_SW_VERSION = (1 << 24) | (13 << 16) | (3 << 8) | 255


class _Sink:
    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data) -> None:
        self.buf += data

    def take(self) -> bytes:
        out = bytes(self.buf)
        self.buf.clear()
        return out


class TlogWriter:
    """pymavlink's .tlog: per packet an 8-byte big-endian timestamp [us since the Unix epoch],
    then the raw frame. Time is ``epoch_s + t_sim`` (the wall time at boot plus the
    simulated time), so a replay runs on the vehicle's clock."""

    def __init__(self, f: BinaryIO, epoch_s: float):
        self.f = f
        self.epoch_s = epoch_s

    def write(self, t_sim: float, frame: bytes) -> None:
        self.f.write(struct.pack(">Q", int(round((self.epoch_s + t_sim) * 1e6))) + frame)


def parse_vehicle_url(url: str) -> tuple[str, str, int]:
    """(kind, host, port) for the vehicle's link: ``udpout`` or ``udpin`` only.
    Uses ``offboard.mavlink.link.parse_url`` (every spelling the controller takes)."""
    from offboard.mavlink.link import LinkUrlError, parse_url
    try:
        u = parse_url(url)
    except LinkUrlError as exc:
        raise FaceError(str(exc)) from None
    if u.kind not in ("udpin", "udpout"):
        raise FaceError(f"bad URL {url!r}: the bundled vehicle speaks UDP only (udpout://HOST:PORT or udpin://HOST:PORT)")
    return u.kind, u.host, u.port


class MavlinkFace:
    """Sans-clock protocol engine over a UDP socket. Time comes in as ``t`` (simulated)."""

    def __init__(self, vehicle: SimVehicle, url: str = "udpout:127.0.0.1:14540", home: Home = Home(),
                 tlog: Optional[TlogWriter] = None, on_event: Optional[Callable[[Event], None]] = None,
                 signing_key: Optional[bytes] = None, require_signing: bool = False,
                 wall_clock: Optional[Callable[[], float]] = None):
        self.v = vehicle
        self.ap = vehicle.ap
        self.flavour = self.ap.flavour
        self.home = home
        self.tlog = tlog
        self.on_event = on_event
        self.kind, host, port = parse_vehicle_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.kind == "udpin":
                self.sock.bind((host, port))
                self.peers: list[tuple[str, int]] = []
            else:
                self.sock.bind(("127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0", 0))
                self.peers = [(socket.gethostbyname(host), port)]
        except OSError as exc:
            self.sock.close()
            raise FaceError(f"cannot open {url}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.local_addr = self.sock.getsockname()
        self._sink = _Sink()
        self.mav = mavlink.MAVLink(self._sink, srcSystem=self.ap.sysid, srcComponent=self.ap.compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        # MAVLink 2 signing: sign everything sent; with require_signing drop every frame that
        # is unsigned, badly signed or replayed (counted, never handled)
        self.require_signing = bool(require_signing)
        self._wall_clock = wall_clock
        if require_signing and signing_key is None:
            raise FaceError("require_signing needs a signing key")
        if signing_key is not None:
            from offboard.mavlink.link import enable_signing
            from offboard.mavlink.signing import signing_timestamp
            self._signing_ts = signing_timestamp
            enable_signing(self.mav, self.rx, signing_key, 0,
                           signing_timestamp(wall_clock()) if wall_clock is not None else 0,
                           accept_unsigned=not require_signing)
        firmware = getattr(self.ap, "firmware", None)  # ArduPilot flavour only
        self.legacy = firmware is not None and firmware.legacy
        self.no_ap_message = firmware.no_ap_message if firmware is not None else frozenset()
        # PX4 streams its onboard-link defaults from boot; ArduCopter nothing but HEARTBEAT until
        # a ground station asks (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM)
        quiet = self.flavour == "ardupilot"
        self.intervals: dict[int, Optional[float]] = {STREAM_IDS[n]: None if quiet else 1.0 / r
                                                      for n, r in DEFAULT_RATES_HZ.items()
                                                      if STREAM_IDS[n] not in self.no_ap_message}
        self.next_due: dict[int, float] = {mid: 0.0 for mid in self.intervals}
        self.next_heartbeat = 0.0
        self.next_counters = 0.0
        self.counters_dirty = False
        self._shown = (self.ap.armed, self.ap.mode)
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.handler_errors = 0  # a handler raised (a bug): counted in bad too

    # --- transport ----------------------------------------------------------------------

    def close(self) -> None:
        self.sock.close()

    def fileno(self) -> int:
        return self.sock.fileno()

    def signing_counters(self) -> dict:
        from offboard.mavlink.link import signing_counters
        return signing_counters(self.rx)

    def _send(self, t: float, msg) -> None:
        if self._wall_clock is not None and self.mav.signing.sign_outgoing:
            ts = self._signing_ts(self._wall_clock())
            if ts > self.mav.signing.timestamp:
                self.mav.signing.timestamp = ts
        self.mav.send(msg)
        frame = self._sink.take()
        for peer in self.peers:
            try:
                self.sock.sendto(frame, peer)
            except OSError:  # nobody there (ECONNREFUSED from an earlier ICMP), buffer full
                pass
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(t, frame)

    def poll(self, t: float) -> int:
        """Read and handle every datagram waiting on the socket; returns how many messages."""
        n = 0
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:  # e.g. ICMP port unreachable reported on a later call
                return n
            if addr not in self.peers:
                self.peers.append(addr)
                if len(self.peers) > 8:
                    self.peers.pop(1 if self.kind == "udpout" else 0)
            n += self.receive(t, data)

    def receive(self, t: float, data: bytes) -> int:
        """Parse and handle one datagram's bytes (the sans-I/O entry point); returns how many
        messages were handled. Never raises: a bad frame or a failing handler is counted."""
        n = 0
        try:
            msgs = self.rx.parse_buffer(data) or ()
        except Exception:  # robust_parsing turns frame errors into BAD_DATA; anything else: count it
            self.bad += 1
            return 0
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad += 1
                if self.rx.signing.secret_key is not None:
                    self.counters_dirty = True  # maybe a signing rejection: announce soon
                continue
            self.received += 1
            n += 1
            if self.tlog is not None:
                self.tlog.write(t, bytes(msg.get_msgbuf()))
            try:
                self.handle(t, msg)
            except Exception:  # one bad message must not take the vehicle down
                self.bad += 1
                self.handler_errors += 1
                traceback.print_exc(file=sys.stderr)
        return n

    # --- helpers ------------------------------------------------------------------------

    def _state(self) -> StateIn:
        return self.v.state_in()

    def _ack(self, t: float, msg, command: int, result: int) -> None:
        if self.legacy:  # ArduCopter 4.0.x fills only command and result: target 0/0
            self._send(t, self.mav.command_ack_encode(command, result, 0, 0, 0, 0))
            return
        self._send(t, self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.ap.sysid) and target_component in (0, self.ap.compid)

    def statustext(self, t: float, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        if self.flavour != "px4" or len(text) <= 50:
            self._send(t, self.mav.statustext_encode(severity, text[:50].encode()))
            return
        # PX4 (mavlink_messages.cpp MavlinkStreamStatustext): 50-character chunks, one id per text
        self._text_id = (getattr(self, "_text_id", 0) + 1) % 65536
        data = text.encode()
        for k in range(0, len(data), 50):
            self._send(t, self.mav.statustext_encode(severity, data[k:k + 50], self._text_id, k // 50))

    def events(self, t: float, events: list[Event]) -> None:
        """Announce autopilot events: STATUSTEXT for transitions and the autopilot's own texts
        (kind ``text``), counters for rejections; a HEARTBEAT when arming or mode changed."""
        for e in events:
            if e.kind == "text":
                self.statustext(t, e.text, e.data.get("severity", SEVERITY_INFO))
            elif e.kind in ("mode", "arm", "disarm", "failsafe", "landed", "reboot", "fault"):
                sev = mavlink.MAV_SEVERITY_WARNING if e.kind == "failsafe" else mavlink.MAV_SEVERITY_INFO
                # STATUSTEXT carries 50 characters: the short form; the log has the reason
                self.statustext(t, f"mode {e.data['new']}" if e.kind == "mode" else e.text, sev)
            elif e.kind == "reject":
                self.counters_dirty = True
            if self.on_event is not None:
                self.on_event(e)
        self._heartbeat_on_change(t)

    def _heartbeat_on_change(self, t: float) -> None:
        shown = (self.ap.armed, self.ap.mode)
        if shown != self._shown:
            self.heartbeat(t)

    # --- handlers -----------------------------------------------------------------------

    def handle(self, t: float, msg) -> None:
        kind = msg.get_type()
        h = getattr(self, "_on_" + kind, None)
        if h is not None:
            h(t, msg)
        self.events(t, self.v.drain_events())

    def _on_SET_ATTITUDE_TARGET(self, t: float, m) -> None:
        self.ap.on_attitude_target(t, m.target_system, m.target_component, m.type_mask, list(m.q),
                                   (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), m.thrust)

    def _on_SET_ACTUATOR_CONTROL_TARGET(self, t: float, m) -> None:
        self.ap.on_actuator_target(t, m.target_system, m.target_component, m.group_mlx, list(m.controls))

    def _on_MANUAL_CONTROL(self, t: float, m) -> None:
        if self.ap.flavour == "px4":  # a pilot's input (COM_RC_IN_MODE); the sticks are not flown
            self.ap.on_manual_control(t, m.target)

    def _on_REQUEST_DATA_STREAM(self, t: float, m) -> None:
        """ArduPilot: a stream group's rate for each of its messages (sim_bridge.autopilots.ardupilot)."""
        if self.flavour != "ardupilot" or not self._for_us(m.target_system, m.target_component):
            return
        from sim_bridge.autopilots.ardupilot_fw import request_data_stream
        change = request_data_stream(m.req_stream_id, m.req_message_rate, m.start_stop)
        if change is None:
            return
        for name, interval in change.items():
            mid = STREAM_IDS[name]
            if mid in self.intervals:
                self.intervals[mid] = interval
                self.next_due[mid] = t
        self.ap._event(t, "command", f"REQUEST_DATA_STREAM {m.req_stream_id} at {m.req_message_rate} Hz "
                       f"(start_stop {m.start_stop}): {', '.join(change) or 'nothing here'}",
                       stream=m.req_stream_id, rate_hz=m.req_message_rate, start_stop=m.start_stop)

    def _on_TIMESYNC(self, t: float, m) -> None:
        if m.tc1 == 0:  # a request: answer with our clock in tc1 and their ts1 echoed
            self._send(t, self.mav.timesync_encode(int(t * 1e9), m.ts1))

    def _on_SET_MODE(self, t: float, m) -> None:  # deprecated #11, still sent by some tools
        if m.target_system == self.ap.sysid:
            mode = modes.mode_from_do_set_mode(self.flavour, m.base_mode, *self._custom_to_params(m.custom_mode))
            self.ap.cmd_set_mode(t, mode, self._state())

    def _custom_to_params(self, custom_mode: int) -> tuple[float, float]:
        if self.flavour == "px4":
            main, sub = modes.px4_main_sub(custom_mode)
            return float(main), float(sub)
        return float(custom_mode), 0.0

    def _on_COMMAND_LONG(self, t: float, m) -> None:
        if self._for_us(m.target_system, m.target_component):
            self._command(t, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _on_COMMAND_INT(self, t: float, m) -> None:
        if self._for_us(m.target_system, m.target_component):
            self._command(t, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z))

    def _command(self, t: float, m, cmd: int, raw: tuple) -> None:
        try:
            self._command_inner(t, m, cmd, raw)
        except Exception:  # a bug or an odd parameter: still answer, FAILED, and say why on stderr
            traceback.print_exc(file=sys.stderr)
            self._ack(t, m, cmd, FAILED)

    def _command_inner(self, t: float, m, cmd: int, raw: tuple) -> None:
        # MAVSDK (and the MAVLink command protocol) send NaN for "unused" parameters.
        p = tuple(x if math.isfinite(x) else 0.0 for x in raw)
        st = self._state()
        ap = self.ap
        after: Optional[Callable[[], None]] = None
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p[1])) == ARM_FORCE_MAGIC
            result, why = ap.cmd_arm(t, p[0] >= 0.5, force, st)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = modes.mode_from_do_set_mode(self.flavour, p[0], p[1], p[2])
            result, why = ap.cmd_set_mode(t, mode, st)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, why = self._set_interval(t, int(p[0]), p[1])
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            result, why = ACCEPTED, ""
            iv = self.intervals.get(mid)
            after = lambda: self._send(t, self.mav.message_interval_encode(mid, -1 if iv is None else int(iv * 1e6)))  # noqa: E731
            if mid not in self.intervals:
                after = lambda: self._send(t, self.mav.message_interval_encode(mid, 0))  # noqa: E731
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if self._can_send_once(mid):
                result, why = ACCEPTED, ""
                after = lambda: self._send_once(t, mid)  # noqa: E731
            else:
                result, why = DENIED, f"message {mid} not available"
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, why = ACCEPTED, ""
            after = lambda: self._send(t, self._home_msg(t))  # noqa: E731
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, why = ACCEPTED, ""
            after = lambda: self._send(t, self._version_msg())  # noqa: E731
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = raw[6]  # NaN: the default takeoff altitude
            if self.flavour == "px4" and math.isfinite(alt):  # PX4: param7 is AMSL
                alt = alt - self.home.alt_m
            result, why = ap.cmd_takeoff(t, alt, st)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            result, why = ap.cmd_land(t, st)
        else:
            result, why = UNSUPPORTED, f"command {cmd} not supported"
        self._ack(t, m, cmd, result)
        # the autopilot's texts (ArduCopter's "Arm: LAND mode not armable") right after the ACK,
        # as the real SITL sends them (queued STATUSTEXT, immediate COMMAND_ACK)
        self.events(t, self.v.drain_events())
        if result != ACCEPTED and why:
            ap._event(t, "command", f"command {cmd} result {result}: {why}", command=cmd, result=result)
        if after is not None:
            after()

    def _set_interval(self, t: float, mid: int, interval_us: float) -> tuple[int, str]:
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return DENIED, "HEARTBEAT stays at 1 Hz"
        if mid in self.no_ap_message:  # ArduCopter 4.0.x: set_mavlink_message_id_interval finds no ap_message
            self.ap._event(t, "text", f"No ap_message for mavlink id ({mid})", severity=SEVERITY_INFO)
            return FAILED, f"message {mid}: no ap_message in this firmware"
        if mid not in self.intervals:
            return DENIED, f"message {mid} is not streamed"
        if interval_us < 0:
            self.intervals[mid] = None
        elif interval_us == 0:
            self.intervals[mid] = 1.0 / DEFAULT_RATES_HZ[STREAM_NAMES[mid]]
        else:
            self.intervals[mid] = interval_us * 1e-6
        self.next_due[mid] = t
        self.ap._event(t, "command", f"interval {STREAM_NAMES[mid]} = {self.intervals[mid]}", message=mid,
                       interval_s=self.intervals[mid])
        return ACCEPTED, ""

    # --- parameters ---------------------------------------------------------------------

    def _param_msg(self, spec: ParamSpec):
        table = self.ap.params
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if spec.kind == "int" else mavlink.MAV_PARAM_TYPE_REAL32
        return self.mav.param_value_encode(spec.name.encode(), encode_param_value(self.flavour, spec, table[spec.name]),
                                           ptype, len(table.names), table.index(spec.name))

    def _on_PARAM_REQUEST_LIST(self, t: float, m) -> None:
        if self._for_us(m.target_system, m.target_component):
            for name in self.ap.params.names:
                self._send(t, self._param_msg(self.ap.params.specs[name]))

    def _param_name(self, m) -> Optional[str]:
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        return pid.rstrip("\x00")

    def _on_PARAM_REQUEST_READ(self, t: float, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        names = self.ap.params.names
        name = names[m.param_index] if 0 <= m.param_index < len(names) else self._param_name(m)
        spec = self.ap.params.specs.get(name)
        if spec is not None:
            self._send(t, self._param_msg(spec))

    def _on_PARAM_SET(self, t: float, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        name = self._param_name(m)
        spec = self.ap.params.specs.get(name)
        if spec is None:  # ArduPilot says nothing (GCS_Param.cpp handle_param_set)
            if self.flavour == "px4":
                self.statustext(t, f"unknown parameter {name}", mavlink.MAV_SEVERITY_WARNING)
            return
        ok, why = self.ap.param_set(t, name, decode_param_value(self.flavour, spec, m.param_value))
        if not ok:
            self.statustext(t, why, mavlink.MAV_SEVERITY_WARNING)
        self._send(t, self._param_msg(spec))  # the value now in force, accepted or not

    # --- messages -----------------------------------------------------------------------

    def heartbeat(self, t: float) -> None:
        ap = self.ap
        base = modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (modes.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        if self.flavour == "ardupilot":  # GCS_MAVLINK_Copter::base_mode: stabilize and manual input always,
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if ap.mode in ("GUIDED", "LOITER", "LAND", "RTL"):  # guided while its position controller runs
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.flavour == "px4":
            base |= px4.base_mode_flags(ap.mode)
        status = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        self._send(t, self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, modes.mav_autopilot_of(self.flavour),
                                                base, ap.custom_mode, status))
        self._shown = (ap.armed, ap.mode)

    def _send_counters(self, t: float) -> None:
        ms = int(t * 1000)
        for key, name in COUNTER_NAMES.items():
            self._send(t, self.mav.named_value_int_encode(ms, name.encode(), self.ap.counters[key]))
        self._send(t, self.mav.named_value_int_encode(ms, b"SP_OK", self.ap.accepted))
        if self.rx.signing.secret_key is not None:
            sc = self.signing_counters()
            self._send(t, self.mav.named_value_int_encode(ms, b"REJ_NOSIG", sc["unsigned_rejected"]))
            self._send(t, self.mav.named_value_int_encode(ms, b"REJ_BADSIG", sc["bad_signature"]))
        self.counters_dirty = False

    def _can_send_once(self, mid: int) -> bool:
        return mid in self.intervals or mid in (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                                                mavlink.MAVLINK_MSG_ID_HEARTBEAT)

    def _send_once(self, t: float, mid: int) -> None:
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(t, self._version_msg())
        elif mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self._send(t, self._home_msg(t))
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.heartbeat(t)
        else:
            self._send(t, self._stream_msg(t, mid))

    def _version_msg(self):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.flavour == "px4"
                   else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST))
        sw = _PX4_SW_VERSION if self.flavour == "px4" else self.ap.firmware.sw_version
        uid = 0x5349_4D00_0000_0000 | (self.ap.sysid << 8) | self.ap.compid  # "SIM" + ids
        return self.mav.autopilot_version_encode(caps, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)

    def _home_msg(self, t: float):
        h = self.home
        return self.mav.home_position_encode(int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                                             int(round(h.alt_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                             0.0, 0.0, 0.0, int(t * 1e6))

    def _stream_msg(self, t: float, mid: int):
        v, mav = self.v, self.mav
        x = v.plant.x
        pos, vel, q, w = x[0:3], x[3:6], np.array(x[6:10]), x[10:13]
        tb = t - v.boot_t0  # the boot clock: starts again at 0 after a (simulated) reboot
        ms = int(tb * 1000)
        us = int(tb * 1e6)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = q_to_euler_rpy(q)
            return mav.attitude_encode(ms, r, p, y, w[0], w[1], w[2])
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mav.attitude_quaternion_encode(ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(ms, *pos, *vel)
        if mid == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            # common.xml: velocity in child_frame_id (here body FRD), pose in frame_id (local NED)
            v_body = q_rotate(q_conj(q), np.array(vel))
            cov = [math.nan] + [0.0] * 20
            return mav.odometry_encode(us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, *pos, list(q),
                                       *v_body, w[0], w[1], w[2], cov, cov, 0, 0, 100)
        if mid == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
            f_body = q_rotate(q_conj(q), v.acc_ned_m_s2 - np.array([0.0, 0.0, v.cfg.gravity_m_s2]))
            mag = q_rotate(q_conj(q), np.array([0.21, 0.015, 0.43]))  # gauss, NED field near Zurich
            alt = self.home.alt_m - pos[2]
            press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588  # ISA [hPa]
            return mav.highres_imu_encode(us, *f_body, *w, *mag, press, 0.0, alt, 20.0, 0x1FFF)
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            s = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                 | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                 | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                 | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            health = s
            if self.ap.flavour == "px4" and not self.ap.armed and self.ap.can_arm(t, self._state()):
                health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK  # PX4: in health only, when it would arm now
            return mav.sys_status_encode(s, s, health, 0, 16800, -1, 100, 0, 0, 0, 0, 0, 0)
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state())
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            h = self.home
            lat = h.lat_deg + math.degrees(pos[0] / EARTH_RADIUS_M)
            lon = h.lon_deg + math.degrees(pos[1] / (EARTH_RADIUS_M * math.cos(math.radians(h.lat_deg))))
            hdg = int(round(math.degrees(q_to_euler_rpy(q)[2]) * 100.0)) % 36000
            return mav.global_position_int_encode(ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                  int(round((h.alt_m - pos[2]) * 1000)), int(round(-pos[2] * 1000)),
                                                  *(int(round(c * 100)) for c in vel), hdg)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            ap = self.ap
            tq = ap.target_q
            return mav.attitude_target_encode(ms, ap.target_mask, [float(c) for c in tq], *map(float, ap.target_rate),
                                              float(ap.target_thrust_norm))
        raise KeyError(mid)

    def tick(self, t: float) -> None:
        """Send whatever is due at simulated time t (called after every physics step)."""
        if t >= self.next_heartbeat:
            self.heartbeat(t)
            self.next_heartbeat += 1.0
            if self.next_heartbeat <= t:
                self.next_heartbeat = t + 1.0
        if t >= self.next_counters or (self.counters_dirty and t >= self.next_counters - 0.9):
            self._send_counters(t)
            self.next_counters = t + 1.0
        eps = 1e-9
        for mid, iv in self.intervals.items():
            if iv is None or t + eps < self.next_due[mid]:
                continue
            self._send(t, self._stream_msg(t, mid))
            nd = self.next_due[mid] + iv
            self.next_due[mid] = nd if nd > t else t + iv  # keep the grid; skip if far behind
