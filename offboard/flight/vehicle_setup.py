"""The set-up conversation with the autopilot before the loop flies: the firmware version, the
checks that refuse an output the vehicle would misread, the parameters and message intervals
the flight changes (and puts back after it), the hover throttle from the vehicle.

Facts of PX4 and ArduPilot used here are in docs/autopilots.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

from offboard.mavlink import link as L

# message ids (common.xml)
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_AUTOPILOT_VERSION = 148
MSG_EXTENDED_SYS_STATE = 245
MSG_NAMES = {MSG_ATTITUDE: "ATTITUDE", MSG_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
             MSG_LOCAL_POSITION_NED: "LOCAL_POSITION_NED", MSG_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE"}


class FlightSetupError(Exception):
    """No vehicle, bad URL, or a vehicle set up so that the flight must not start (one line)."""


@dataclass
class VehicleChanges:
    """What the flight changed on the vehicle (parameters, message intervals), so that it can
    be put back when the flight ends (``mission.restore_on_exit``)."""

    params: dict = field(default_factory=dict)  # name -> (value found, value set)
    intervals: dict = field(default_factory=dict)  # message id -> interval found [us] (0: default)

    def set_param(self, link, name: str, found: float, value: float, log) -> None:
        link.param_set(name, value, timeout_s=2.0)
        self.params.setdefault(name, (found, value))
        self.params[name] = (self.params[name][0], value)
        log(f"set {name} {_num(found)} -> {_num(value)}")

    def undo(self, link, restore: bool, log) -> None:
        if not self.params and not self.intervals:
            return
        what = [f"{n} {_num(v)} -> {_num(old)}" for n, (old, v) in self.params.items()]
        names = ", ".join(MSG_NAMES.get(m, str(m)) for m in self.intervals)
        if not restore:
            kept = [f"{n} = {_num(v)}" for n, (_old, v) in self.params.items()]
            log(f"kept on the vehicle (mission.restore_on_exit is false): {', '.join(kept + ([f'intervals of {names}'] if names else []))}")
            return
        failed = []  # bounded: at most about 1 s a parameter and 0.4 s an interval on a lossy link
        for name, (old, _v) in self.params.items():
            try:
                link.param_set(name, old, timeout_s=1.0)
            except L.LinkError:
                failed.append(name)
        for mid, interval_us in self.intervals.items():
            try:
                link.command(L.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, float(interval_us)), timeout_s=0.4, retries=1)
            except L.LinkError:
                failed.append(MSG_NAMES.get(mid, str(mid)))
        line = "restored on the vehicle: " + ", ".join(what + ([f"message intervals of {names}"] if names else []))
        log(line + (f" (no answer for {', '.join(failed)}: still changed)" if failed else ""))


def _num(v: float) -> str:
    return f"{int(v)}" if float(v).is_integer() else f"{v:g}"


def firmware_version(link, flavour, log) -> Optional[tuple[int, int, int]]:
    """(major, minor, patch) of the autopilot's AUTOPILOT_VERSION.flight_sw_version, or None."""
    m = link.fetch_message(L.MAV_CMD_REQUEST_MESSAGE, (MSG_AUTOPILOT_VERSION,), "AUTOPILOT_VERSION", 1.5)
    if m is None or not m.flight_sw_version:
        return None
    v = int(m.flight_sw_version)
    version = (v >> 24 & 0xFF, v >> 16 & 0xFF, v >> 8 & 0xFF)
    log(f"firmware {'ArduPilot' if flavour == 'ardupilot' else 'PX4'} {'.'.join(map(str, version))}")
    return version


PX4_ACTUATOR_CONTROLS_REMOVED = (1, 14)  # the release that dropped SET_ACTUATOR_CONTROL_TARGET


def px4_torque_check(version: Optional[tuple[int, int, int]], log) -> None:
    """The torque output is SET_ACTUATOR_CONTROL_TARGET, which PX4 ignores since 1.14
    (docs/autopilots.md): refuse it before anything is armed when the vehicle says it runs
    1.14 or newer; an unknown version is flown with a warning (the bundled vehicle reports
    1.13.3, the last release that took it)."""
    if version is None:
        log("warning: no AUTOPILOT_VERSION: if this PX4 is 1.14 or newer it ignores SET_ACTUATOR_CONTROL_TARGET "
            "(the torque output) and the vehicle will not fly")
        return
    if version[:2] >= PX4_ACTUATOR_CONTROLS_REMOVED:
        removed = ".".join(map(str, PX4_ACTUATOR_CONTROLS_REMOVED))
        raise FlightSetupError(f"PX4 {'.'.join(map(str, version))} does not take SET_ACTUATOR_CONTROL_TARGET "
                               f"(the torque output; removed in PX4 {removed}): fly it with --output rates or "
                               f"--output attitude")


