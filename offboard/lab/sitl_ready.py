"""Wait until a real ArduCopter (SITL) can arm in GUIDED, or a real PX4 (SITL) can arm, before
handing it to ``fly`` (:func:`wait_ardupilot_ready`, :func:`wait_px4_ready`).

``fly`` waits ``mission.estimate_timeout_s`` (10 s) for a position estimate; a freshly
started ArduCopter SITL needs about 42 s for one. What the firmware (4.7-dev) gives, and
when, from a fresh start on this project's machine (seconds after start):

- 1 s: HEARTBEAT (STABILIZE, system_status BOOT, then STANDBY at 3 s); ATTITUDE_QUATERNION
  from 2.5 s (DCM, then EKF3 at 4.5 s).
- 10 s: GPS_RAW_INT fix_type 6 (the simulated u-blox, 10 satellites).
- 20 s: STATUSTEXT "EKF3 IMU0 origin set"; arming still refused ("Need Position Estimate").
- 24 s: SYS_STATUS sensor bit MAV_SYS_STATUS_PREARM_CHECK healthy (in STABILIZE: the checks
  of the *current* mode; GUIDED's position check still fails).
- 42 s: STATUSTEXT "EKF3 IMU0 is using GPS", LOCAL_POSITION_NED starts, EKF_STATUS_REPORT
  flags 0x33f (absolute horizontal position, its prediction, no constant-position mode);
  arming in GUIDED is accepted from then on.

The criterion polls what is streamed (one lost UDP datagram cannot hide it; a STATUSTEXT
is sent once): a GPS fix >= 3, the EKF flags of a usable absolute position, the pre-arm
bit healthy, and a LOCAL_POSITION_NED received. STATUSTEXTs are recorded for the report
(the last "PreArm:" line says why it is not ready when the wait times out).

PX4 (v1.17 alpha, SIH, airframe 10040) from a fresh start, seconds after start (measured
on this machine; :func:`wait_px4_ready`):

- 1.7 s: the first datagram on the offboard link; 2.7 s: LOCAL_POSITION_NED, ODOMETRY and
  ESTIMATOR_STATUS already flow, but the estimate is not usable yet (ESTIMATOR_STATUS flags
  0x480, then 0xe5: no horizontal position) and HEARTBEAT says system_status UNINIT (0).
- 3.2 s: GPS_RAW_INT fix_type 3; 3.7 s: STATUSTEXT "Preflight Fail: heading estimate not stable".
- 4.2 s: ESTIMATOR_STATUS flags 0x3ff (attitude, velocities, relative and absolute horizontal
  position, vertical position, predicted positions).
- 5.2 s: SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK healthy (PX4 leaves the bit out of
  ``present`` and ``enabled``: only ``health`` is meaningful); 5.7 s: system_status STANDBY
  (3); the console says "Ready for takeoff!".

So LOCAL_POSITION_NED alone says nothing: the criterion is the estimator's flags, the
pre-arm health bit and STANDBY together (each as last received, so a check that fails again
is waited for anew), a 3D GPS fix and a LOCAL_POSITION_NED. PX4 sends its refusals as EVENTs,
but its preflight failures also as STATUSTEXT ("Preflight Fail: ..."): the last one is named
when the wait times out.

No pymavlink here: the conversation goes through :class:`offboard.mavlink.link.MavlinkLink`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from offboard.mavlink import link as L

MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_LOCAL_POSITION_NED = 32
MSG_EKF_STATUS_REPORT = 193
MSG_ESTIMATOR_STATUS = 230

MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
# EKF_STATUS_FLAGS (ardupilotmega.xml)
EKF_ATTITUDE, EKF_VELOCITY_HORIZ, EKF_VELOCITY_VERT = 1, 2, 4
EKF_POS_HORIZ_ABS, EKF_POS_VERT_ABS = 16, 32
EKF_CONST_POS_MODE, EKF_PRED_POS_HORIZ_ABS, EKF_UNINITIALIZED = 128, 512, 1024
EKF_NEEDED = (EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT | EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS
              | EKF_PRED_POS_HORIZ_ABS)
EKF_FORBIDDEN = EKF_CONST_POS_MODE | EKF_UNINITIALIZED

# ESTIMATOR_STATUS_FLAGS (common.xml) that a position flight needs. PX4 fills the field with
# ekf2's solution_status_flags; its const_pos_mode bit (128) is not used here (it stays set
# next to a good horizontal velocity on this PX4).
ESTIMATOR_NEEDED = 1 | 2 | 4 | 16 | 32  # attitude, horizontal/vertical velocity, absolute position
MAV_STATE_STANDBY = 3

# PX4: the test rig's estimator tuning, not a change to the vehicle: SIH's simulated IMU noise
# (accelerometer 0.5/1.7/1.4 m/s^2, gyro 0.14/0.07/0.03 rad/s per 4 ms sample, sih.cpp
# reconstruct_sensors_signals) is 3-10x what EKF2's defaults (EKF2_ACC_NOISE 0.35,
# EKF2_GYR_NOISE 0.015) assume; with these PX4's own position hold on SIH improves from
# 0.24/0.32 m to 0.07/0.15 m rms (tools/px4_sih/README.md). A fresh SITL in a fresh folder is
# thrown away after the flight, so nothing is restored.
PX4_RIG_PARAMS = {"EKF2_GYR_NOISE": 0.1, "EKF2_ACC_NOISE": 1.0}

DEFAULT_TIMEOUT_S = 90.0
PX4_TIMEOUT_S = 40.0  # a fresh PX4 SIH is ready after about 6 s


class NotReady(Exception):
    """The vehicle did not become ready in time (one line: what was missing, the last reason)."""

    def __init__(self, message: str, readiness: "Readiness") -> None:
        super().__init__(message)
        self.readiness = readiness


@dataclass
class Readiness:
    """When each condition was first met (seconds after the wait began; None: not seen)."""

    heartbeat_s: Optional[float] = None
    gps_fix_s: Optional[float] = None
    ekf_origin_text_s: Optional[float] = None  # STATUSTEXT "EKF3 IMU0 origin set"
    using_gps_text_s: Optional[float] = None  # STATUSTEXT "EKF3 IMU0 is using GPS"
    ekf_position_s: Optional[float] = None  # EKF_STATUS_REPORT flags good
    prearm_s: Optional[float] = None  # SYS_STATUS pre-arm bit healthy
    local_position_s: Optional[float] = None  # first LOCAL_POSITION_NED
    ready_s: Optional[float] = None
    gps_fix_type: Optional[int] = None
    ekf_flags: Optional[int] = None
    prearm_healthy: Optional[bool] = None
    texts: list[tuple[float, str]] = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return self.ready_s is not None

    def missing(self) -> list[str]:
        out = []
        if self.heartbeat_s is None:
            out.append("HEARTBEAT")
        if self.gps_fix_s is None:
            out.append(f"GPS fix >= 3 (fix_type {self.gps_fix_type})")
        if self.ekf_position_s is None:
            out.append("EKF absolute position" + ("" if self.ekf_flags is None else f" (flags {self.ekf_flags:#x})"))
        if self.prearm_s is None:
            out.append("pre-arm checks")
        if self.local_position_s is None:
            out.append("LOCAL_POSITION_NED")
        return out

    def last_prearm_text(self) -> Optional[str]:
        for _, text in reversed(self.texts):
            if text.startswith(("PreArm:", "Arm:")):
                return text
        return None

    def as_dict(self) -> dict:
        keys = ("heartbeat_s", "gps_fix_s", "ekf_origin_text_s", "using_gps_text_s", "ekf_position_s", "prearm_s",
                "local_position_s", "ready_s", "gps_fix_type", "ekf_flags", "prearm_healthy")
        d = {k: getattr(self, k) for k in keys}
        d["texts"] = [{"t": t, "text": s} for t, s in self.texts]
        return d


def _text(m) -> str:
    t = m.text
    if isinstance(t, bytes):
        t = t.decode(errors="replace")
    return t.rstrip("\x00").strip()


class _WatchBase:
    """Feeds a readiness record from the target's messages (``feed``) until ``done``."""

    record: type = type(None)

    def __init__(self, t0: float, clock: Callable[[], float], target: tuple[int, int], log) -> None:
        self.r = self.record()
        self.t0, self.clock, self.target, self.log = t0, clock, target, log

    def now(self) -> float:
        return round(self.clock() - self.t0, 3)


