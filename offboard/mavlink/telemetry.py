"""Telemetry, sans-I/O: decoded messages in (with the local receive time the caller read
from its own clock), :class:`~offboard.core.types.VehicleState` out. No sockets, no clocks.
Protocol facts used here are in docs/autopilots.md."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable, Optional, Sequence

import numpy as np

from offboard.core.geometry import q_from_euler_rpy, q_rotate
from offboard.core.types import VehicleState
from offboard.mavlink import modes
from offboard.mavlink import px4_events
from offboard.mavlink.codec import AUTOPILOT_COMPID, DEFAULT_COMPID, DEFAULT_SYSID, UNIT_Q_TOL
from offboard.mavlink.codec import DIALECT_MODULE as _mavlink
from offboard.mavlink.modes import Flavour
from offboard.mavlink.url import one_line


_REBOOT_BACKSTEP_S = 1.0  # a vehicle clock going back further than this is a reboot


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
        if abs(n - 1.0) > UNIT_Q_TOL:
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
        self.statustexts.append(StatusText(rx_s, severity, one_line(text.rstrip())))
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
        self.statustexts.append(StatusText(rx_s, r.severity, one_line(r.text), r.name or "?"))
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
