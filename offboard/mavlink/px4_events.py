"""PX4's events (MAVLink EVENT, CURRENT_EVENT_SEQUENCE) decoded and rendered as text (pure:
no pymavlink, no sockets, no clocks).

PX4 (v1.13 on) says why it refuses or what its failsafe does in EVENT messages (410), not
STATUSTEXT: on its offboard link an arming refusal is COMMAND_ACK 400 result 1 plus the
event "Arming denied: Resolve system health failures first" and the failing checks, and an
offboard loss is "Failsafe activated: switching to RTL". pymavlink 2.4.50's dialects lack
these messages, so :mod:`offboard.mavlink.link` takes their payload bytes from the raw frame and
hands them here.

The wire format (common.xml):

- EVENT (410), 53 bytes: ``id`` uint32, ``event_time_boot_ms`` uint32, ``sequence`` uint16,
  ``destination_component`` uint8, ``destination_system`` uint8, ``log_levels`` uint8 (low
  nibble: the external log level, high nibble: the internal one), ``arguments`` uint8[40].
  CRC extra 160. MAVLink 2 trims trailing zero bytes (:func:`parse_event` pads them back).
- CURRENT_EVENT_SEQUENCE (411), 3 bytes: ``sequence`` uint16 (the latest sent), ``flags``
  uint8 (1: the sequence was reset, e.g. a reboot). CRC extra 106. PX4 sends it every few s.
- REQUEST_EVENT (412, CRC extra 33) and RESPONSE_EVENT_ERROR (413, CRC extra 77) re-send
  lost events; not used here (a lost event is simply not shown).

``id >> 24`` is the component (namespace) id: 0 = "common", 1 = "px4"; ``id & 0xFFFFFF``
the event's key in that component of the firmware's metadata, ``etc/extras/all_events.json.xz``
of a PX4 build (nothing of it is copied here: :func:`default_metadata_path` finds the file
in the PX4 SITL's firmware folder, or ``$OFFBOARD_PX4_EVENTS`` names one). The arguments are
packed little-endian in the order and the types the metadata lists; an enum or bitfield is
shown by its entries' descriptions. The message template is rendered as libevents does
(``mavlink/libevents`` ``parser.cpp``): ``{N}`` is argument N (1-based), ``{N:.D}`` with D
decimals, a unit after it (``m``, ``m_v`` shown as ``m``, ``m/s`` ...) appended after a
space; ``<param>NAME</param>`` and ``<a>`` keep their content, ``<profile name="dev">``
content is kept for the "dev" profile only, other tags are dropped with their content;
``\\`` escapes a character.

Without metadata, or for an id it does not hold (a real vehicle with other firmware), the
text is ``event 0x01020304 (px4, 131844, args 0a0b)``: namespace, key and the argument bytes
up to the last non-zero one.

Log levels are PX4's (``events::Log``): 0 emergency .. 7 debug as MAV_SEVERITY, 8 protocol,
9 disabled. :meth:`EventMetadata.render` maps them to a MAV_SEVERITY (protocol and disabled
as debug, 7) and marks the "summary" events of the health and arming reports (protocol
data, not text for a person) as hidden; :class:`EventStream` also hides the reports'
checks (PX4 re-sends the whole report on every change) and names the failing ones in an
arming refusal or a failsafe instead.
"""

from __future__ import annotations

import functools
import gzip
import json
import lzma
import os
import re
import struct
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Optional, Union

EVENT_MSG_ID = 410
CURRENT_EVENT_SEQUENCE_MSG_ID = 411
REQUEST_EVENT_MSG_ID = 412
RESPONSE_EVENT_ERROR_MSG_ID = 413
CRC_EXTRA: dict[int, int] = {EVENT_MSG_ID: 160, CURRENT_EVENT_SEQUENCE_MSG_ID: 106, REQUEST_EVENT_MSG_ID: 33,
                             RESPONSE_EVENT_ERROR_MSG_ID: 77}
EVENT_PAYLOAD_LEN = 53
CURRENT_EVENT_SEQUENCE_LEN = 3
ARGUMENTS_LEN = 40
FIRST_SEQUENCE = 65526  # the first event's sequence seen from the SITL after boot (it wraps soon)

LOG_LEVELS = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug", "protocol",
              "disabled")
MAV_SEVERITY_DEBUG = 7
NAMESPACES = {0: "common", 1: "px4"}  # when no metadata names them
ENV_METADATA = "OFFBOARD_PX4_EVENTS"  # a path to all_events.json(.xz / .gz)
METADATA_IN_FIRMWARE = Path("etc") / "extras" / "all_events.json.xz"  # relative to the PX4 tree (bin/px4's ../..)
PROFILE = "dev"

