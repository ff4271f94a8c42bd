"""``fly``: the offboard loop against a MAVLink vehicle (the edge that owns time and I/O).

:func:`fly` sets the flight up (the link, discovery, the set-up conversation of
:mod:`offboard.flight.vehicle_setup`, the bus, real time) into a :class:`Connection`;
:class:`MavlinkFlight` then flies it in one thread, a stage at a time on every tick of the
:class:`~offboard.flight.timing.Scheduler` (cfg.controller.rate_hz):

    observe (what arrived, staleness, faults) -> mission -> controller and guard
    (:class:`~offboard.flight.cycle.CycleCommand`) -> send -> log

Receive times are arrival times (the loop reads while it waits for the tick); dt comes from
the vehicle's timestamps; on a cycle without a new state the last command is sent again (the
stream never gaps).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from offboard.mavlink import link as L
from offboard.control.attitude import manifold_bandwidth_rad_s
from offboard.control.base import Controller
from offboard.controllers import OURS, ControllerError, flight_controller
from offboard.flight.cycle import (TRACK_PHASES, CycleCommand, FlightResult, Record, RunOptions, flight_time_axis,
                                   progress_line, record_cycle, result_figures)
from offboard.flight.params import FlightConfig
from offboard.flight.safety import SafetyError, SafetyGuard
from offboard.flight.timing import LoopStats, Scheduler, VehicleClock
from offboard.flight.watches import SaturationWatch, StaleWatch, StreamSupervisor
from offboard.flight.mission import Ack, Mission, Observation, Phase
from offboard.flight.outputs import ENCODERS, torque_authority_nm
from offboard.flight.vehicle_setup import (FlightSetupError, VehicleChanges, angle_boost_off, firmware_version,
                                           hover_from_params, px4_torque_check, request_streams, thrust_semantics)
from offboard.flight.pacing import PACE_STALL_S, VehiclePacedClock
from offboard.process.quiet_gc import QuietGC
from offboard.process.rt import RealtimeError, policy_name, realtime
from offboard.process.rt import require as require_realtime
from offboard.core.trajectory import make_trajectory

# the `rates` output's attitude loop gain above which `fly` warns (docs/control.md, "Presets and tuning":
# Table 3's 38 rad/s made the bundled PX4-like rate loop oscillate by +-13 deg, 7.7 flies)
RATE_LOOP_BANDWIDTH_RAD_S = 12.0


@dataclass(frozen=True)
class Connection:
    """What the set-up leaves for the loop: the open link and its telemetry, the vehicle
    found, the thrust semantics agreed, the streams requested, the bus (or None)."""

    link: L.MavlinkLink
    agg: L.TelemetryAggregator
    stats: LoopStats
    feed: Callable[[list, float], None]  # what arrived, at its receive time -> agg, stats, streams
    flavour: str
    target: tuple[int, int]
    guid_thrust: Any  # ArduCopter's GUID_OPTIONS thrust bit as read (offboard.mavlink.link.thrust_field)
    streams: StreamSupervisor
    bus: Optional[Any]  # offboard.bus.zenoh_bus's flight bus
    t_start: float  # local clock at discovery


def fly(fcfg: FlightConfig, url: str, *, duration_s: Optional[float] = None,
        clock: Callable[[], float] = time.monotonic, interrupt: Callable[[], Optional[str]] = lambda: None,
        log: Callable[[str], None] = lambda s: None, signing_key: Optional[bytes] = None,
        tlog_path: Optional[Path] = None, progress_s: Optional[float] = None) -> FlightResult:
    """Fly the mission; FlightSetupError before anything was commanded, else a result.
    ``progress_s``: a ``log`` line this often within a phase (elapsed, phase, position error).
    ``signing_key`` (32 bytes, else ``link.key_file``): sign every frame (MAVLink 2).
    ``tlog_path``: record every frame sent and received there (pymavlink .tlog)."""
    cfg = fcfg.base
    lp, mp = fcfg.link, fcfg.mission
    output = cfg.controller.output
    lu = L.parse_url(url)  # LinkUrlError (a ValueError) for a bad one
    prio = cfg.controller.realtime_priority
    try:
        require_realtime(prio)  # asked for real time: fail now, before discovery, if it cannot be had
        controller = flight_controller(cfg)  # controller.law: built before anything is connected
    except (RealtimeError, ControllerError) as exc:
        raise FlightSetupError(str(exc)) from None
    if lu.kind in ("udpin", "tcpin") and lu.host == "0.0.0.0":
        log(f"warning: listening on every interface ({lu}); anyone who can reach port {lu.port} can feed us "
            f"telemetry: use 127.0.0.1 on one machine, MAVLink signing and a firewall otherwise")
    if output == "rates" and controller.name == OURS and (
            bw := manifold_bandwidth_rad_s(cfg.attitude)) > RATE_LOOP_BANDWIDTH_RAD_S:
        log(f"warning: the rates output's attitude loop gain is {bw:.0f} rad/s (attitude.gamma1, gamma2, eps), "
            f"above a PX4-tuned rate loop's {RATE_LOOP_BANDWIDTH_RAD_S:g} rad/s: the vehicle may oscillate")
    signing_key = _signing_key(lp, signing_key, log)
    link = L.MavlinkLink(clock, sysid=lp.sysid, compid=lp.compid, signing_key=signing_key,
                         signing_link_id=lp.signing_link_id, accept_unsigned=lp.accept_unsigned)
    try:
        link.open(lu)
        if tlog_path is not None:
            Path(tlog_path).parent.mkdir(parents=True, exist_ok=True)
            link.start_tlog(tlog_path)
    except (L.LinkError, OSError) as exc:
        link.close()
        raise FlightSetupError(str(exc)) from None
    t_start = clock()
    try:
        try:
            disc = link.wait_heartbeat(lp.heartbeat_timeout_s)
        except L.LinkTimeout as exc:
            raise FlightSetupError(f"{exc} (link.heartbeat_timeout_s; more with --set "
                                   f"link.heartbeat_timeout_s=60)") from None
        flavour = disc.flavour
        target = (disc.sysid, disc.compid)
        log(f"found {flavour} autopilot {disc.sysid}/{disc.compid} on {lu}")
        agg = L.TelemetryAggregator(target, own_sysid=lp.sysid, own_compid=lp.compid)
        stats = LoopStats(1.0 / cfg.controller.rate_hz)

        streams: list = [None]  # the StreamSupervisor, once the streams are requested

        def feed(msgs, rx_s):
            for m in msgs:
                if agg.update(m, rx_s) and streams[0] is not None:
                    streams[0].received(m.get_type(), rx_s)
                stats.received(m.get_type(), rx_s)

        link.on_message = lambda m: feed([m], clock())
        if flavour == "ardupilot" and output == "torque":
            raise FlightSetupError("ArduCopter does not take SET_ACTUATOR_CONTROL_TARGET (the torque output): "
                                   "fly it with --output rates or --output attitude")
        changes = VehicleChanges()
        try:
            try:
                version = firmware_version(link, flavour, log)
                if flavour == "px4" and output == "torque":
                    px4_torque_check(version, log)
                guid_thrust = thrust_semantics(link, flavour, output, mp.set_guid_options, version, changes, log)
                if flavour == "ardupilot" and mp.disable_angle_boost and output != "position":
                    angle_boost_off(link, changes, log)
                if mp.hover_throttle_param:
                    cfg = hover_from_params(link, flavour, cfg, log)
                    controller = flight_controller(cfg)  # again: its thrust curve is the vehicle's hover throttle
                requested = request_streams(link, lp, cfg, changes, log) if lp.request_intervals else {}
            except (L.LinkError, ControllerError) as exc:
                raise FlightSetupError(str(exc)) from None
            streams[0] = StreamSupervisor(requested)
            streams[0].start(clock())
            link.on_message = None
            bus = None
            if fcfg.bus.enabled:  # the Zenoh bus (offboard.bus.zenoh_bus); zenoh is imported only then
                from offboard.bus.zenoh_bus import BusError, open_flight_bus
                try:
                    bus = open_flight_bus(fcfg, disc.sysid, log)
                except BusError as exc:
                    raise FlightSetupError(str(exc)) from None
            try:
                # Only this thread goes real-time (the bus worker and Zenoh's runtime started above keep
                # normal scheduling); restored before outputs and plots are written.
                with realtime(prio) as policy:
                    if prio:
                        log(f"loop thread {policy}")
                    conn = Connection(link, agg, stats, feed, flavour, target, guid_thrust, streams[0], bus, t_start)
                    how = RunOptions(duration_s, clock, interrupt, log, progress_s)
                    return MavlinkFlight(conn, cfg, fcfg, controller, how).run()
            except RealtimeError as exc:
                raise FlightSetupError(str(exc)) from None
            finally:
                if bus is not None:
                    bus.close()
        finally:
            link.on_message = None
            changes.undo(link, mp.restore_on_exit, log)
    finally:
        link.close()


def _signing_key(lp, key: Optional[bytes], log) -> Optional[bytes]:
    """The signing secret: given, or read from ``link.key_file``; only its fingerprint is logged."""
    from offboard.mavlink.signing import SigningError, SigningKey, load_key

    if key is None and lp.key_file:
        try:
            key = load_key(lp.key_file).secret
        except SigningError as exc:
            raise FlightSetupError(str(exc)) from None
    if key is not None:
        log(f"MAVLink 2 signing on (key {SigningKey(key).fingerprint}, link id {lp.signing_link_id}"
            f"{', unsigned frames accepted' if lp.accept_unsigned else ''})")
    return key


def _link_fault(link, agg, reboots0: int) -> Optional[str]:
    """Faults of the link itself that must end the flight: the vehicle rebooted (its boot
    clock went back; documented choice: fail safe, not re-run the mission), or a second
    source answers with the target's sysid/compid (the controller will not fly on mixed
    telemetry)."""
    if agg.counters.reboots > reboots0:
        return "vehicle rebooted (its boot clock went back): failing safe"
    if link.second_source:
        return (f"a second source at {link.second_source_addr} answers as {link.target[0]}/{link.target[1]}: "
                f"not flying on mixed telemetry")
    return None


class MavlinkFlight:
    """One flight on a :class:`Connection`: :meth:`run` ticks :meth:`cycle` to the mission's
    end and returns the :class:`~offboard.flight.cycle.FlightResult`."""

    def __init__(self, conn: Connection, cfg, fcfg: FlightConfig, controller: Controller, how: RunOptions) -> None:
        self.conn, self.cfg, self.how = conn, cfg, how
        self.sp, mp = fcfg.safety, fcfg.mission
        traj = make_trajectory(cfg.trajectory)
        if conn.bus is not None:
            traj = conn.bus.wrap(traj)  # switchable by <ns>/cmd/trajectory
        duration = how.duration_s or mp.duration_s or cfg.sim.duration_s
        self.mission = Mission(mp, conn.flavour, traj, duration, self.sp.failsafe_mode,
                               autopilot_takeoff=cfg.controller.output == "position" and conn.flavour == "ardupilot")
        self.encoder = ENCODERS[cfg.controller.output]
        self.guard = SafetyGuard(self.sp)
        self.stale = StaleWatch(self.sp.stale_after_s)  # the attitude (the state's time)
        self.stale_pos = StaleWatch(self.sp.stale_after_s)  # the position, on its own
        self.satwatch = SaturationWatch(self.sp.saturation_window_s, self.sp.saturation_fraction_max)
        self.sat_reason: Optional[str] = None
        self.reboots0 = conn.agg.counters.reboots
        self.rec = Record()
        self.mode_changes: list[dict] = []
        self.last_mode: Optional[str] = None
        self.period_s = 1.0 / cfg.controller.rate_hz
        # controller.clock vehicle: deadlines on the vehicle's time (offboard.flight.pacing); the rest local
        self.pace = (VehiclePacedClock(how.clock, self.period_s, PACE_STALL_S)
                     if cfg.controller.clock == "vehicle" else None)
        self.step = CycleCommand(controller, self.guard, VehicleClock(cfg.controller.dt_max_s),
                                 torque_authority_nm(cfg.vehicle), mp.ground_idle_thrust,
                                 carry_reference=cfg.controller.output == "position")
        self.last_hb = -math.inf
        self.last_progress = -math.inf
        self.prev_phase: Optional[Phase] = None

    def _sleep(self, seconds: float) -> None:
        """Wait on the socket; timestamp what arrives."""
        c, pace = self.conn, self.pace
        c.link._wait(seconds if pace is None else pace.to_wall_s(seconds))  # noqa: SLF001 - MavlinkLink lacks a public wait
        c.feed(c.link.poll(), self.how.clock())
        if pace is not None and c.agg.attitude is not None:
            pace.observe(c.agg.attitude.t_s, c.agg.attitude.rx_s)

    def run(self) -> FlightResult:
        quiet_gc = QuietGC(min(0.004, 0.3 * self.period_s))  # no full-collection pauses on deadlines
        with quiet_gc:
            # The grid starts after QuietGC's entry collection (tens of ms in a fresh process),
            # so that set-up is not counted as missed deadlines.
            sched = Scheduler(self.period_s, self.how.clock if self.pace is None else self.pace, self._sleep)
            while True:
                k = sched.wait()
                act = self.cycle(k, sched)
                quiet_gc.idle(self._slack_s(sched))
                if act.finished:
                    break
        return self._result(k, sched, act.exit_code, act.reason)

    def _slack_s(self, sched: Scheduler) -> float:
        if self.pace is None:
            return sched.deadline() - self.how.clock()
        return self.pace.to_wall_s(sched.deadline() - self.pace())

    def cycle(self, k: int, sched: Scheduler):
        """One tick: observe -> mission -> command -> send -> log. Returns the mission's act."""
        c, clock = self.conn, self.how.clock
        t_cycle = clock()
        c.stats.cycle(k, t_cycle)
        state, fresh, obs = self._observe(t_cycle)
        if c.bus is not None:  # commands, gain changes (a new controller), operator requests; non-blocking
            self.step.controller, operator = c.bus.poll(k, self.mission, self.step.controller, state)
            obs = replace(obs, operator=operator)
        act = self.mission.step(obs)
        if c.bus is not None:
            c.bus.acted(k, act)
        self._phase_log(act, state, t_cycle)
        act, cmd, out, dt, new_state = self.step.decide(act, obs, state, fresh, self.mission)
        self._watch_saturation(act, cmd, out, new_state, t_cycle)
        act, t_tx = self._send(act, cmd, obs, new_state)
        record_cycle(self.rec, wall=t_cycle - c.t_start, tick=k, act=act, state=state, new_state=bool(new_state),
                     fly0=self.mission.fly_epoch_vehicle_s, dt=dt, out=self.step.logged_output(out, act), cmd=cmd,
                     work_ms=(clock() - t_cycle) * 1e3,
                     latency_ms=np.nan if (t_tx is None or not new_state) else (t_tx - t_cycle) * 1e3)
        if c.bus is not None:  # queued for the bus's publisher thread
            c.bus.cycle(k, t_cycle - c.t_start, state, c.agg.armed, c.agg.mode, act, out, self.mission, c.stats,
                        sched.missed)
        c.stats.work(clock() - t_cycle)
        return act

    def _observe(self, t_cycle: float):
        """(state, fresh, Observation): what arrived, the heartbeat and mode, staleness, the
        link's faults and the guard's state check, for the mission."""
        c, agg, sp = self.conn, self.conn.agg, self.sp
        c.feed(c.link.poll(), t_cycle)
        if t_cycle - self.last_hb >= 1.0:
            c.link.send_heartbeat()
            self.last_hb = t_cycle
        hb = agg.heartbeat
        if hb is not None and hb.mode != self.last_mode:
            self.last_mode = hb.mode
            self.mode_changes.append({"t": round(t_cycle - c.t_start, 3), "mode": hb.mode})
            self.how.log(f"mode {hb.mode}")
        state = agg.state()
        self.stale.observe(None if state is None else state.t_s, t_cycle)
        self.stale_pos.observe(None if agg.position is None else agg.position.t_s, t_cycle)
        fresh = state is not None and not self.stale.stale(t_cycle) and not self.stale_pos.stale(t_cycle)
        for mid, hz in c.streams.due(t_cycle):  # a stream behind its rate: ask again (counted)
            c.link.send(c.link.codec.set_message_interval(c.target[0], c.target[1], mid, 1e6 / hz))
        phase_now = self.mission.phase
        error = _link_fault(c.link, agg, self.reboots0) or (self.sat_reason if phase_now in TRACK_PHASES else None)
        if state is not None and not fresh:
            c.stats.stale_cycles += 1
            if phase_now != Phase.WAIT_ESTIMATE and error is None:
                error = _stale_reason(agg, t_cycle, sp.stale_after_s)
        if state is not None and fresh:
            try:
                self.guard.check_state(state, in_flight=phase_now in TRACK_PHASES)
            except SafetyError as exc:
                error = str(exc)
        obs = Observation(
            now_s=t_cycle, state=state, fresh=fresh, armed=agg.armed, mode=agg.mode,
            landed_state=None if agg.landed is None else agg.landed.landed_state,
            acks={cmd: Ack(a.rx_s, a.result) for cmd, a in agg.acks.items()},
            interrupt=self.how.interrupt(), error=error,
            texts=tuple((t.rx_s, t.text) for t in agg.statustexts),
            missing=_missing(agg) if state is None else "")
        return state, fresh, obs

    def _phase_log(self, act, state, t_cycle: float) -> None:
        """A line on each phase change, and every ``progress_s`` within one."""
        ps, log = self.how.progress_s, self.how.log
        if ps and act.phase == self.prev_phase and t_cycle - self.last_progress >= ps:
            self.last_progress = t_cycle
            log(progress_line(t_cycle - self.conn.t_start, act, state, self.step.last_out))
        if act.phase != self.prev_phase:
            self.last_progress = t_cycle
            log(f"phase {act.phase.value}" + (f": {act.reason}" if act.phase == Phase.FAILSAFE else ""))
            if self.prev_phase == Phase.WAIT_ESTIMATE:
                self.conn.streams.begin_flight(t_cycle)
            self.prev_phase = act.phase

    def _watch_saturation(self, act, cmd, out, new_state, t_cycle: float) -> None:
        """Sustained saturation in flight becomes the next cycle's failsafe reason."""
        if not (new_state and out is not None and cmd is not None and act.phase in TRACK_PHASES
                and not act.ground_hold):
            return
        sp, lim = self.sp, out.limits
        off_track = (float(np.linalg.norm(out.e_pos_ned_m)) > sp.saturation_err_m
                     or float(np.linalg.norm(out.e_att)) > sp.saturation_att_err)
        self.sat_reason = self.satwatch.observe(t_cycle, off_track if self.step.carry_reference else bool(
            lim.thrust_clamped or lim.tilt_clamped or lim.torque_clamped
            or cmd.thrust_norm >= sp.thrust_max_norm or off_track))

    def _send(self, act, cmd, obs, new_state):
        """The setpoint and the mission's COMMAND_LONG on the link: (act, send time or None)."""
        c = self.conn
        t_tx = None
        if cmd is not None:
            try:
                c.link.send(self.encoder(c.link.codec, c.target, c.link.time_boot_ms(), cmd, c.flavour,
                                         c.guid_thrust))
            except L.ThrustSemanticsError as exc:
                act = self.mission.step(replace(obs, error=str(exc)))
            else:
                t_tx = self.how.clock()
                rx = None
                if new_state and c.agg.attitude is not None and c.agg.position is not None:
                    rx = max(c.agg.attitude.rx_s, c.agg.position.rx_s)
                c.stats.command_sent(rx, t_tx)
                self.step.last_cmd = cmd
        if act.command is not None:
            c.link.send(c.link.codec.command_long(c.target[0], c.target[1], act.command[0], act.command[1]))
        return act, t_tx

    def _result(self, k: int, sched: Scheduler, result_code: int, reason: str) -> FlightResult:
        c, clock, mission = self.conn, self.how.clock, self.mission
        c.stats.missed = sched.missed
        if c.bus is not None:
            c.bus.finish(k, clock() - c.t_start, mission.phase.value, c.agg.armed, c.agg.mode, mission, c.stats,
                         sched.missed, result_code, reason)
        cols = flight_time_axis({name: np.asarray(v) for name, v in self.rec.columns.items()},
                                mission.fly_epoch_vehicle_s)
        loop = c.stats.as_dict()
        loop["telemetry"] = vars(c.agg.counters)  # what the aggregator rejected, and why
        loop["telemetry"]["streams"] = c.streams.as_dict(clock())  # per stream: rate, longest gap, re-requests
        loop["signing"] = c.link.codec.signing_counters()
        loop["second_source"] = c.link.second_source
        loop["foreign_datagrams"] = c.link.foreign_datagrams
        loop["saturation_fraction"] = self.satwatch.fraction
        loop["scheduling"] = policy_name()
        return FlightResult(result_code, reason, result_figures(cols, self.cfg), loop, self.mode_changes,
                            [{"t": round(t - c.t_start, 3), "phase": p.value} for t, p in mission.history],
                            cols, c.flavour, clock() - c.t_start)


def _missing(agg) -> str:
    """What the vehicle has not sent yet, for the estimate time-out's reason."""
    gone = [what for what, got in (("attitude (ATTITUDE_QUATERNION, ATTITUDE or ODOMETRY)", agg.attitude),
                                   ("position (LOCAL_POSITION_NED or ODOMETRY)", agg.position),
                                   ("HEARTBEAT", agg.heartbeat)) if got is None]
    return "no " + " and no ".join(gone) if gone else ""


def _stale_reason(agg, now_s: float, limit_s: float) -> str:
    old = [f"{s.source} {now_s - s.rx_s:.2f} s old" for s in (agg.attitude, agg.position)
           if s is not None and now_s - s.rx_s > limit_s]
    return f"telemetry stale: {', '.join(old) or 'no new sample'} (safety.stale_after_s {limit_s:g})"
