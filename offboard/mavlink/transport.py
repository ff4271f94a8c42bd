"""The transport: a pymavlink connection used only to move bytes, plus the blocking set-up
conversations (discovery, commands with ACK matching, parameters). Its time comes from
the ``clock`` callable it is given.

Our own identity defaults to sysid 255 / compid 190 (``MAV_COMP_ID_MISSIONPLANNER``), the
usual pair of a ground station or companion program: PX4 and ArduPilot address their
COMMAND_ACKs and PARAM_VALUEs to it, and it cannot collide with the autopilot (1/1).
"""

from __future__ import annotations

import errno
import math
import select
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence, Union

from offboard.mavlink import modes
from offboard.mavlink.codec import (ARM_FORCE_MAGIC, AUTOPILOT_COMPID, Codec, DEFAULT_COMPID, DEFAULT_SYSID,
                                    MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE,
                                    MAV_CMD_GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE,
                                    MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_IN_PROGRESS, param_id, param_name,
                                    param_from_wire, param_to_wire)
from offboard.mavlink.codec import DIALECT_MODULE as _mavlink
from offboard.mavlink.modes import Flavour
from offboard.mavlink.signing import signing_timestamp
from offboard.mavlink.telemetry import ack_is_for
from offboard.mavlink.url import LinkUrl, one_line, parse_url


_WAIT_SLICE_S = 0.05  # longest single select() inside the blocking calls


class LinkError(Exception):
    """The link cannot be opened or used (one-line message)."""


class LinkTimeout(LinkError):
    """Nothing (or not the expected answer) arrived in time (one-line message)."""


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
            raise LinkError(one_line(
                f"cannot open {lu}: {exc} (serial links need pyserial: pip install pyserial)")) from exc
        except (OSError, ValueError) as exc:
            raise LinkError(one_line(f"cannot open {lu} ({lu.pymavlink()}): {exc}")) from exc
        except Exception as exc:  # pyserial's SerialException is not an OSError
            raise LinkError(one_line(f"cannot open {lu} ({lu.pymavlink()}): {type(exc).__name__}: {exc}")) from exc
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
            raise LinkError(one_line(f"{path}: cannot write the .tlog ({exc.strerror or exc})")) from None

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
            raise LinkError(one_line(f"send on {self._url} failed: {exc}")) from exc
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
                raise LinkError(one_line(f"receive on {self._url} failed: {exc}")) from exc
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
                raise LinkTimeout(one_line(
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
        raise LinkTimeout(one_line(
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
        param_id(name)

        def match(m: Message) -> Optional[tuple[float, int]]:
            if (m.get_type() != "PARAM_VALUE" or (m.get_srcSystem(), m.get_srcComponent()) != (tsys, tcomp)
                    or param_name(m) != name):
                return None
            return float(m.param_value), int(m.param_type)

        ok, got = self._converse(timeout_s, lambda _attempt: send(), 2, match)
        if not ok:
            raise LinkTimeout(one_line(f"no PARAM_VALUE for {name} from {tsys}/{tcomp} on {self._url} "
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