_HEAD = struct.Struct("<IIHBBB")  # id, time, sequence, destination component, destination system, log levels
_BASE = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
         "uint64_t": "Q", "int64_t": "q", "float": "f"}


class EventError(ValueError):
    """A payload that is not an EVENT, or metadata that cannot be read (one line)."""


@dataclass(frozen=True)
class Event:
    """One EVENT as sent."""

    id: int
    time_boot_ms: int
    sequence: int
    destination_component: int
    destination_system: int
    log_levels: int
    arguments: bytes  # 40 bytes

    @property
    def component_id(self) -> int:
        """The namespace's component id (0 common, 1 px4)."""
        return self.id >> 24

    @property
    def sub_id(self) -> int:
        """The event's key within its namespace."""
        return self.id & 0xFFFFFF

    @property
    def external_level(self) -> int:
        return self.log_levels & 0x0F

    @property
    def internal_level(self) -> int:
        return self.log_levels >> 4

    def for_system(self, sysid: int, compid: int) -> bool:
        """Broadcast (0) or addressed to this system/component."""
        return self.destination_system in (0, sysid) and self.destination_component in (0, compid)


@dataclass(frozen=True)
class RenderedEvent:
    text: str
    severity: int  # MAV_SEVERITY 0..7
    name: str  # the event's name in the metadata ("" when unknown)
    known: bool  # the metadata had it
    hidden: bool = False  # part of a health and arming report: not text for a person on its own


def parse_event(payload: bytes) -> Event:
    """An EVENT payload (MAVLink 2 may have trimmed its trailing zeros)."""
    payload = bytes(payload)
    if len(payload) > EVENT_PAYLOAD_LEN:
        raise EventError(f"EVENT payload of {len(payload)} bytes (at most {EVENT_PAYLOAD_LEN})")
    payload = payload + bytes(EVENT_PAYLOAD_LEN - len(payload))
    eid, tms, seq, dcomp, dsys, levels = _HEAD.unpack_from(payload, 0)
    return Event(eid, tms, seq, dcomp, dsys, levels, payload[_HEAD.size:])


def parse_current_sequence(payload: bytes) -> tuple[int, int]:
    """CURRENT_EVENT_SEQUENCE: (sequence, flags)."""
    payload = bytes(payload)
    if len(payload) > CURRENT_EVENT_SEQUENCE_LEN:
        raise EventError(f"CURRENT_EVENT_SEQUENCE payload of {len(payload)} bytes (at most 3)")
    payload = payload + bytes(CURRENT_EVENT_SEQUENCE_LEN - len(payload))
    seq, flags = struct.unpack_from("<HB", payload, 0)
    return seq, flags


def severity_of_level(level: int) -> int:
    """A PX4 log level as MAV_SEVERITY (protocol and disabled: debug)."""
    return level if 0 <= level <= MAV_SEVERITY_DEBUG else MAV_SEVERITY_DEBUG


def fallback_text(ev: Event, namespace: Optional[str] = None) -> str:
    """``event 0x... (namespace, key, args hex)`` for an event the metadata does not have."""
    ns = namespace or NAMESPACES.get(ev.component_id, f"component {ev.component_id}")
    args = ev.arguments.rstrip(b"\x00").hex()
    return f"event 0x{ev.id:08x} ({ns}, {ev.sub_id}, args {args or '-'})"


class EventLog:
    """Which EVENTs of one vehicle were seen: each is taken once (a duplicated frame is
    dropped by its sequence, id and time), and gaps in the 16-bit wrapping sequence count as
    missed (an EVENT one ahead of the last: none lost; CURRENT_EVENT_SEQUENCE names the
    latest sent). A number behind the last (a late frame) counts nothing, a jump of 1000 or
    more (or the reset flag) only resynchronises."""

    REMEMBERED = 64

    def __init__(self) -> None:
        self._seen: list[tuple[int, int, int]] = []
        self._last: Optional[int] = None
        self.taken = 0
        self.duplicates = 0
        self.missed = 0

    def take(self, ev: Event) -> bool:
        """False for a duplicate."""
        key = (ev.sequence, ev.id, ev.time_boot_ms)
        if key in self._seen:
            self.duplicates += 1
            return False
        self._seen.append(key)
        del self._seen[:-self.REMEMBERED]
        self.taken += 1
        self._advance(ev.sequence, 1)
        return True

    def current_sequence(self, sequence: int, flags: int = 0) -> None:
        if flags & 1:  # reset
            self._last = sequence
            return
        self._advance(sequence, 0)

    def _advance(self, seq: int, expected_step: int) -> None:
        if self._last is None:
            self._last = seq
            return
        gap = (seq - self._last) % 65536
        if gap == 0 or gap >= 32768:
            return
        if gap < 1000:
            self.missed += max(gap - expected_step, 0)
        self._last = seq

    def counters(self) -> dict:
        return {"taken": self.taken, "duplicates": self.duplicates, "missed": self.missed}