class _Watch(_WatchBase):
    record = Readiness

    def feed(self, m) -> None:
        if (m.get_srcSystem(), m.get_srcComponent()) != self.target:
            return
        r, ty, t = self.r, m.get_type(), self.now()
        if ty == "HEARTBEAT" and r.heartbeat_s is None:
            r.heartbeat_s = t
        elif ty == "STATUSTEXT":
            text = _text(m)
            r.texts.append((t, text))
            if "origin set" in text and r.ekf_origin_text_s is None:
                r.ekf_origin_text_s = t
            if "is using GPS" in text and r.using_gps_text_s is None:
                r.using_gps_text_s = t
        elif ty == "GPS_RAW_INT":
            r.gps_fix_type = int(m.fix_type)
            if m.fix_type >= 3 and r.gps_fix_s is None:
                r.gps_fix_s = t
                self.log(f"GPS fix {m.fix_type} ({m.satellites_visible} satellites) after {t:.1f} s")
        elif ty == "EKF_STATUS_REPORT":
            r.ekf_flags = int(m.flags)
            ok = (m.flags & EKF_NEEDED) == EKF_NEEDED and not m.flags & EKF_FORBIDDEN
            if ok and r.ekf_position_s is None:
                r.ekf_position_s = t
                self.log(f"EKF absolute position (flags {m.flags:#x}) after {t:.1f} s")
            elif not ok:
                r.ekf_position_s = None  # lost again: wait for it anew
        elif ty == "SYS_STATUS":
            present = bool(m.onboard_control_sensors_present & MAV_SYS_STATUS_PREARM_CHECK)
            healthy = bool(m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)
            r.prearm_healthy = healthy if present else None
            if (healthy or not present) and r.prearm_s is None:
                r.prearm_s = t
            elif present and not healthy:
                r.prearm_s = None
        elif ty == "LOCAL_POSITION_NED" and r.local_position_s is None:
            r.local_position_s = t

    def done(self) -> bool:
        r = self.r
        return all(x is not None for x in (r.heartbeat_s, r.gps_fix_s, r.ekf_position_s, r.prearm_s,
                                           r.local_position_s))


