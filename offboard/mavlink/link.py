"""The MAVLink edge of the controller: URLs, a sans-I/O codec, telemetry, a thin transport.

This is the only module of package ``offboard`` that imports pymavlink (docs/architecture.md).
Its four layers, each usable without the next:

- :func:`parse_url` / :class:`LinkUrl`: the link URL in pymavlink's and MAVSDK's spellings.
- :class:`Codec`: bytes in, pymavlink messages out, and encoders that return the bytes of
  one MAVLink 2 frame. No sockets, no clocks.
- :class:`TelemetryAggregator`: decoded messages in (with the local receive time the caller
  read from its own clock), :class:`~offboard.core.types.VehicleState` out. No sockets, no clocks.
- :class:`MavlinkLink`: a pymavlink connection used only to move bytes, plus the blocking
  set-up conversations (discovery, commands with ACK matching, parameters). Its time comes
  from the ``clock`` callable it is given.

Our own identity defaults to sysid 255 / compid 190 (``MAV_COMP_ID_MISSIONPLANNER``), the
usual pair of a ground station or companion program: PX4 and ArduPilot address their
COMMAND_ACKs and PARAM_VALUEs to it, and it cannot collide with the autopilot (1/1).

Protocol facts used here are in docs/autopilots.md.
"""

from __future__ import annotations

import errno
import math
import os
import re
import select
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Callable, Literal, Optional, Sequence, Union

import numpy as np

from offboard.mavlink import modes
from offboard.mavlink import px4_events
from offboard.core.geometry import q_from_euler_rpy, q_rotate
from offboard.mavlink.modes import Flavour
from offboard.mavlink.signing import signing_timestamp
from offboard.core.types import VehicleState

# pymavlink's mavutil picks MAVLink 1 unless this is set before it is first imported.
os.environ.setdefault("MAVLINK20", "1")

try:  # the dialect pymavlink 2.4.x's mavutil uses by default (MAVLINK_DIALECT=all)
    from pymavlink.dialects.v20 import all as _mavlink  # noqa: E402
except ImportError:  # older pymavlink: no 'all' dialect
    from pymavlink.dialects.v20 import ardupilotmega as _mavlink  # type: ignore[no-redef]  # noqa: E402

DIALECT = _mavlink.__name__

DEFAULT_SYSID = 255
DEFAULT_COMPID = _mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
AUTOPILOT_COMPID = _mavlink.MAV_COMP_ID_AUTOPILOT1  # 1

# SET_ATTITUDE_TARGET.type_mask bits (common.xml ATTITUDE_TARGET_TYPEMASK).
IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THROTTLE = 64
IGNORE_ATTITUDE = 128
MASK_RATES_THRUST = IGNORE_ATTITUDE  # 128
MASK_ATTITUDE_THRUST = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE  # 7
MASK_ATTITUDE_THRUST_YAW_RATE = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE  # 3
MASK_ATTITUDE_THRUST_RATES = 0  # attitude, all three body rates as feed-forward, thrust

MAV_CMD_DO_SET_MODE = _mavlink.MAV_CMD_DO_SET_MODE  # 176
MAV_CMD_COMPONENT_ARM_DISARM = _mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # 400
MAV_CMD_SET_MESSAGE_INTERVAL = _mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
MAV_CMD_REQUEST_MESSAGE = _mavlink.MAV_CMD_REQUEST_MESSAGE  # 512
MAV_CMD_GET_MESSAGE_INTERVAL = _mavlink.MAV_CMD_GET_MESSAGE_INTERVAL  # 510
ARM_FORCE_MAGIC = 21196.0
MAV_RESULT_ACCEPTED = _mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = _mavlink.MAV_RESULT_IN_PROGRESS

# ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not climb rate.
GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST = 8

_UNIT_Q_TOL = 1e-3  # |‖q‖ - 1| above which a quaternion is rejected (as ArduPilot does)
_REBOOT_BACKSTEP_S = 1.0  # a vehicle clock going back further than this is a reboot
_WAIT_SLICE_S = 0.05  # longest single select() inside the blocking calls


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class LinkUrlError(ValueError):
    """A link URL that is not one of the accepted forms (one-line message)."""


class LinkError(Exception):
    """The link cannot be opened or used (one-line message)."""


class LinkTimeout(LinkError):
    """Nothing (or not the expected answer) arrived in time (one-line message)."""


class ThrustSemanticsError(ValueError):
    """The vehicle would not read SET_ATTITUDE_TARGET.thrust as a thrust."""


# =========================================================================================
# URLs
# =========================================================================================

UrlKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