# --- metadata ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class EventDef:
    name: str
    message: str
    arguments: tuple[tuple[str, str], ...]  # (name, type) in wire order
    group: str
    namespace: str
    kind: str  # the event's "type" ("" for a plain event, "summary", "append_health_and_arming_messages")


class EventMetadata:
    """A PX4 build's event definitions (the JSON of ``all_events.json.xz``, version 2:
    components keyed by component id, each with ``namespace``, ``enums`` and
    ``event_groups`` whose ``events`` are keyed by the sub id)."""

    def __init__(self, data: Mapping[str, Any], source: str = "") -> None:
        if not isinstance(data, Mapping) or not isinstance(data.get("components"), Mapping):
            raise EventError(f"{source or 'event metadata'}: no 'components' object")
        self.source = source
        self.version = data.get("version")
        self._events: dict[int, EventDef] = {}
        self._enums: dict[str, Mapping[str, Any]] = {}
        self._namespaces: dict[int, str] = {}
        self._mode_group: dict[int, int] = {}  # custom_mode -> navigation mode group index
        for cid_text, comp in data["components"].items():
            cid = int(cid_text)
            ns = str(comp.get("namespace", NAMESPACES.get(cid, cid_text)))
            self._namespaces[cid] = ns
            for gi, custom_modes in ((comp.get("navigation_mode_groups") or {}).get("groups") or {}).items():
                for cm in custom_modes:
                    self._mode_group[int(cm)] = int(gi)
            for ename, enum in (comp.get("enums") or {}).items():
                self._enums[f"{ns}::{ename}"] = enum
            for gname, group in (comp.get("event_groups") or {}).items():
                for sub_text, e in (group.get("events") or {}).items():
                    args = tuple((str(a.get("name", "")), str(a["type"])) for a in e.get("arguments", ()))
                    self._events[(cid << 24) | int(sub_text)] = EventDef(
                        str(e.get("name", "")), str(e.get("message", "")), args, str(gname), ns, str(e.get("type", "")))

    @classmethod
    def load(cls, path: Union[str, Path]) -> "EventMetadata":
        """From ``.json``, ``.json.xz`` or ``.json.gz``; :class:`EventError` if unreadable."""
        p = Path(path)
        opener = lzma.open if p.suffix == ".xz" else gzip.open if p.suffix == ".gz" else open
        try:
            with opener(p, "rt", encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, ValueError, EOFError, lzma.LZMAError) as exc:
            raise EventError(f"{p}: cannot read event metadata ({exc})") from None
        return cls(data, str(p))

    def __len__(self) -> int:
        return len(self._events)

    def namespace(self, component_id: int) -> Optional[str]:
        return self._namespaces.get(component_id)

    def lookup(self, event_id: int) -> Optional[EventDef]:
        return self._events.get(int(event_id))

    def mode_group(self, custom_mode: int) -> Optional[int]:
        """The navigation mode group (bit index of ``navigation_mode_group_t``) of a
        HEARTBEAT custom_mode, from the metadata's ``navigation_mode_groups``."""
        return self._mode_group.get(int(custom_mode))

    def _enum(self, namespace: str, type_name: str) -> Optional[Mapping[str, Any]]:
        key = type_name if "::" in type_name else f"{namespace}::{type_name}"
        return self._enums.get(key)

    def argument_values(self, d: EventDef, raw: bytes) -> list[tuple[Any, Optional[Mapping[str, Any]], str]]:
        """(value, enum or None, base type) of each argument; EventError when they do not fit."""
        out = []
        off = 0
        for _, t in d.arguments:
            enum = None
            base = t
            if t not in _BASE:
                enum = self._enum(d.namespace, t)
                if enum is None or enum.get("type") not in _BASE:
                    raise EventError(f"event {d.name}: unknown argument type {t}")
                base = enum["type"]
            fmt = "<" + _BASE[base]
            size = struct.calcsize(fmt)
            if off + size > len(raw):
                raise EventError(f"event {d.name}: arguments longer than {len(raw)} bytes")
            out.append((struct.unpack_from(fmt, raw, off)[0], enum, base))
            off += size
        return out

    def render(self, ev: Event) -> RenderedEvent:
        """The event's text (its message template filled in) and severity."""
        return self._render(ev)[0]

    def _render(self, ev: Event) -> tuple[RenderedEvent, Optional[EventDef], list]:
        sev = severity_of_level(ev.external_level)
        d = self.lookup(ev.id)
        if d is None:
            return RenderedEvent(fallback_text(ev, self.namespace(ev.component_id)), sev, "", False), None, []
        try:
            values = self.argument_values(d, ev.arguments)
        except EventError:
            return RenderedEvent(f"{d.name}: {fallback_text(ev, d.namespace)}", sev, d.name, False), d, []
        text = render_template(d.message, values)
        return RenderedEvent(text or d.name, sev, d.name, True, hidden=d.kind == "summary"), d, values