def _wait_ready(url: str, name: str, flavour: str, watch, empty, asked: tuple, timeout_s: float, *,
                params: Optional[dict], log: Callable[[str], None], clock: Callable[[], float],
                heartbeat_timeout_s: float, restore_intervals: bool, failure_text: Callable):
    """The one readiness wait of both firmwares: discover the autopilot on ``url`` (it must be
    ``flavour``), set ``params`` (each read first, so that an integer goes over as one, and
    confirmed by its echo), ask for the ``asked`` (message id, Hz) streams, feed ``watch``
    (made with t0, clock, target, log) until it is done or ``timeout_s`` passes (NotReady with
    what is missing and ``failure_text`` of the readiness), then put the streams back to the
    firmware's defaults (``restore_intervals``: the next client finds the link as a fresh
    vehicle would have it). The readiness record; the link is closed again."""
    t0 = clock()
    link = L.MavlinkLink(clock)
    try:
        link.open(url)
        try:
            disc = link.wait_heartbeat(min(heartbeat_timeout_s, timeout_s))
        except L.LinkTimeout as exc:
            raise NotReady(str(exc), empty()) from None
        if disc.flavour != flavour:
            raise NotReady(f"the autopilot on {url} is {disc.flavour}, not {name}", empty())
        w = watch(t0, clock, (disc.sysid, disc.compid), log)
        w.r.heartbeat_s = w.now()
        link.on_message = w.feed
        for pname, value in (params or {}).items():
            try:
                link.param_get(pname)  # learns the type (an INT32 goes bytewise)
                echoed = link.param_set(pname, float(value), timeout_s=3.0)
            except L.LinkError as exc:
                raise NotReady(f"{name} on {url}: setting {pname} = {value:g} failed ({exc})", w.r) from None
            w.r.params[pname] = echoed
            log(f"set {pname} = {echoed:g}")
        for mid, hz in asked:
            try:
                link.set_message_interval(mid, hz, timeout_s=1.5)
            except L.LinkTimeout:
                log(f"warning: no ACK for SET_MESSAGE_INTERVAL {mid}")
        deadline = t0 + timeout_s
        last_hb = clock()
        while not w.done():
            now = clock()
            if now >= deadline:
                why = failure_text(w.r)
                raise NotReady(f"{name} on {url} not ready to arm within {timeout_s:g} s: waiting for "
                               f"{', '.join(w.r.missing())}" + (f" (last: {why})" if why else ""), w.r)
            if now - last_hb >= 1.0:
                link.send_heartbeat()
                last_hb = now
            time.sleep(0.05)  # a few messages a second: no need to wake on each
            for m in link.poll():
                w.feed(m)
        w.r.ready_s = w.now()
        if restore_intervals:
            for mid, _ in asked:
                try:
                    link.set_message_interval(mid, None, timeout_s=1.0)
                except L.LinkTimeout:
                    log(f"warning: no ACK for SET_MESSAGE_INTERVAL {mid} (default)")
        return w.r
    finally:
        link.close()