def thrust_semantics(link, flavour, output, allow_set, version, changes: VehicleChanges, log) -> bool:
    """ArduPilot: SET_ATTITUDE_TARGET.thrust is thrust only with GUID_OPTIONS bit 3 (8);
    read it, set it when allowed, refuse to fly otherwise (docs/autopilots.md). ArduCopter
    before 4.1 has no GUID_OPTIONS: thrust is always a climb rate there."""
    if flavour != "ardupilot" or output in ("torque", "position"):
        return False
    bit = L.GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST
    try:
        value = int(link.param_get("GUID_OPTIONS", timeout_s=2.0))
    except L.LinkTimeout:
        if version is not None and version[:2] < (4, 1):
            raise FlightSetupError(
                f"ArduCopter {'.'.join(map(str, version))} is too old: it has no GUID_OPTIONS (added in 4.1), "
                f"so SET_ATTITUDE_TARGET.thrust is always a climb rate; update the firmware to 4.1 or newer") from None
        raise FlightSetupError("ArduPilot did not answer for GUID_OPTIONS within 2 s (firmware older than "
                               "ArduCopter 4.1 has none): cannot tell whether SET_ATTITUDE_TARGET.thrust means "
                               "thrust or climb rate") from None
    if value & bit:
        return True
    if not allow_set:
        raise FlightSetupError(f"ArduPilot GUID_OPTIONS = {value}: bit 3 (8) is clear, so thrust would be "
                               f"read as climb rate; set it, or allow it with --set mission.set_guid_options=true")
    changes.set_param(link, "GUID_OPTIONS", value, value | bit, log)
    return True


def angle_boost_off(link, changes: VehicleChanges, log) -> None:
    """ArduCopter multiplies SET_ATTITUDE_TARGET.thrust by 1/cos(tilt) when ATC_ANGLE_BOOST is
    on (AC_AttitudeControl_Multi::get_throttle_boosted); the controller already asks for the
    thrust the tilt needs, so the boost is switched off for the flight."""
    try:
        boost = float(link.param_get("ATC_ANGLE_BOOST", timeout_s=2.0))
    except L.LinkTimeout:
        log("warning: no ATC_ANGLE_BOOST: if the angle boost is on, thrust in a tilt is 1/cos(tilt) too high")
        return
    if boost != 0.0:
        changes.set_param(link, "ATC_ANGLE_BOOST", boost, 0.0, log)


def request_streams(link, lp, cfg, changes: VehicleChanges, log) -> dict:
    """SET_MESSAGE_INTERVAL for what the loop needs; the intervals found first are kept in
    ``changes``. ATTITUDE (30) stands in when ATTITUDE_QUATERNION (31) is refused. Returns
    the supervised streams: name -> (message id, Hz)."""
    hz = lp.state_rate_hz or min(cfg.controller.rate_hz, 250.0)
    streams: dict = {}
    for mid, rate, alt in ((MSG_ATTITUDE_QUATERNION, hz, MSG_ATTITUDE), (MSG_LOCAL_POSITION_NED, hz, None),
                           (MSG_EXTENDED_SYS_STATE, 5.0, None)):
        for m in (mid, alt):
            if m is None:
                break
            found = link.get_message_interval_us(m, timeout_s=0.5)
            try:
                res = link.set_message_interval(m, rate, timeout_s=1.0)
            except L.LinkTimeout:
                log(f"warning: no ACK for SET_MESSAGE_INTERVAL {MSG_NAMES[m]} ({m})")
                res = None
            if res == L.MAV_RESULT_ACCEPTED or res is None:
                changes.intervals.setdefault(m, 0 if found is None else found)
                if m != MSG_EXTENDED_SYS_STATE:
                    streams[MSG_NAMES[m]] = (m, rate)
                break
            log(f"warning: SET_MESSAGE_INTERVAL {MSG_NAMES[m]} ({m}) at {rate:g} Hz refused (MAV_RESULT {res})"
                + (f": asking for {MSG_NAMES[alt]} ({alt}) instead" if m == mid and alt is not None else ""))
    return streams


def hover_from_params(link, flavour, cfg, log):
    name = "MPC_THR_HOVER" if flavour == "px4" else "MOT_THST_HOVER"
    try:
        h = float(link.param_get(name, timeout_s=2.0))
    except L.LinkTimeout:
        log(f"warning: no {name}; hover throttle from the config")
        return cfg
    if not 0.0 < h < 1.0:
        log(f"warning: {name} = {h} ignored")
        return cfg
    log(f"hover throttle {name} = {h:g}")
    return replace(cfg, vehicle=replace(cfg.vehicle, hover_throttle=h))
