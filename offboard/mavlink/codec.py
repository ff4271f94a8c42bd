"""The sans-I/O MAVLink 2 codec: bytes in, pymavlink messages out, and encoders that return the
bytes of one frame (no sockets, no clocks); thrust and parameter wire formats of PX4 and
ArduPilot; MAVLink 2 signing of a pair of pymavlink ``MAVLink`` objects.

This and :mod:`offboard.mavlink.transport` are the modules of package ``offboard`` that
import pymavlink (docs/architecture.md). Protocol facts used here are in docs/autopilots.md.
"""

from __future__ import annotations

import math
import os
import struct
from typing import Any, Optional, Sequence

import numpy as np

from offboard.mavlink import px4_events
from offboard.mavlink.modes import Flavour


# pymavlink's mavutil picks MAVLink 1 unless this is set before it is first imported.
os.environ.setdefault("MAVLINK20", "1")

try:  # the dialect pymavlink 2.4.x's mavutil uses by default (MAVLINK_DIALECT=all)
    from pymavlink.dialects.v20 import all as _mavlink  # noqa: E402
except ImportError:  # older pymavlink: no 'all' dialect
    from pymavlink.dialects.v20 import ardupilotmega as _mavlink  # type: ignore[no-redef]  # noqa: E402

DIALECT_MODULE = _mavlink  # the pymavlink dialect module the codec encodes with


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

UNIT_Q_TOL = 1e-3  # |‖q‖ - 1| above which a quaternion is rejected (as ArduPilot does)


class ThrustSemanticsError(ValueError):
    """The vehicle would not read SET_ATTITUDE_TARGET.thrust as a thrust."""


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


def finite(values: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} is not finite: {arr.tolist()}")
    return arr


def _unit_q(q_wxyz: Sequence[float]) -> list[float]:
    q = finite(q_wxyz, "attitude quaternion")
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


def param_id(name: str) -> bytes:
    raw = name.encode("ascii")
    if not 1 <= len(raw) <= 16:
        raise ValueError(f"parameter name {name!r} must be 1 to 16 ASCII characters")
    return raw


def param_name(msg: Any) -> str:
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
        r = finite(rate_frd_rad_s, "body rate")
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
            mask, rates = MASK_ATTITUDE_THRUST_RATES, [float(v) for v in finite(body_rates_ff, "body rates")]
        elif yaw_rate_ff is None:
            mask = MASK_ATTITUDE_THRUST
        else:
            mask, rates[2] = MASK_ATTITUDE_THRUST_YAW_RATE, float(finite([yaw_rate_ff], "yaw rate")[0])
        return self.pack(self._tx.set_attitude_target_encode(
            int(time_boot_ms) & 0xFFFFFFFF, target_sys, target_comp, mask, q,
            rates[0], rates[1], rates[2], _thrust01(thrust_norm)))

    def position_target(self, target_sys: int, target_comp: int, time_boot_ms: int, pos_ned_m: Sequence[float],
                        vel_ned_m_s: Sequence[float], acc_ned_m_s2: Sequence[float], yaw_rad: float,
                        yaw_rate_rad_s: float) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED (#84) in MAV_FRAME_LOCAL_NED with position, velocity,
        acceleration, yaw and yaw rate all used (type_mask 0): the autopilot's own position
        control flies the reference (the baseline of the ``position`` output)."""
        v = finite([*pos_ned_m, *vel_ned_m_s, *acc_ned_m_s2, yaw_rad, yaw_rate_rad_s], "position target")
        return self.pack(self._tx.set_position_target_local_ned_encode(
            int(time_boot_ms) & 0xFFFFFFFF, target_sys, target_comp, _mavlink.MAV_FRAME_LOCAL_NED, 0,
            *[float(x) for x in v]))

    def actuator_controls(self, target_sys: int, target_comp: int, time_usec: int,
                          roll: float, pitch: float, yaw: float, thrust: float) -> bytes:
        """SET_ACTUATOR_CONTROL_TARGET group 0: normalised roll/pitch/yaw torque (-1..1,
        clipped) and thrust (0..1, clipped) in controls[0..3], the rest 0. Not accepted by
        PX4 >= 1.14; used by the bundled vehicle's torque loop."""
        torque = np.clip(finite([roll, pitch, yaw], "normalised torque"), -1.0, 1.0)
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
            target_sys, target_comp, param_id(name), float(wire_value), int(param_type)))

    def param_request_read(self, target_sys: int, target_comp: int, name: str) -> bytes:
        """PARAM_REQUEST_READ by name (param_index -1)."""
        return self.pack(self._tx.param_request_read_encode(target_sys, target_comp, param_id(name), -1))


# =========================================================================================
# MAVLink 2 signing (shared with sim_bridge.faces.mavlink_face)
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