@dataclass(frozen=True)
class Check:
    """One failing check of a health and arming report."""

    text: str
    level: int  # PX4 log level (3 error: it blocks arming in the modes it names)
    mode_groups: int  # navigation_mode_group_t bits: the modes it affects


class HealthReport:
    """PX4's latest health and arming check report. PX4 sends one whenever it changes: the
    ``arming_check`` summary event, an event per failing check (its first argument the
    mode groups it affects), then the ``health`` summary, which completes it
    (``libevents`` ``health_and_arming_checks``). Only complete reports are kept."""

    def __init__(self) -> None:
        self.checks: tuple[Check, ...] = ()
        self._building: Optional[list[Check]] = None

    def take(self, d: EventDef, values: list, level: int) -> bool:
        """True when the event is part of a report (a summary or a check)."""
        if d.group not in ("arming_check", "health"):
            return False
        if d.kind == "summary":
            if d.group == "arming_check":
                self._building = []
            elif self._building is not None:
                self.checks, self._building = tuple(self._building), None
            return True
        if d.kind == "" and values and d.arguments[0][1].endswith("navigation_mode_group_t"):
            if self._building is not None:
                self._building.append(Check(render_template(d.message, values), level, int(values[0][0])))
            return True
        return False

    def failing(self, group: Optional[int], worst_level: int = 3) -> list[str]:
        """The texts of the checks at ``worst_level`` (error) or worse that affect mode group
        ``group`` (any group when None)."""
        return [c.text for c in self.checks if c.level <= worst_level
                and (group is None or c.mode_groups >> group & 1)]


# events whose text PX4's own ground station completes with the failing checks
_WITH_CHECKS_KINDS = ("append_health_and_arming_messages",)
_WITH_CHECKS_NAMES = ("commander_arm_denied_resolve_failures",)


class EventStream:
    """One vehicle's events as text: each EVENT once (:class:`EventLog`), rendered with the
    metadata (or the fallback text without it), the health and arming report kept, and an
    arming refusal or a failsafe that says "resolve the failures" completed with the checks
    failing in the current mode: ``Arming denied: Resolve system health failures first
    (Navigation error: No valid position estimate)``, ``Failsafe activated: switching to
    RTL (No offboard signal)``."""

    def __init__(self, metadata: Optional[EventMetadata]) -> None:
        self.metadata = metadata
        self.log = EventLog()
        self.report = HealthReport()

    def take(self, ev: Event, custom_mode: Optional[int] = None) -> Optional[RenderedEvent]:
        """The event's text, None for a duplicate. ``custom_mode``: the vehicle's mode now."""
        if not self.log.take(ev):
            return None
        if self.metadata is None:
            return render_event(ev, None)
        r, d, values = self.metadata._render(ev)  # noqa: SLF001
        if d is None or not r.known:
            return r
        if self.report.take(d, values, ev.external_level):
            return replace(r, hidden=True)  # a report: kept in self.report, not as news
        if d.kind in _WITH_CHECKS_KINDS or d.name in _WITH_CHECKS_NAMES:
            group = None if custom_mode is None else self.metadata.mode_group(custom_mode)
            fails = self.report.failing(group) if group is not None or custom_mode is None else []
            if fails:
                r = RenderedEvent(f"{r.text} ({'; '.join(dict.fromkeys(fails))})", r.severity, r.name, True)
        return r


def render_event(ev: Event, metadata: Optional[EventMetadata]) -> RenderedEvent:
    """With metadata: :meth:`EventMetadata.render`; without: the fallback text."""
    if metadata is None:
        return RenderedEvent(fallback_text(ev), severity_of_level(ev.external_level), "", False)
    return metadata.render(ev)