_URL_FORMS = (
    "expected udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, tcpin://HOST:PORT, "
    "serial:///dev/PATH:BAUD (or pymavlink's udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
    "/dev/PATH,BAUD)"
)
_HOST_RE = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.\-_]*[A-Za-z0-9])?$")
DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link address. ``host``/``port`` for the network kinds, ``device``/``baud``
    for serial. ``udpin``/``tcpin`` listen on host:port; ``udpout``/``tcp`` send to it."""

    kind: UrlKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def pymavlink(self) -> str:
        """The string for ``mavutil.mavlink_connection``."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    def mavsdk(self) -> str:
        """The string for MAVSDK's ``add_any_connection`` (4.x spellings)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        scheme = "tcpout" if self.kind == "tcp" else self.kind
        return f"{scheme}://{self.host}:{self.port}"

    def __str__(self) -> str:
        """As the user writes it (``tcp://`` for a TCP client, as the URL forms above)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _bad_url(url: str, why: str) -> LinkUrlError:
    return LinkUrlError(_one_line(f"bad URL {url!r}: {why}; {_URL_FORMS}"))


def _parse_port(url: str, text: str) -> int:
    if not text.isdigit():
        raise _bad_url(url, f"port {text!r} is not a number")
    port = int(text)
    if not 1 <= port <= 65535:
        raise _bad_url(url, f"port {port} is outside 1..65535")
    return port


def _parse_host_port(url: str, kind: UrlKind, rest: str) -> LinkUrl:
    if rest.count(":") != 1:
        raise _bad_url(url, "expected HOST:PORT after the scheme (IPv6 is not supported)")
    host, port_text = rest.split(":")
    port = _parse_port(url, port_text)
    if host == "":
        if kind in ("udpout", "tcp"):
            raise _bad_url(url, f"{kind} needs the host to send to")
        host = "0.0.0.0"
    if not _HOST_RE.match(host):
        raise _bad_url(url, f"host {host!r} is not a hostname or IPv4 address")
    if kind in ("udpout", "tcp") and host == "0.0.0.0":
        raise _bad_url(url, f"0.0.0.0 is not an address {kind} can send to")
    return LinkUrl(kind=kind, host=host, port=port)


def _parse_serial(url: str, device: str, baud_text: Optional[str]) -> LinkUrl:
    if not device.startswith("/") or device.endswith("/") or any(c.isspace() for c in device):
        raise _bad_url(url, f"serial device {device!r} is not an absolute path like /dev/ttyACM0")
    baud = DEFAULT_BAUD
    if baud_text is not None:
        if not baud_text.isdigit() or int(baud_text) <= 0:
            raise _bad_url(url, f"baud rate {baud_text!r} is not a positive number")
        baud = int(baud_text)
    return LinkUrl(kind="serial", device=device, baud=baud)


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL in MAVSDK's or pymavlink's spelling; :class:`LinkUrlError` otherwise.

    MAVSDK: ``udpin://HOST:PORT``, ``udp://:PORT`` (= udpin on 0.0.0.0), ``udpout://HOST:PORT``,
    ``tcp://HOST:PORT`` or ``tcpout://``, ``tcpin://HOST:PORT``, ``serial:///dev/X[:BAUD]``.
    pymavlink: ``udpin:HOST:PORT``, ``udp:HOST:PORT`` (= udpin), ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, ``/dev/X[,BAUD]``. A missing listen host means
    0.0.0.0; a missing baud rate means 57600.
    """
    if not isinstance(url, str):
        raise LinkUrlError(_one_line(f"bad URL {url!r}: not a string; {_URL_FORMS}"))
    text = url.strip()
    if not text:
        raise _bad_url(url, "empty")
    if text.startswith("/"):  # pymavlink serial: /dev/ttyACM0[,921600]
        device, _, baud = text.partition(",")
        return _parse_serial(url, device, baud if "," in text else None)
    m = re.match(r"^([A-Za-z]+)(://|:)(.*)$", text)
    if m is None:
        raise _bad_url(url, "no scheme")
    scheme, sep, rest = m.group(1).lower(), m.group(2), m.group(3)
    if sep == "://":
        if scheme == "serial":
            if not rest.startswith("/"):
                raise _bad_url(url, "serial:// needs an absolute device path (serial:///dev/ttyACM0:57600)")
            device, colon, baud = rest.rpartition(":")
            if not colon:
                return _parse_serial(url, rest, None)
            return _parse_serial(url, device, baud)
        kinds: dict[str, UrlKind] = {
            "udpin": "udpin", "udp": "udpin", "udpout": "udpout",
            "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin",
        }
    else:
        kinds = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
    if scheme not in kinds:
        raise _bad_url(url, f"unknown scheme {scheme + sep!r}")
    return _parse_host_port(url, kinds[scheme], rest)


# =========================================================================================
# Codec (sans-I/O)
# =========================================================================================

class _Sink:
    """The file pymavlink's MAVLink.send() writes a packed frame into."""

    def __init__(self) -> None:
        self._frames: list[bytes] = []

    def write(self, buf: Any) -> None:
        self._frames.append(bytes(buf))

    def take(self) -> bytes:
        data = b"".join(self._frames)
        self._frames.clear()
        return data


def _finite(values: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} is not finite: {arr.tolist()}")
    return arr


def _unit_q(q_wxyz: Sequence[float]) -> list[float]:
    q = _finite(q_wxyz, "attitude quaternion")
    if q.shape != (4,):
        raise ValueError(f"attitude quaternion must have 4 components [w, x, y, z], got {q.shape[0]}")
    n = float(np.linalg.norm(q))
    if n < 1e-6:
        raise ValueError("attitude quaternion has zero norm")
    return (q / n).tolist()


def _thrust01(thrust_norm: float) -> float:
    t = float(thrust_norm)
    if not math.isfinite(t):
        raise ValueError(f"thrust {t} is not finite")
    return min(max(t, 0.0), 1.0)


def thrust_field(flavour: Flavour, thrust_norm: float, guid_options_thrust: bool) -> float:
    """The value for SET_ATTITUDE_TARGET.thrust, clipped to 0..1.

    ArduCopter reads that field as a climb rate (0.5 = hold altitude) unless ``GUID_OPTIONS``
    bit 3 (value 8) is set; ``guid_options_thrust`` says that it is known to be set. Without
    it this raises :class:`ThrustSemanticsError` rather than send a thrust as a climb rate.
    PX4 always reads it as normalised thrust (its hover value is ``MPC_THR_HOVER``).
    """
    t = _thrust01(thrust_norm)
    if flavour == "ardupilot":
        if not guid_options_thrust:
            raise ThrustSemanticsError(
                "ArduPilot reads SET_ATTITUDE_TARGET.thrust as climb rate unless GUID_OPTIONS "
                "bit 3 (value 8) is set; set it (GUID_OPTIONS |= 8) before sending thrust"
            )
    elif flavour != "px4":
        raise ValueError(f"unknown autopilot flavour {flavour!r}")
    return t


# Parameter values: PX4 copies the 4 bytes of PARAM_SET/PARAM_VALUE.param_value into an
# integer parameter as they are (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot
# converts the float (PARAM_ENCODE_C_CAST).
_INT_PARAM_FORMATS = {
    _mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    _mavlink.MAV_PARAM_TYPE_INT8: "<b",
    _mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    _mavlink.MAV_PARAM_TYPE_INT16: "<h",
    _mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    _mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
PARAM_TYPE_INT32 = _mavlink.MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = _mavlink.MAV_PARAM_TYPE_REAL32


def param_to_wire(flavour: Flavour, value: float, param_type: int) -> float:
    """The float that carries ``value`` of a parameter of ``param_type`` for this flavour."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if float(value) != int(value):
        raise ValueError(f"parameter of integer type {param_type} cannot take {value}")
    if flavour == "px4":
        raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return struct.unpack("<f", raw)[0]
    return float(int(value))


def param_from_wire(flavour: Flavour, wire: float, param_type: int) -> float:
    """Inverse of :func:`param_to_wire`."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None:
        return float(wire)
    if flavour == "px4":
        raw = struct.pack("<f", wire)[: struct.calcsize(fmt)]
        return float(struct.unpack(fmt, raw)[0])
    return float(wire)


def _param_id(name: str) -> bytes:
    raw = name.encode("ascii")
    if not 1 <= len(raw) <= 16:
        raise ValueError(f"parameter name {name!r} must be 1 to 16 ASCII characters")
    return raw


def _param_name(msg: Any) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


class Codec:
    """MAVLink 2 frames to and from bytes, with our own sysid/compid on every frame sent.

    ``parse`` keeps partial frames between calls; BAD_DATA is dropped and counted in
    ``bad_data``. Every encoder returns the bytes of exactly one frame and advances the
    sequence number.
    """

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID) -> None:
        if not (1 <= sysid <= 255 and 0 <= compid <= 255):
            raise ValueError(f"sysid must be 1..255 and compid 0..255, got {sysid}/{compid}")
        self._sink = _Sink()
        self._tx = _mavlink.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
        self._rx = _mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx.robust_parsing = True
        self.bad_data = 0

    @property
    def sysid(self) -> int:
        return int(self._tx.srcSystem)

    @property
    def compid(self) -> int:
        return int(self._tx.srcComponent)

    @property
    def mavlink(self) -> Any:
        """The underlying pymavlink ``MAVLink`` object used for sending (for signing setup)."""
        return self._tx

    # --- MAVLink 2 signing ---------------------------------------------------------------------

    def enable_signing(self, secret: bytes, link_id: int = 0, initial_timestamp: int = 0,
                       accept_unsigned: bool = False) -> None:
        """Sign every frame sent from now on and check every frame received.

        ``initial_timestamp`` in 10 us units since 2015-01-01 (``offboard.mavlink.signing``). A
        received frame is accepted only with a good signature and a timestamp newer than the
        last one of its stream (link id, sysid, compid): replays are dropped. With
        ``accept_unsigned`` an unsigned (or badly signed) frame is still accepted and counted
        (pymavlink's allow_unsigned_callback semantics); otherwise it becomes BAD_DATA.
        """
        enable_signing(self._tx, self._rx, secret, link_id, initial_timestamp, accept_unsigned)

    @property
    def signing(self) -> bool:
        return self._tx.signing.sign_outgoing

    def advance_signing_clock(self, timestamp: int) -> None:
        """Keep the outgoing signing timestamp at least at ``timestamp`` (wall clock, 10 us
        units): pymavlink only adds 1 per frame, which falls behind real time."""
        sg = self._tx.signing
        if sg.sign_outgoing and timestamp > sg.timestamp:
            sg.timestamp = timestamp

    def signing_counters(self) -> dict:
        return signing_counters(self._rx)

    # --- bytes <-> messages ------------------------------------------------------------------

    def pack(self, msg: Any) -> bytes:
        """Bytes of any pymavlink message object (e.g. from ``codec.mavlink.*_encode``)."""
        self._tx.send(msg)
        return self._sink.take()

    def parse(self, data: bytes) -> list[Any]:
        """Messages completed by ``data`` (possibly none; partial frames are kept). PX4's
        EVENT / CURRENT_EVENT_SEQUENCE (``UNKNOWN_410`` / ``UNKNOWN_411`` to pymavlink
        2.4.50) come out checked as :meth:`_unknown_frame_ok` says."""
        out: list[Any] = []
        msgs = self._rx.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "BAD_DATA" or (isinstance(m, _mavlink.MAVLink_unknown)
                                              and not self._unknown_frame_ok(m)):
                self.bad_data += 1
            else:
                out.append(m)
        return out

    def _unknown_frame_ok(self, m: Any) -> bool:
        """pymavlink checks neither the CRC nor the signature of a message its dialect does
        not have, and leaves its header (source system/component) empty. For the ids whose
        CRC extra :mod:`offboard.mavlink.px4_events` knows (410..413): CRC checked, the signature too
        when signing is on (an unsigned frame then counts as pymavlink counts it), the header
        restored and the payload kept as ``m.payload``. Other unknown ids pass as they are
        (nothing reads them)."""
        buf = bytes(m.data)
        if len(buf) < 12 or buf[0] != 0xFD:
            return True
        mlen, incompat, compat, seq, sysid, compid = buf[1], buf[2], buf[3], buf[4], buf[5], buf[6]
        msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        extra = px4_events.CRC_EXTRA.get(msgid)
        if extra is None:
            return True
        signed = bool(incompat & _mavlink.MAVLINK_IFLAG_SIGNED)
        end = 10 + mlen
        if len(buf) != end + 2 + (_mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0):
            return False
        crc = _mavlink.x25crc(buf[1:end])
        crc.accumulate(bytes([extra]))
        if crc.crc != struct.unpack_from("<H", buf, end)[0]:
            return False
        sg = self._rx.signing
        if sg.secret_key is not None:
            ok = signed and self._rx.check_signature(bytearray(buf), sysid, compid)
            if signed:
                if ok:
                    sg.goodsig_count += 1
                else:
                    sg.badsig_count += 1
            if not ok:
                allow = sg.allow_unsigned_callback is not None and sg.allow_unsigned_callback(self._rx, msgid)
                if allow:
                    sg.unsigned_count += 1
                else:
                    sg.reject_count += 1
                    return False
        m._header = _mavlink.MAVLink_header(msgid, incompat, compat, mlen, seq, sysid, compid)  # noqa: SLF001
        m.payload = buf[10:end]
        return True

    # --- setpoints ---------------------------------------------------------------------------

    def rates_thrust(self, target_sys: int, target_comp: int, time_boot_ms: int,
                     rate_frd_rad_s: Sequence[float], thrust_norm: float) -> bytes:
        """SET_ATTITUDE_TARGET with body rates (FRD, rad/s) and thrust 0..1; type_mask 128."""
        r = _finite(rate_frd_rad_s, "body rate")
        if r.shape != (3,):
            raise ValueError("body rate must have 3 components")
        return self.pack(self._tx.set_attitude_target_encode(
            int(time_boot_ms) & 0xFFFFFFFF, target_sys, target_comp, MASK_RATES_THRUST,
            [1.0, 0.0, 0.0, 0.0], float(r[0]), float(r[1]), float(r[2]), _thrust01(thrust_norm)))

    def attitude_thrust(self, target_sys: int, target_comp: int, time_boot_ms: int,
                        q_wxyz: Sequence[float], thrust_norm: float,
                        yaw_rate_ff: Optional[float] = None,
                        body_rates_ff: Optional[Sequence[float]] = None) -> bytes:
        """SET_ATTITUDE_TARGET with attitude (FRD in NED, [w,x,y,z], normalised) and thrust:
        type_mask 7 (no rates); 3 with ``yaw_rate_ff`` (rad/s) alone (PX4); 0 with
        ``body_rates_ff`` (three body rates, rad/s, FRD) as feed-forward. ArduCopter takes
        only all three rates or none (GCS_MAVLink_Copter.cpp,
        handle_message_set_attitude_target: a partial mask re-initialises GUIDED), so it gets
        7 or 0, never 3."""
        q = _unit_q(q_wxyz)
        rates = [0.0, 0.0, 0.0]
        if body_rates_ff is not None:
            mask, rates = MASK_ATTITUDE_THRUST_RATES, [float(v) for v in _finite(body_rates_ff, "body rates")]
        elif yaw_rate_ff is None:
            mask = MASK_ATTITUDE_THRUST
        else:
            mask, rates[2] = MASK_ATTITUDE_THRUST_YAW_RATE, float(_finite([yaw_rate_ff], "yaw rate")[0])
        return self.pack(self._tx.set_attitude_target_encode(
            int(time_boot_ms) & 0xFFFFFFFF, target_sys, target_comp, mask, q,
            rates[0], rates[1], rates[2], _thrust01(thrust_norm)))

    def position_target(self, target_sys: int, target_comp: int, time_boot_ms: int, pos_ned_m: Sequence[float],
                        vel_ned_m_s: Sequence[float], acc_ned_m_s2: Sequence[float], yaw_rad: float,
                        yaw_rate_rad_s: float) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED (#84) in MAV_FRAME_LOCAL_NED with position, velocity,
        acceleration, yaw and yaw rate all used (type_mask 0): the autopilot's own position
        control flies the reference (the baseline of the ``position`` output)."""
        v = _finite([*pos_ned_m, *vel_ned_m_s, *acc_ned_m_s2, yaw_rad, yaw_rate_rad_s], "position target")
        return self.pack(self._tx.set_position_target_local_ned_encode(
            int(time_boot_ms) & 0xFFFFFFFF, target_sys, target_comp, _mavlink.MAV_FRAME_LOCAL_NED, 0,
            *[float(x) for x in v]))

    def actuator_controls(self, target_sys: int, target_comp: int, time_usec: int,
                          roll: float, pitch: float, yaw: float, thrust: float) -> bytes:
        """SET_ACTUATOR_CONTROL_TARGET group 0: normalised roll/pitch/yaw torque (-1..1,
        clipped) and thrust (0..1, clipped) in controls[0..3], the rest 0. Not accepted by
        PX4 >= 1.14; used by the bundled vehicle's torque loop."""
        torque = np.clip(_finite([roll, pitch, yaw], "normalised torque"), -1.0, 1.0)
        controls = [float(torque[0]), float(torque[1]), float(torque[2]), _thrust01(thrust)] + [0.0] * 4
        return self.pack(self._tx.set_actuator_control_target_encode(
            int(time_usec), 0, target_sys, target_comp, controls))

    # --- commands and housekeeping -------------------------------------------------------------

    def command_long(self, target_sys: int, target_comp: int, command: int,
                     params: Sequence[float] = (), confirmation: int = 0) -> bytes:
        """COMMAND_LONG; ``params`` up to 7 values, the rest 0."""
        p = [float(x) for x in params]
        if len(p) > 7:
            raise ValueError(f"COMMAND_LONG has 7 parameters, got {len(p)}")
        p += [0.0] * (7 - len(p))
        return self.pack(self._tx.command_long_encode(
            target_sys, target_comp, int(command), int(confirmation) & 0xFF, *p))

    def set_message_interval(self, target_sys: int, target_comp: int, msg_id: int,
                             interval_us: float, confirmation: int = 0) -> bytes:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval in us
        (-1 stops the stream, 0 restores the default rate)."""
        return self.command_long(target_sys, target_comp, MAV_CMD_SET_MESSAGE_INTERVAL,
                                 (msg_id, interval_us), confirmation)

    def request_message(self, target_sys: int, target_comp: int, msg_id: int,
                        confirmation: int = 0) -> bytes:
        """MAV_CMD_REQUEST_MESSAGE (512): param1 message id."""
        return self.command_long(target_sys, target_comp, MAV_CMD_REQUEST_MESSAGE, (msg_id,), confirmation)

    def heartbeat(self, mav_type: int = _mavlink.MAV_TYPE_GCS,
                  system_status: int = _mavlink.MAV_STATE_ACTIVE) -> bytes:
        """Our HEARTBEAT: MAV_TYPE_GCS (or MAV_TYPE_ONBOARD_CONTROLLER), MAV_AUTOPILOT_INVALID."""
        return self.pack(self._tx.heartbeat_encode(
            int(mav_type), _mavlink.MAV_AUTOPILOT_INVALID, 0, 0, int(system_status)))

    def param_set(self, target_sys: int, target_comp: int, name: str, wire_value: float,
                  param_type: int) -> bytes:
        """PARAM_SET; ``wire_value`` already encoded for the flavour (:func:`param_to_wire`)."""
        return self.pack(self._tx.param_set_encode(
            target_sys, target_comp, _param_id(name), float(wire_value), int(param_type)))

    def param_request_read(self, target_sys: int, target_comp: int, name: str) -> bytes:
        """PARAM_REQUEST_READ by name (param_index -1)."""
        return self.pack(self._tx.param_request_read_encode(target_sys, target_comp, _param_id(name), -1))


# =========================================================================================
# MAVLink 2 signing (shared with sim_bridge.mavlink_face)
# =========================================================================================

def _strict_check_signature(self: Any, msgbuf: Any, srcSystem: int, srcComponent: int) -> bool:
    """pymavlink's check_signature with the order fixed: the signature is verified before
    the stream's timestamp is recorded. pymavlink 2.4 records the timestamp of any frame
    with a signature block first, so one forged frame with a far-future timestamp would make
    every genuine frame of that stream look like a replay (a denial of service)."""
    import hashlib

    sg = self.signing
    timestamp_buf = msgbuf[-12:-6]
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(timestamp_buf)
    timestamp = tlow + (thigh << 32)
    h = hashlib.new("sha256")
    h.update(sg.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != msgbuf[-6:]:
        return False
    stream_key = (link_id, srcSystem, srcComponent)
    last = sg.stream_timestamps.get(stream_key)
    if last is not None:
        if timestamp <= last:  # a replay or a reordered frame
            return False
    elif timestamp + 6000 * 1000 < sg.timestamp:  # a new stream more than 1 min old
        return False
    sg.stream_timestamps[stream_key] = timestamp
    sg.timestamp = max(sg.timestamp, timestamp)
    return True


def enable_signing(tx: Any, rx: Any, secret: bytes, link_id: int, initial_timestamp: int,
                   accept_unsigned: bool) -> None:
    """Set up signing on a pair of pymavlink ``MAVLink`` objects (sender, parser)."""
    import types

    if not isinstance(secret, (bytes, bytearray)) or len(secret) != 32:
        raise ValueError("a MAVLink 2 signing key is 32 bytes")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"signing link id must be 0..255, got {link_id}")
    for mav in (tx, rx):
        mav.signing.secret_key = bytes(secret)
        mav.signing.link_id = int(link_id)
        mav.signing.timestamp = int(initial_timestamp)
    tx.signing.sign_outgoing = True
    rx.signing.sign_outgoing = False
    rx.signing.allow_unsigned_callback = lambda _mav, _msg_id: bool(accept_unsigned)
    rx.check_signature = types.MethodType(_strict_check_signature, rx)


def signing_counters(rx: Any) -> dict:
    """What the parser did with signatures: good, bad (wrong key, replayed or stale), and
    unsigned frames accepted or rejected."""
    sg = rx.signing
    if sg.secret_key is None:
        return {"enabled": False}
    accepting = sg.allow_unsigned_callback is not None and sg.allow_unsigned_callback(rx, 0)
    bad = int(sg.badsig_count)
    return {"enabled": True, "good": int(sg.goodsig_count), "bad_signature": bad,
            "unsigned_rejected": 0 if accepting else max(int(sg.reject_count) - bad, 0),
            "unsigned_accepted": max(int(sg.unsigned_count) - bad, 0) if accepting else 0}


# =========================================================================================
# Telemetry (sans-I/O)
# =========================================================================================

@dataclass
class TelemetryCounters:
    """What the aggregator did with the messages it was fed."""

    received: int = 0  # every update() call
    accepted: int = 0  # messages from the autopilot of a type it uses, valid
    wrong_source: int = 0  # not from the target sysid/compid (or no target set yet)
    not_for_us: int = 0  # COMMAND_ACKs addressed to someone else
    broadcast_acks: int = 0  # COMMAND_ACKs with target 0/0 (ArduCopter 4.0.x sends them), taken as ours
    non_finite: int = 0
    bad_quaternion: int = 0  # |norm - 1| > 1e-3
    bad_frame: int = 0  # ODOMETRY in a frame we do not use
    out_of_order: int = 0  # vehicle timestamp a little older than the last of its type
    reboots: int = 0  # vehicle timestamp went back by more than 1 s: state reset
    unused: int = 0  # types the aggregator does not look at


@dataclass(frozen=True)
class AttitudeSample:
    t_s: float  # vehicle clock
    rx_s: float  # local receive time given by the caller
    q_wxyz: np.ndarray  # body FRD -> NED, unit
    rate_frd_rad_s: np.ndarray
    source: str  # message type


@dataclass(frozen=True)
class PositionSample:
    t_s: float
    rx_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    source: str


@dataclass(frozen=True)
class HeartbeatSample:
    rx_s: float
    flavour: Flavour
    armed: bool
    custom_mode: int
    mode: str  # offboard.mavlink.modes canonical name
    system_status: int  # MAV_STATE
    mav_type: int


@dataclass(frozen=True)
class LandedSample:
    rx_s: float
    landed_state: int  # MAV_LANDED_STATE: 0 undefined, 1 on ground, 2 in air, 3 takeoff, 4 landing


@dataclass(frozen=True)
class BatterySample:
    rx_s: float
    voltage_v: Optional[float]  # None = not reported
    current_a: Optional[float]
    remaining_pct: Optional[int]


@dataclass(frozen=True)
class AckSample:
    rx_s: float
    command: int
    result: int  # MAV_RESULT
    progress: int


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT, or a PX4 EVENT rendered as text (``offboard.mavlink.px4_events``)."""

    rx_s: float
    severity: int  # MAV_SEVERITY: 0 emergency .. 7 debug
    text: str
    event: str = ""  # for an EVENT: its name in PX4's metadata ("?" when not there)


def ack_is_for(target: tuple[int, int], own: tuple[int, int]) -> bool:
    """A COMMAND_ACK addressed to us, or broadcast (0/0: ArduCopter 4.0.x answers so)."""
    return target == own or target == (0, 0)


STATUSTEXT_KEPT = 32  # the latest STATUSTEXTs the aggregator keeps


# priority of each source (lower wins while it is fresh)
_ATT_PRIORITY = {"ATTITUDE_QUATERNION": 0, "ODOMETRY": 1, "ATTITUDE": 2}
_POS_PRIORITY = {"LOCAL_POSITION_NED": 0, "ODOMETRY": 1}
_LOCAL_FRAMES = (_mavlink.MAV_FRAME_LOCAL_NED, _mavlink.MAV_FRAME_LOCAL_FRD)  # 1, 20
_BODY_FRD = _mavlink.MAV_FRAME_BODY_FRD  # 12


ALIGN_MAX_S = 0.05  # the longest position-to-attitude time offset corrected


def aligned_position(pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, offset_s: float) -> np.ndarray:
    """A position sample moved ``offset_s`` later (bounded to +-ALIGN_MAX_S) at its velocity:
    how the pymavlink and MAVSDK runners put the position at the attitude's time."""
    return pos_ned_m + vel_ned_m_s * min(max(offset_s, -ALIGN_MAX_S), ALIGN_MAX_S)


class TelemetryAggregator:
    """Latest vehicle state from decoded telemetry; never reads a clock.

    Attitude comes from ATTITUDE_QUATERNION, else ODOMETRY, else ATTITUDE (Euler angles);
    position and velocity from LOCAL_POSITION_NED, else ODOMETRY. A lower-priority source
    is used only while the preferred one has not been received for ``fallback_after_s``
    (local receive time). ODOMETRY is used only with ``frame_id`` MAV_FRAME_LOCAL_NED (1) or
    MAV_FRAME_LOCAL_FRD (20, world-fixed with an arbitrary heading: taken as the world frame
    as it is, consistently with its quaternion); its velocity (``child_frame_id``) either in
    that same frame or in MAV_FRAME_BODY_FRD (12, what PX4 sends), then rotated by q.

    PX4's EVENTs (410) land in ``statustexts`` too, rendered with PX4's event metadata
    (``event_metadata``; by default the one :func:`offboard.mavlink.px4_events.default_metadata`
    finds, read at the first PX4 HEARTBEAT, before any flight loop runs), with the
    severity of their external log level; without metadata the text names the event's id.
    The health and arming reports' summary events are counted but not kept as text, and
    an EVENT addressed to another system is ignored.

    Until :meth:`set_target` is called every message counts as ``wrong_source``.
    """

    def __init__(self, target: Optional[tuple[int, int]] = None, *, own_sysid: int = DEFAULT_SYSID,
                 own_compid: int = DEFAULT_COMPID, fallback_after_s: float = 0.5,
                 event_metadata: Optional[px4_events.EventMetadata] = None, load_event_metadata: bool = True) -> None:
        self._target = target
        self._own = (own_sysid, own_compid)
        self._fallback_after_s = float(fallback_after_s)
        self._counters = TelemetryCounters()
        self.event_metadata = event_metadata
        self._load_metadata = load_event_metadata and event_metadata is None
        self._clear()

    def _clear(self) -> None:
        self.attitude: Optional[AttitudeSample] = None
        self.position: Optional[PositionSample] = None
        self.heartbeat: Optional[HeartbeatSample] = None
        self.landed: Optional[LandedSample] = None
        self.battery: Optional[BatterySample] = None
        self.acks: dict[int, AckSample] = {}
        self.statustexts: list[StatusText] = []
        self._last_t: dict[str, float] = {}
        self._event_stream: Optional[px4_events.EventStream] = None
        self._tab_texts = 0  # STATUSTEXTs marked as sent as an EVENT too, not yet matched
        self._chunks: dict[int, list[str]] = {}  # STATUSTEXT id -> chunks so far

    # --- configuration and read-out ---------------------------------------------------------

    def set_target(self, sysid: int, compid: int = AUTOPILOT_COMPID) -> None:
        """The autopilot whose messages count; a change clears the state."""
        if self._target != (sysid, compid):
            self._target = (sysid, compid)
            self._clear()

    @property
    def target(self) -> Optional[tuple[int, int]]:
        return self._target

    @property
    def counters(self) -> TelemetryCounters:
        """A snapshot of the counters."""
        return replace(self._counters)

    @property
    def event_counters(self) -> dict:
        """PX4 EVENTs since the last reset: taken, duplicates dropped, missed (sequence gaps)."""
        return {} if self._event_stream is None else self._event_stream.log.counters()

    @property
    def flavour(self) -> Optional[Flavour]:
        return None if self.heartbeat is None else self.heartbeat.flavour

    @property
    def armed(self) -> Optional[bool]:
        return None if self.heartbeat is None else self.heartbeat.armed

    @property
    def mode(self) -> Optional[str]:
        return None if self.heartbeat is None else self.heartbeat.mode

    def state(self) -> Optional[VehicleState]:
        """The vehicle state, or None until both attitude and position have arrived.
        ``t_s`` is the attitude's vehicle timestamp, and the position is moved to it by
        velocity x (attitude time - position time), up to ``ALIGN_MAX_S``: the two messages
        come at their own phases (taking the newer timestamp made dt alternate between 5 and
        10 ms at 100 Hz, and the position error jitter with it)."""
        att, pos = self.attitude, self.position
        if att is None or pos is None:
            return None
        return VehicleState(
            t_s=att.t_s,
            pos_ned_m=aligned_position(pos.pos_ned_m, pos.vel_ned_m_s, att.t_s - pos.t_s),
            vel_ned_m_s=pos.vel_ned_m_s.copy(),
            q_wxyz=att.q_wxyz.copy(),
            rate_frd_rad_s=att.rate_frd_rad_s.copy(),
        )

    # --- input ------------------------------------------------------------------------------

    def update(self, msg: Any, rx_time_s: float) -> bool:
        """Feed one decoded message; True when it changed what the aggregator holds."""
        c = self._counters
        c.received += 1
        if self._target is None or (msg.get_srcSystem(), msg.get_srcComponent()) != self._target:
            c.wrong_source += 1
            return False
        handler = self._HANDLERS.get(msg.get_type())
        if handler is None:
            c.unused += 1
            return False
        changed = handler(self, msg, float(rx_time_s))
        return changed

    # each handler validates everything first, then checks time, then stores

    def _time_ok(self, mtype: str, t_s: float) -> bool:
        """False for a slightly older sample; resets the state on a big step back (reboot)."""
        last = self._last_t.get(mtype)
        if last is not None and t_s < last:
            if t_s < last - _REBOOT_BACKSTEP_S:
                self._counters.reboots += 1
                hb = self.heartbeat  # untimed and current (sent at once on the reboot's mode change): kept
                self._clear()
                self.heartbeat = hb
            else:
                self._counters.out_of_order += 1
                return False
        self._last_t[mtype] = t_s
        return True

    def _finite(self, values: Sequence[float]) -> Optional[np.ndarray]:
        arr = np.asarray(values, dtype=float)
        if not np.all(np.isfinite(arr)):
            self._counters.non_finite += 1
            return None
        return arr

    def _unit(self, q: np.ndarray) -> Optional[np.ndarray]:
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > _UNIT_Q_TOL:
            self._counters.bad_quaternion += 1
            return None
        return q / n

    def _preferred(self, current: Any, priorities: dict[str, int], source: str, rx_s: float) -> bool:
        if current is None or priorities[source] <= priorities[current.source]:
            return True
        return rx_s - current.rx_s > self._fallback_after_s

    def _on_attitude_quaternion(self, msg: Any, rx_s: float) -> bool:
        v = self._finite([msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        if v is None:
            return False
        q = self._unit(v[:4])
        if q is None:
            return False
        return self._store_attitude("ATTITUDE_QUATERNION", msg.time_boot_ms * 1e-3, rx_s, q, v[4:])

    def _on_attitude(self, msg: Any, rx_s: float) -> bool:
        v = self._finite([msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        if v is None:
            return False
        q = q_from_euler_rpy(float(v[0]), float(v[1]), float(v[2]))
        return self._store_attitude("ATTITUDE", msg.time_boot_ms * 1e-3, rx_s, q, v[3:])

    def _store_attitude(self, source: str, t_s: float, rx_s: float, q: np.ndarray, rate: np.ndarray) -> bool:
        if not self._time_ok(source, t_s):
            return False
        self._counters.accepted += 1
        if not self._preferred(self.attitude, _ATT_PRIORITY, source, rx_s):
            return False
        self.attitude = AttitudeSample(t_s, rx_s, np.array(q, dtype=float), np.array(rate, dtype=float), source)
        return True

    def _on_local_position_ned(self, msg: Any, rx_s: float) -> bool:
        v = self._finite([msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz])
        if v is None:
            return False
        return self._store_position("LOCAL_POSITION_NED", msg.time_boot_ms * 1e-3, rx_s, v[:3], v[3:])

    def _store_position(self, source: str, t_s: float, rx_s: float, pos: np.ndarray, vel: np.ndarray) -> bool:
        if not self._time_ok(source, t_s):
            return False
        self._counters.accepted += 1
        if not self._preferred(self.position, _POS_PRIORITY, source, rx_s):
            return False
        self.position = PositionSample(t_s, rx_s, np.array(pos, dtype=float), np.array(vel, dtype=float), source)
        return True

    def _on_odometry(self, msg: Any, rx_s: float) -> bool:
        if msg.frame_id not in _LOCAL_FRAMES or msg.child_frame_id not in (msg.frame_id, _BODY_FRD):
            self._counters.bad_frame += 1
            return False
        v = self._finite([msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz,
                          msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        if v is None:
            return False
        q = self._unit(v[3:7])
        if q is None:
            return False
        vel = v[7:10]
        if msg.child_frame_id == _BODY_FRD:
            vel = q_rotate(q, vel)
        t_s = msg.time_usec * 1e-6
        if not self._time_ok("ODOMETRY", t_s):
            return False
        self._counters.accepted += 1
        changed = False
        if self._preferred(self.attitude, _ATT_PRIORITY, "ODOMETRY", rx_s):
            self.attitude = AttitudeSample(t_s, rx_s, q, v[10:13].copy(), "ODOMETRY")
            changed = True
        if self._preferred(self.position, _POS_PRIORITY, "ODOMETRY", rx_s):
            self.position = PositionSample(t_s, rx_s, v[0:3].copy(), np.array(vel, dtype=float), "ODOMETRY")
            changed = True
        return changed

    def _on_heartbeat(self, msg: Any, rx_s: float) -> bool:
        flavour = modes.flavour_of_autopilot(msg.autopilot)
        if flavour is None:
            self._counters.unused += 1
            return False
        self._counters.accepted += 1
        hb = HeartbeatSample(
            rx_s=rx_s, flavour=flavour,
            armed=bool(msg.base_mode & _mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(msg.custom_mode), mode=modes.mode_name(flavour, msg.custom_mode),
            system_status=int(msg.system_status), mav_type=int(msg.type))
        old, self.heartbeat = self.heartbeat, hb
        if flavour == "px4":
            self._events()
        return old is None or replace(old, rx_s=rx_s) != hb

    def _on_extended_sys_state(self, msg: Any, rx_s: float) -> bool:
        self._counters.accepted += 1
        old, self.landed = self.landed, LandedSample(rx_s, int(msg.landed_state))
        return old is None or old.landed_state != self.landed.landed_state

    def _on_sys_status(self, msg: Any, rx_s: float) -> bool:
        self._counters.accepted += 1
        v = None if msg.voltage_battery == 0xFFFF else msg.voltage_battery * 1e-3
        i = None if msg.current_battery == -1 else msg.current_battery * 1e-2
        r = None if msg.battery_remaining == -1 else int(msg.battery_remaining)
        old, self.battery = self.battery, BatterySample(rx_s, v, i, r)
        return old is None or replace(old, rx_s=rx_s) != self.battery

    def statustext_since(self, rx_s: float, severity_max: int = 6) -> Optional[str]:
        """The latest STATUSTEXT received at or after ``rx_s`` with severity up to
        ``severity_max`` (6 = INFO), or None: the autopilot's reason for a refusal."""
        for st in reversed(self.statustexts):
            if st.rx_s < rx_s:
                break
            if st.severity <= severity_max:
                return st.text
        return None

    def _on_statustext(self, msg: Any, rx_s: float) -> bool:
        """A STATUSTEXT; one in chunks (``id`` not 0, 50 characters each but the last) is
        kept once whole. PX4 ends a text it also sends as an EVENT with a tab: that one is
        left to the EVENT when the events are rendered from metadata."""
        self._counters.accepted += 1
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        sid, chunk = int(getattr(msg, "id", 0) or 0), int(getattr(msg, "chunk_seq", 0) or 0)
        if sid or chunk:
            for other in [k for k in self._chunks if k != sid]:  # a new text: the others are done
                self._keep_text(rx_s, int(msg.severity), "".join(self._chunks.pop(other)))
            parts = self._chunks.setdefault(sid, [] if chunk == 0 or sid in self._chunks else ["..."])
            if chunk == 0:
                parts.clear()
            parts.append(text)
            if len(text) >= 50:
                return False  # more to come
            text = "".join(self._chunks.pop(sid))
        return self._keep_text(rx_s, int(msg.severity), text)

    def _keep_text(self, rx_s: float, severity: int, text: str) -> bool:
        if text.endswith("\t"):
            if self.flavour == "px4" and self._events().metadata is not None:
                return False
            self._tab_texts = min(self._tab_texts + 1, 8)
        self.statustexts.append(StatusText(rx_s, severity, _one_line(text.rstrip())))
        del self.statustexts[:-STATUSTEXT_KEPT]
        return True

    def _events(self) -> px4_events.EventStream:
        if self._load_metadata:
            self._load_metadata = False
            self.event_metadata = px4_events.default_metadata()
        if self._event_stream is None or self._event_stream.metadata is not self.event_metadata:
            self._event_stream = px4_events.EventStream(self.event_metadata)
        return self._event_stream

    def _on_event(self, msg: Any, rx_s: float) -> bool:
        try:
            if msg.get_type() == "EVENT":  # a pymavlink whose dialect has it
                ev = px4_events.Event(int(msg.id), int(msg.event_time_boot_ms), int(msg.sequence),
                                      int(msg.destination_component), int(msg.destination_system),
                                      int(msg.log_levels), bytes(bytearray(msg.arguments)))
            else:  # UNKNOWN_410: Codec._unknown_frame_ok kept its payload
                ev = px4_events.parse_event(getattr(msg, "payload"))
        except (px4_events.EventError, AttributeError, TypeError, ValueError):
            self._counters.unused += 1
            return False
        if not ev.for_system(*self._own):
            self._counters.not_for_us += 1
            return False
        stream = self._events()
        r = stream.take(ev, None if self.heartbeat is None else self.heartbeat.custom_mode)
        if r is None:
            return False  # a duplicate
        self._counters.accepted += 1
        if r.hidden:
            return False
        if not r.known and self._tab_texts > 0:  # its words came as a STATUSTEXT marked with a tab
            self._tab_texts -= 1
            return False
        self.statustexts.append(StatusText(rx_s, r.severity, _one_line(r.text), r.name or "?"))
        del self.statustexts[:-STATUSTEXT_KEPT]
        return True

    def _on_current_event_sequence(self, msg: Any, rx_s: float) -> bool:
        try:
            seq, flags = ((int(msg.sequence), int(msg.flags)) if msg.get_type() == "CURRENT_EVENT_SEQUENCE"
                          else px4_events.parse_current_sequence(getattr(msg, "payload")))
        except (px4_events.EventError, AttributeError, TypeError, ValueError):
            self._counters.unused += 1
            return False
        self._counters.accepted += 1
        self._events().log.current_sequence(seq, flags)
        return False

    def _on_command_ack(self, msg: Any, rx_s: float) -> bool:
        target = (msg.target_system, msg.target_component)
        if not ack_is_for(target, self._own):
            self._counters.not_for_us += 1
            return False
        if target == (0, 0):
            self._counters.broadcast_acks += 1
        self._counters.accepted += 1
        self.acks[int(msg.command)] = AckSample(rx_s, int(msg.command), int(msg.result), int(msg.progress))
        return True

    _HANDLERS: dict[str, Callable[["TelemetryAggregator", Any, float], bool]] = {
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "ATTITUDE": _on_attitude,
        "LOCAL_POSITION_NED": _on_local_position_ned,
        "ODOMETRY": _on_odometry,
        "HEARTBEAT": _on_heartbeat,
        "EXTENDED_SYS_STATE": _on_extended_sys_state,
        "SYS_STATUS": _on_sys_status,
        "COMMAND_ACK": _on_command_ack,
        "STATUSTEXT": _on_statustext,
        "EVENT": _on_event,
        f"UNKNOWN_{px4_events.EVENT_MSG_ID}": _on_event,
        "CURRENT_EVENT_SEQUENCE": _on_current_event_sequence,
        f"UNKNOWN_{px4_events.CURRENT_EVENT_SEQUENCE_MSG_ID}": _on_current_event_sequence,
    }


# =========================================================================================
# Transport
# =========================================================================================

@dataclass(frozen=True)
class Discovery:
    """The autopilot found by :meth:`MavlinkLink.wait_heartbeat`."""

    sysid: int
    compid: int
    flavour: Flavour
    mav_type: int  # MAV_TYPE of its HEARTBEAT


Message = Any  # a pymavlink MAVLink_message
Clock = Callable[[], float]


class MavlinkLink:
    """A MAVLink connection to one autopilot.

    pymavlink's ``mavlink_connection`` only moves bytes; framing is done by :attr:`codec`
    (always MAVLink 2, whatever dialect mavutil was loaded with). :meth:`poll` and
    :meth:`send` never block. :meth:`wait_heartbeat`, :meth:`command`, :meth:`param_get` and
    :meth:`param_set` are blocking set-up calls: they wait on the socket in slices of at
    most 50 ms until a deadline measured with ``clock`` (which must advance), send our
    HEARTBEAT at ``heartbeat_period_s`` meanwhile, and hand every other message they read
    to ``on_message`` (or, without one, keep it for the next :meth:`poll`).
    """

    def __init__(self, clock: Clock, *, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID,
                 mav_type: int = _mavlink.MAV_TYPE_GCS, on_message: Optional[Callable[[Message], None]] = None,
                 heartbeat_period_s: float = 1.0, pending_max: int = 4096,
                 signing_key: Optional[bytes] = None, signing_link_id: int = 0, accept_unsigned: bool = False,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self.codec = Codec(sysid, compid)
        self._wall_clock = wall_clock
        if signing_key is not None:  # sign everything sent, from the first HEARTBEAT on
            self.codec.enable_signing(signing_key, signing_link_id, signing_timestamp(wall_clock()), accept_unsigned)
        self._mav_type = mav_type
        self.on_message = on_message
        self._hb_period = float(heartbeat_period_s)
        self._pending: deque[Message] = deque(maxlen=pending_max)
        self._conn: Any = None
        self._url: Optional[LinkUrl] = None
        self._t_open = 0.0
        self._last_hb_tx: Optional[float] = None
        self.target: Optional[tuple[int, int]] = None
        self.flavour: Optional[Flavour] = None
        self._param_types: dict[str, int] = {}
        self.last_confirmation = 0  # confirmation field of the last COMMAND_LONG sent
        self.peer: Optional[tuple] = None  # udpin: the autopilot's address once found
        self._last_addr: Optional[tuple] = None
        self._foreign = Codec(sysid, compid)  # parses datagrams from other addresses (not our state)
        if signing_key is not None:  # with signing, only a validly signed impostor counts as a second source
            self._foreign.enable_signing(signing_key, signing_link_id, signing_timestamp(wall_clock()), accept_unsigned)
        self.second_source = 0  # datagrams from another address claiming the target's ids
        self.second_source_addr = ""
        self.foreign_datagrams = 0  # datagrams from other addresses, other ids

    # --- life cycle ---------------------------------------------------------------------------

    @property
    def url(self) -> Optional[LinkUrl]:
        return self._url

    @property
    def is_open(self) -> bool:
        return self._conn is not None

    def open(self, url: Union[str, LinkUrl]) -> None:
        """Open the connection (LinkUrlError for a bad URL, LinkError if it cannot be opened)
        and send one HEARTBEAT, so that a udpout/tcp peer learns where we are."""
        if self._conn is not None:
            raise LinkError(f"link already open on {self._url}")
        lu = url if isinstance(url, LinkUrl) else parse_url(url)
        try:
            if lu.kind == "udpin":
                _probe_udp_port(lu)
            from pymavlink import mavutil  # MAVLINK20 is set above

            ids = dict(source_system=self.codec.sysid, source_component=self.codec.compid)
            if lu.kind == "serial":
                # not through mavlink_connection(): it would take a device path with a ':'
                # for a UDP address and an existing regular file for a log to replay
                conn = mavutil.mavserial(lu.device, baud=lu.baud, autoreconnect=True, **ids)
            else:
                # retries=0: one TCP connect attempt, no sleeping and printing between tries
                conn = mavutil.mavlink_connection(lu.pymavlink(), autoreconnect=True, retries=0, **ids)
        except ImportError as exc:
            raise LinkError(_one_line(
                f"cannot open {lu}: {exc} (serial links need pyserial: pip install pyserial)")) from exc
        except (OSError, ValueError) as exc:
            raise LinkError(_one_line(f"cannot open {lu} ({lu.pymavlink()}): {exc}")) from exc
        except Exception as exc:  # pyserial's SerialException is not an OSError
            raise LinkError(_one_line(f"cannot open {lu} ({lu.pymavlink()}): {type(exc).__name__}: {exc}")) from exc
        self._conn, self._url = conn, lu
        self._t_open = self._clock()
        self._last_hb_tx = None
        self._tick_heartbeat(self._t_open)

    def start_tlog(self, path) -> None:
        """Record every frame sent and received from now on to ``path`` in pymavlink's .tlog
        format (per frame: 8-byte big-endian wall time [us since the epoch], then the frame),
        readable by ``mavutil.mavlink_connection(path)`` and ``mavlogdump.py``."""
        self.stop_tlog()
        try:
            self._tlog = open(path, "wb")
        except OSError as exc:
            raise LinkError(_one_line(f"{path}: cannot write the .tlog ({exc.strerror or exc})")) from None

    def stop_tlog(self) -> None:
        tlog, self._tlog = getattr(self, "_tlog", None), None
        if tlog is not None:
            tlog.close()

    def _tlog_write(self, frame: bytes) -> None:
        tlog = getattr(self, "_tlog", None)
        if tlog is not None:
            tlog.write(struct.pack(">Q", int(self._wall_clock() * 1e6)) + frame)

    def close(self) -> None:
        """Close the connection (and the .tlog); safe to call any number of times."""
        self.stop_tlog()
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:  # closing a dead serial port or socket: nothing to do
                pass

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def time_boot_ms(self) -> int:
        """Milliseconds of ``clock`` since open(), for our setpoints' time_boot_ms."""
        return int((self._clock() - self._t_open) * 1000.0) & 0xFFFFFFFF

    def set_target(self, sysid: int, compid: int = AUTOPILOT_COMPID, flavour: Optional[Flavour] = None) -> None:
        """Address commands to this autopilot (set by :meth:`wait_heartbeat` too)."""
        self.target = (sysid, compid)
        if flavour is not None:
            self.flavour = flavour

    # --- bytes ---------------------------------------------------------------------------------

    def _require_open(self) -> Any:
        if self._conn is None:
            raise LinkError("link is not open")
        return self._conn

    def _require_target(self) -> tuple[int, int]:
        if self.target is None:
            raise LinkError("no autopilot to address: call wait_heartbeat() or set_target() first")
        return self.target

    def send(self, data: Union[bytes, bytearray, Message]) -> None:
        """Send encoded bytes (from :attr:`codec`) or a pymavlink message object."""
        conn = self._require_open()
        buf = bytes(data) if isinstance(data, (bytes, bytearray)) else self.codec.pack(data)
        try:
            conn.write(buf)
        except Exception as exc:
            raise LinkError(_one_line(f"send on {self._url} failed: {exc}")) from exc
        self._tlog_write(buf)
        if self.codec.signing:  # the next frame's signing timestamp follows the wall clock
            self.codec.advance_signing_clock(signing_timestamp(self._wall_clock()))

    def send_heartbeat(self) -> None:
        self.send(self.codec.heartbeat(self._mav_type))

    def _tick_heartbeat(self, now: float) -> None:
        if self._last_hb_tx is None or now - self._last_hb_tx >= self._hb_period:
            self._last_hb_tx = now
            self.send_heartbeat()

    def _recv_udpin(self, conn: Any) -> bytes:
        """One datagram of a udpin link, with its sender pinned: once the autopilot is found
        (:meth:`wait_heartbeat`), datagrams from any other address are not parsed into our
        state and do not redirect our replies (pymavlink would send to every address heard);
        those carrying the target's sysid/compid count in ``second_source``, others in
        ``foreign_datagrams``."""
        try:
            data, addr = conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        if self.peer is not None and addr != self.peer:
            msgs = self._foreign.parse(data)
            if self.target is not None and any((m.get_srcSystem(), m.get_srcComponent()) == self.target for m in msgs):
                self.second_source += 1
                self.second_source_addr = f"{addr[0]}:{addr[1]}"
            else:
                self.foreign_datagrams += 1
            return b"\x00"  # not empty: more may be waiting
        if addr not in conn.clients:
            conn.clients.add(addr)
        conn.clients_last_alive[addr] = time.time()
        self._last_addr = addr
        return data

    def _read(self, max_reads: int) -> list[Message]:
        conn = self._require_open()
        out: list[Message] = []
        udpin = self._url is not None and self._url.kind == "udpin" and hasattr(conn, "port") \
            and hasattr(conn, "clients")
        for _ in range(max_reads):
            try:
                data = self._recv_udpin(conn) if udpin else conn.recv(4096)
            except Exception as exc:
                raise LinkError(_one_line(f"receive on {self._url} failed: {exc}")) from exc
            if not data:
                break
            if data == b"\x00":
                continue
            msgs = self.codec.parse(data if isinstance(data, bytes) else bytes(data, "latin-1"))
            if udpin:
                for m in msgs:
                    m._link_addr = self._last_addr  # noqa: SLF001 - where it came from, for pinning
            if getattr(self, "_tlog", None) is not None:
                for m in msgs:
                    self._tlog_write(bytes(m.get_msgbuf()))
            out.extend(msgs)
        return out

    def pin_peer(self, addr: Optional[tuple]) -> None:
        """Take datagrams (udpin) only from ``addr`` and send only to it."""
        self.peer = addr
        conn = self._conn
        if addr is not None and conn is not None and hasattr(conn, "clients"):
            conn.clients.intersection_update({addr})
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()

    def poll(self, max_msgs: int = 256) -> list[Message]:
        """Messages received so far (at most ``max_msgs``; the rest wait for the next call).
        Never blocks."""
        self._pending.extend(self._read(max_reads=max_msgs))
        n = min(max_msgs, len(self._pending))
        return [self._pending.popleft() for _ in range(n)]

    def _wait(self, seconds: float) -> None:
        """Wait for the socket to become readable, at most ``seconds`` (capped at 50 ms)."""
        conn = self._require_open()
        t = min(max(seconds, 0.0), _WAIT_SLICE_S)
        fd = getattr(conn, "fd", None)
        if fd is None:
            conn.select(t)
            return
        try:
            select.select([fd], [], [], t)
        except (OSError, ValueError):
            pass

    def _converse(self, timeout_s: float, resend: Optional[Callable[[int], None]], resend_count: int,
                  match: Callable[[Message], Optional[Any]]) -> tuple[bool, Any]:
        """Call ``resend(0)``, then read until ``match`` returns something other than None,
        calling ``resend(1..resend_count)`` evenly over ``timeout_s``. Returns (matched, value).
        Every message read goes to ``on_message`` (the matching one too) or, without a
        callback, stays queued for poll() (the matching one is consumed)."""
        timeout_s = max(float(timeout_s), 0.0)
        start = self._clock()
        deadline = start + timeout_s
        interval = timeout_s / (resend_count + 1)
        attempt = 0
        if self.on_message is not None:  # leftovers of an earlier poll(max_msgs)
            while self._pending:
                self.on_message(self._pending.popleft())
        if resend is not None:
            resend(0)
        next_tx = start + interval
        while True:
            for m in self._read(max_reads=256):
                value = match(m)
                if self.on_message is not None:
                    self.on_message(m)
                elif value is None:
                    self._pending.append(m)
                if value is not None:
                    return True, value
            now = self._clock()
            if now >= deadline:
                return False, None
            self._tick_heartbeat(now)
            if resend is not None and attempt < resend_count and now >= next_tx:
                attempt += 1
                resend(attempt)
                next_tx += interval
            self._wait(min(next_tx if attempt < resend_count else deadline, deadline) - now)

    # --- conversations --------------------------------------------------------------------------

    def wait_heartbeat(self, timeout_s: float, sysid: Optional[int] = None) -> Discovery:
        """The first HEARTBEAT from compid 1 of a PX4 or ArduPilot autopilot (optionally of one
        ``sysid``); sets :attr:`target` and :attr:`flavour`. LinkTimeout if none in time."""
        self._require_open()

        def match(m: Message) -> Optional[Discovery]:
            if m.get_type() != "HEARTBEAT" or m.get_srcComponent() != AUTOPILOT_COMPID:
                return None
            flavour = modes.flavour_of_autopilot(m.autopilot)
            if flavour is None or (sysid is not None and m.get_srcSystem() != sysid):
                return None
            found_at[0] = getattr(m, "_link_addr", None)
            return Discovery(m.get_srcSystem(), m.get_srcComponent(), flavour, int(m.type))

        found_at: list[Optional[tuple]] = [None]

        # heartbeats already queued by poll() or an earlier call count too
        d = next((x for x in map(match, list(self._pending)) if x is not None), None)
        if d is None:
            ok, d = self._converse(timeout_s, None, 0, match)
            if not ok:
                raise LinkTimeout(_one_line(
                    f"no autopilot HEARTBEAT (PX4 or ArduPilot, compid 1) on {self._url} "
                    f"within {timeout_s:g} s"))
        self.set_target(d.sysid, d.compid, d.flavour)
        if found_at[0] is not None:
            self.pin_peer(found_at[0])
        return d

    def command(self, cmd_id: int, params: Sequence[float] = (), timeout_s: float = 1.5,
                retries: int = 3) -> int:
        """COMMAND_LONG to the target; its MAV_RESULT.

        Sent once, then re-sent up to ``retries`` times with confirmation 1, 2, ..., evenly
        over ``timeout_s`` (defaults: 4 sends 0.375 s apart). The answer is the COMMAND_ACK
        from the target for ``cmd_id`` whose target_system/target_component are ours; other
        ACKs are ignored (a broadcast one, target 0/0, counts as ours: ArduCopter 4.0.x
        answers so). MAV_RESULT_IN_PROGRESS stops the re-sending and the wait goes on
        for the final result; if none comes in time, IN_PROGRESS is returned. LinkTimeout
        when nothing answers.
        """
        tsys, tcomp = self._require_target()
        own = (self.codec.sysid, self.codec.compid)
        retries = max(int(retries), 0)
        in_progress = [False]

        def resend(confirmation: int) -> None:
            if in_progress[0]:
                return
            self.last_confirmation = confirmation
            self.send(self.codec.command_long(tsys, tcomp, cmd_id, params, confirmation))

        def match(m: Message) -> Optional[int]:
            if (m.get_type() != "COMMAND_ACK" or m.command != cmd_id
                    or (m.get_srcSystem(), m.get_srcComponent()) != (tsys, tcomp)
                    or not ack_is_for((m.target_system, m.target_component), own)):
                return None
            if m.result == MAV_RESULT_IN_PROGRESS:
                in_progress[0] = True
                return None
            return int(m.result)

        ok, result = self._converse(timeout_s, resend, retries, match)
        if ok:
            return result
        if in_progress[0]:
            return int(MAV_RESULT_IN_PROGRESS)
        raise LinkTimeout(_one_line(
            f"no COMMAND_ACK for command {cmd_id} from {tsys}/{tcomp} on {self._url} "
            f"within {timeout_s:g} s ({retries + 1} sends)"))

    def set_message_interval(self, msg_id: int, hz: Optional[float], timeout_s: float = 1.5) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``hz`` > 0 streams at that rate, 0 (or less) stops
        the stream, None restores the autopilot's default. Returns the MAV_RESULT."""
        interval_us = 0.0 if hz is None else (-1.0 if hz <= 0 else 1e6 / float(hz))
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), timeout_s)

    def request_message(self, msg_id: int, timeout_s: float = 1.5) -> int:
        return self.command(MAV_CMD_REQUEST_MESSAGE, (msg_id,), timeout_s)

    def fetch_message(self, cmd_id: int, params: Sequence[float], msg_type: str, timeout_s: float = 1.5,
                      match: Callable[[Message], bool] = lambda m: True) -> Optional[Message]:
        """Send COMMAND_LONG ``cmd_id`` (re-sent twice over ``timeout_s``) and return the first
        ``msg_type`` from the target for which ``match`` holds, or None when none comes (the
        ACK alone does not count). For MAV_CMD_REQUEST_MESSAGE, MAV_CMD_GET_MESSAGE_INTERVAL."""
        tsys, tcomp = self._require_target()

        def resend(confirmation: int) -> None:
            self.send(self.codec.command_long(tsys, tcomp, cmd_id, params, confirmation))

        def found(m: Message) -> Optional[Message]:
            if (m.get_type() == msg_type and (m.get_srcSystem(), m.get_srcComponent()) == (tsys, tcomp)
                    and match(m)):
                return m
            return None

        ok, m = self._converse(timeout_s, resend, 2, found)
        return m if ok else None

    def get_message_interval_us(self, msg_id: int, timeout_s: float = 1.0) -> Optional[int]:
        """The vehicle's current interval for ``msg_id`` (MAV_CMD_GET_MESSAGE_INTERVAL ->
        MESSAGE_INTERVAL: us, -1 not streamed, 0 not available), or None without an answer."""
        m = self.fetch_message(MAV_CMD_GET_MESSAGE_INTERVAL, (msg_id,), "MESSAGE_INTERVAL", timeout_s,
                               lambda m: m.message_id == msg_id)
        return None if m is None else int(m.interval_us)


    def set_mode(self, flavour: Flavour, name: str, armed: bool, timeout_s: float = 1.5) -> int:
        """MAV_CMD_DO_SET_MODE for a mode of offboard.mavlink.modes. Returns the MAV_RESULT."""
        return self.command(MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(flavour, name, armed), timeout_s)

    def arm(self, force: bool = False, timeout_s: float = 1.5) -> int:
        return self.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0, ARM_FORCE_MAGIC if force else 0.0), timeout_s)

    def disarm(self, force: bool = False, timeout_s: float = 1.5) -> int:
        return self.command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, ARM_FORCE_MAGIC if force else 0.0), timeout_s)

    def _param_conversation(self, name: str, timeout_s: float, send: Callable[[], None]) -> tuple[float, int]:
        tsys, tcomp = self._require_target()
        _param_id(name)

        def match(m: Message) -> Optional[tuple[float, int]]:
            if (m.get_type() != "PARAM_VALUE" or (m.get_srcSystem(), m.get_srcComponent()) != (tsys, tcomp)
                    or _param_name(m) != name):
                return None
            return float(m.param_value), int(m.param_type)

        ok, got = self._converse(timeout_s, lambda _attempt: send(), 2, match)
        if not ok:
            raise LinkTimeout(_one_line(f"no PARAM_VALUE for {name} from {tsys}/{tcomp} on {self._url} "
                                        f"within {timeout_s:g} s"))
        self._param_types[name] = got[1]
        return got

    def _param_flavour(self) -> Flavour:
        if self.flavour is None:
            raise LinkError("autopilot flavour unknown: call wait_heartbeat() or set_target(..., flavour=)")
        return self.flavour

    def param_get(self, name: str, timeout_s: float = 1.5) -> float:
        """A parameter's value (integer types decoded for the flavour)."""
        tsys, tcomp = self._require_target()
        flavour = self._param_flavour()
        wire, ptype = self._param_conversation(
            name, timeout_s, lambda: self.send(self.codec.param_request_read(tsys, tcomp, name)))
        return param_from_wire(flavour, wire, ptype)

    def param_set(self, name: str, value: float, timeout_s: float = 1.5,
                  param_type: Optional[int] = None) -> float:
        """Set a parameter and return the value the vehicle echoes. Its type is read from the
        vehicle first unless given or already known. LinkError if the echo differs."""
        tsys, tcomp = self._require_target()
        flavour = self._param_flavour()
        if param_type is None:
            param_type = self._param_types.get(name)
        if param_type is None:
            self.param_get(name, timeout_s)
            param_type = self._param_types[name]
        wire_value = param_to_wire(flavour, value, param_type)
        wire, ptype = self._param_conversation(
            name, timeout_s, lambda: self.send(self.codec.param_set(tsys, tcomp, name, wire_value, param_type)))
        echoed = param_from_wire(flavour, wire, ptype)
        want = param_from_wire(flavour, wire_value, param_type)
        if not math.isclose(echoed, want, rel_tol=1e-6, abs_tol=1e-9):
            raise LinkError(f"PARAM_SET {name}={value} not applied: the vehicle reports {echoed}")
        return echoed


def _probe_udp_port(lu: LinkUrl) -> None:
    """pymavlink binds udpin with SO_REUSEADDR, so a second listener on the same port would
    silently share (and steal) its datagrams; a bind without it fails if the port is taken."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((lu.host, lu.port))
    except OSError as exc:
        raise OSError(f"UDP port {lu.port} on {lu.host} is not available ({exc.strerror or exc})") from exc
    finally:
        probe.close()