def wait_ardupilot_ready(url: str, timeout_s: float = DEFAULT_TIMEOUT_S, *,
                         log: Callable[[str], None] = lambda s: None,
                         clock: Callable[[], float] = time.monotonic,
                         heartbeat_timeout_s: float = 15.0, restore_intervals: bool = True) -> Readiness:
    """Listen on ``url`` until the ArduPilot autopilot there is ready to arm in GUIDED (see the
    module docstring); :class:`NotReady` after ``timeout_s``. Asks for GPS_RAW_INT,
    SYS_STATUS, EKF_STATUS_REPORT at 2 Hz and LOCAL_POSITION_NED at 4 Hz (``_wait_ready``)."""
    asked = ((MSG_GPS_RAW_INT, 2.0), (MSG_SYS_STATUS, 2.0), (MSG_EKF_STATUS_REPORT, 2.0),
             (MSG_LOCAL_POSITION_NED, 4.0))
    return _wait_ready(url, "ArduPilot", "ardupilot", _Watch, Readiness, asked, timeout_s, params=None, log=log,
                       clock=clock, heartbeat_timeout_s=heartbeat_timeout_s, restore_intervals=restore_intervals,
                       failure_text=Readiness.last_prearm_text)


# --- PX4 --------------------------------------------------------------------------------------

@dataclass
class Px4Readiness:
    """When each PX4 condition was (last) met, seconds after the wait began (None: not now)."""

    heartbeat_s: Optional[float] = None
    gps_fix_s: Optional[float] = None
    estimator_s: Optional[float] = None  # ESTIMATOR_STATUS flags good
    prearm_s: Optional[float] = None  # SYS_STATUS pre-arm bit healthy
    standby_s: Optional[float] = None  # HEARTBEAT system_status STANDBY
    local_position_s: Optional[float] = None  # first LOCAL_POSITION_NED
    ready_s: Optional[float] = None
    gps_fix_type: Optional[int] = None
    estimator_flags: Optional[int] = None
    system_status: Optional[int] = None
    params: dict = field(default_factory=dict)  # name -> value set before the wait
    texts: list[tuple[float, str]] = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return self.ready_s is not None

    def missing(self) -> list[str]:
        out = []
        if self.heartbeat_s is None:
            out.append("HEARTBEAT")
        if self.gps_fix_s is None:
            out.append(f"GPS fix >= 3 (fix_type {self.gps_fix_type})")
        if self.estimator_s is None:
            out.append("estimator position (ESTIMATOR_STATUS flags "
                       + ("never received" if self.estimator_flags is None else f"{self.estimator_flags:#x}") + ")")
        if self.prearm_s is None:
            out.append("pre-arm checks (SYS_STATUS)")
        if self.standby_s is None:
            out.append(f"system_status STANDBY (is {self.system_status})")
        if self.local_position_s is None:
            out.append("LOCAL_POSITION_NED")
        return out

    def last_failure_text(self) -> Optional[str]:
        for _, text in reversed(self.texts):
            if text.startswith(("Preflight Fail", "Arming denied")):
                return text
        return None

    def as_dict(self) -> dict:
        keys = ("heartbeat_s", "gps_fix_s", "estimator_s", "prearm_s", "standby_s", "local_position_s", "ready_s",
                "gps_fix_type", "estimator_flags", "system_status", "params")
        d = {k: getattr(self, k) for k in keys}
        d["texts"] = [{"t": t, "text": s} for t, s in self.texts]
        return d