# --- the message template (libevents' rules) ----------------------------------------------------

_ARG = re.compile(r"^(\d+)(?::(?:\.(\d+))?)?(.*)$")
_TAG = re.compile(r'<([a-z]+)(?: ([a-z]+)="([^"]*)")?>', re.DOTALL)


def _enum_text(value: int, enum: Mapping[str, Any], base: str) -> str:
    entries = enum.get("entries") or {}

    def desc(v: int) -> Optional[str]:
        e = entries.get(str(v))
        return None if e is None else (e.get("description") or e.get("name") or str(v))

    if enum.get("is_bitfield"):
        bits = [1 << i for i in range(struct.calcsize(_BASE[base]) * 8) if value & (1 << i)]
        return "|".join(desc(b) or f"(unknown: {value})" for b in bits)
    got = desc(value)
    return got if got is not None else f"(unknown: {value})"


def _format_argument(value: Any, enum: Optional[Mapping[str, Any]], base: str, digits: Optional[int],
                     unit: str) -> str:
    if enum is not None:
        return _enum_text(int(value), enum, base)
    if base == "float":
        text = f"{value:.{digits}f}" if digits is not None else f"{value:g}"
    else:
        text = str(int(value))
    if unit:
        text += " " + ("m" if unit == "m_v" else unit)
    return text


def render_template(message: str, values: list[tuple[Any, Optional[Mapping[str, Any]], str]]) -> str:
    """A message template with its arguments filled in (see the module docstring); trimmed."""
    return _fill(message, values).strip()


def _fill(message: str, values: list) -> str:
    out: list[str] = []
    i, n = 0, len(message)
    while i < n:
        c = message[i]
        if c == "\\" and i + 1 < n:
            out.append(message[i + 1])
            i += 2
        elif c == "<":
            m = _TAG.match(message, i)
            end = -1 if m is None else message.find(f"</{m.group(1)}>", m.end())
            if m is None or end < 0:
                out.append(c)
                i += 1
                continue
            tag, attr, val = m.group(1), m.group(2), m.group(3)
            content = message[m.end():end]
            if tag in ("param", "a"):
                out.append(content)
            elif tag == "profile":
                keep = attr != "name" or not val or ((val[1:] != PROFILE) if val.startswith("!") else (val == PROFILE))
                if keep:
                    out.append(_fill(content, values))
            i = end + len(tag) + 3
        elif c == "{":
            close = message.find("}", i)
            m = _ARG.match(message[i + 1:close]) if close > 0 else None
            idx = int(m.group(1)) - 1 if m else -1
            if m is None or not 0 <= idx < len(values):
                out.append(c)
                i += 1
                continue
            value, enum, base = values[idx]
            out.append(_format_argument(value, enum, base, int(m.group(2)) if m.group(2) else None, m.group(3)))
            i = close + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


# --- where the metadata is ----------------------------------------------------------------------

def default_metadata_path(env: Optional[Mapping[str, str]] = None) -> Optional[Path]:
    """``$OFFBOARD_PX4_EVENTS`` if set (an empty value: none), else the metadata of the PX4
    SITL firmware that :func:`offboard.mavlink.firmware.find_binary` finds, if it has it; else None."""
    env = os.environ if env is None else env
    if ENV_METADATA in env:
        text = env[ENV_METADATA].strip()
        return Path(text).expanduser() if text else None
    from offboard.mavlink.firmware import SitlNotFound, find_binary

    try:
        found = find_binary("px4", env=env)
    except SitlNotFound:
        return None
    p = Path(found.path).parent.parent / METADATA_IN_FIRMWARE
    return p if p.is_file() else None


@functools.lru_cache(maxsize=4)
def _load_cached(path: str) -> Optional[EventMetadata]:
    try:
        return EventMetadata.load(path)
    except EventError:
        return None


def default_metadata(env: Optional[Mapping[str, str]] = None) -> Optional[EventMetadata]:
    """The metadata at :func:`default_metadata_path` (read once per path), or None."""
    p = default_metadata_path(env)
    return None if p is None else _load_cached(str(p))


__all__ = ["Event", "EventDef", "EventError", "EventMetadata", "RenderedEvent", "EventLog", "EventStream",
           "HealthReport", "Check", "parse_event",
           "parse_current_sequence", "render_event", "render_template", "fallback_text", "severity_of_level",
           "default_metadata", "default_metadata_path", "EVENT_MSG_ID", "CURRENT_EVENT_SEQUENCE_MSG_ID", "CRC_EXTRA"]