class _Px4Watch(_WatchBase):
    record = Px4Readiness

    def feed(self, m) -> None:
        if (m.get_srcSystem(), m.get_srcComponent()) != self.target:
            return
        r, ty, t = self.r, m.get_type(), self.now()
        if ty == "HEARTBEAT":
            r.system_status = int(m.system_status)
            if r.heartbeat_s is None:
                r.heartbeat_s = t
            if m.system_status == MAV_STATE_STANDBY:
                r.standby_s = t if r.standby_s is None else r.standby_s
            else:
                r.standby_s = None
        elif ty == "STATUSTEXT":
            r.texts.append((t, _text(m)))
        elif ty == "GPS_RAW_INT":
            r.gps_fix_type = int(m.fix_type)
            if m.fix_type >= 3:
                if r.gps_fix_s is None:
                    r.gps_fix_s = t
                    self.log(f"GPS fix {m.fix_type} ({m.satellites_visible} satellites) after {t:.1f} s")
            else:
                r.gps_fix_s = None
        elif ty == "ESTIMATOR_STATUS":
            r.estimator_flags = int(m.flags)
            if (m.flags & ESTIMATOR_NEEDED) == ESTIMATOR_NEEDED:
                if r.estimator_s is None:
                    r.estimator_s = t
                    self.log(f"estimator position (ESTIMATOR_STATUS flags {m.flags:#x}) after {t:.1f} s")
            else:
                r.estimator_s = None
        elif ty == "SYS_STATUS":
            if m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK:
                r.prearm_s = t if r.prearm_s is None else r.prearm_s
            else:
                r.prearm_s = None
        elif ty == "LOCAL_POSITION_NED" and r.local_position_s is None:
            r.local_position_s = t

    def done(self) -> bool:
        r = self.r
        return all(x is not None for x in (r.heartbeat_s, r.gps_fix_s, r.estimator_s, r.prearm_s, r.standby_s,
                                           r.local_position_s))


def wait_px4_ready(url: str, timeout_s: float = PX4_TIMEOUT_S, *, params: Optional[dict] = None,
                   log: Callable[[str], None] = lambda s: None, clock: Callable[[], float] = time.monotonic,
                   heartbeat_timeout_s: float = 15.0, restore_intervals: bool = True) -> Px4Readiness:
    """Listen on ``url`` until the PX4 autopilot there can arm (see the module docstring);
    :class:`NotReady` after ``timeout_s``. ``params`` (name -> value) are set first (the
    estimator takes its noise parameters while it runs). Asks for GPS_RAW_INT, SYS_STATUS,
    ESTIMATOR_STATUS at 2 Hz (``_wait_ready``)."""
    asked = ((MSG_GPS_RAW_INT, 2.0), (MSG_SYS_STATUS, 2.0), (MSG_ESTIMATOR_STATUS, 2.0))
    return _wait_ready(url, "PX4", "px4", _Px4Watch, Px4Readiness, asked, timeout_s, params=params, log=log,
                       clock=clock, heartbeat_timeout_s=heartbeat_timeout_s, restore_intervals=restore_intervals,
                       failure_text=Px4Readiness.last_failure_text)
