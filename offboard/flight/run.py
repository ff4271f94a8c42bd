"""``fly``: the offboard loop against a MAVLink vehicle (the edge that owns time and I/O).

One thread. Every tick of the :class:`~offboard.flight.loop.Scheduler` (cfg.controller.rate_hz):
read what arrived (while waiting for the tick, so receive times are arrival times), build
an :class:`~offboard.flight.mission.Observation`, step the mission, run the controller on a new state
(dt from the vehicle's timestamps), guard the command, send it, log the cycle.
On a cycle without a new state the last command is sent again (the stream never gaps).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from offboard.mavlink import link as L
from offboard.control.attitude import manifold_bandwidth_rad_s
from offboard.control.base import Controller
from offboard.controllers import OURS, ControllerError, flight_controller
from offboard.flight.params import FlightConfig
from offboard.flight.loop import (Command, LoopStats, QuietGC, SafetyError, SafetyGuard, SaturationWatch, Scheduler,
                                  StaleWatch, StreamSupervisor, VehicleClock)
from offboard.core.metrics import flight_figures
from offboard.flight.mission import PHASE_CODE, Ack, Mission, Observation, Phase, Setpoint
from offboard.core.geometry import yaw_of_q
from offboard.flight.outputs import ENCODERS, command_of, ground_command, idle_command, torque_authority_nm
from offboard.flight.setup import (FlightSetupError, VehicleChanges, angle_boost_off, firmware_version,
                                   hover_from_params, px4_torque_check, request_streams, thrust_semantics)
from offboard.flight.pacing import PACE_STALL_S, VehiclePacedClock
from offboard.flight.rt import RealtimeError, policy_name, realtime
from offboard.flight.rt import require as require_realtime
from offboard.core.trajectory import make_trajectory
from offboard.core.types import ControlOutput, Reference

# the `rates` output's attitude loop gain above which `fly` warns (docs/control.md, "Presets and tuning":
# Table 3's 38 rad/s made the bundled PX4-like rate loop oscillate by +-13 deg, 7.7 flies)
RATE_LOOP_BANDWIDTH_RAD_S = 12.0


TRACK_PHASES = (Phase.TAKEOFF, Phase.FLY)


@dataclass
class CycleCommand:
    """What one cycle sends, the same for the pymavlink and the MAVSDK runners: while the
    mission tracks, the controller runs on each new vehicle state and the last command is
    repeated between states; on the ground the idle command; every command passes the
    safety guard, and a refusal goes to the mission at once (its FAILSAFE act is returned).
    ``controller`` may be replaced between cycles (a gain change over the bus)."""

    controller: Controller
    guard: SafetyGuard
    vclock: VehicleClock
    authority: tuple
    idle_thrust: float
    carry_reference: bool = False  # the `position` output: the command carries the reference
    last_state_t: Optional[float] = None
    last_cmd: Optional[Command] = None  # the last command actually sent (set by the runner)
    last_out: Optional[ControlOutput] = None

    def decide(self, act, obs, state, fresh: bool, mission: Mission):
        """(act, cmd, out, dt, new_state) for this cycle; cmd None: send nothing."""
        new_state = state is not None and state.t_s != self.last_state_t
        cmd = out = None
        dt = 0.0
        if act.setpoint == Setpoint.TRACK and fresh and act.reference is not None:
            if new_state:
                dt = self.vclock.step(state.t_s)
                self.last_state_t = state.t_s
                out = self.controller.update(state, act.reference, dt, hold=act.ground_hold)
                self.last_out = out
                if not out.valid:
                    raw = _nan_command()
                elif self.carry_reference:  # the autopilot flies the reference itself
                    raw = replace(command_of(out, self.authority), reference=act.reference)
                elif act.ground_hold:
                    raw = ground_command(out.thrust_norm, yaw_of_q(state.q_wxyz))
                else:
                    raw = command_of(out, self.authority)
            else:
                raw = self.last_cmd
            if raw is not None:
                try:
                    cmd = self.guard.filter(raw, in_flight=act.phase in TRACK_PHASES or act.phase == Phase.FAILSAFE)
                except SafetyError as exc:
                    act = mission.step(replace(obs, error=str(exc)))
        elif act.setpoint == Setpoint.IDLE and fresh:
            if new_state:
                self.vclock.step(state.t_s)
                self.last_state_t = state.t_s
            cmd = idle_command(self.idle_thrust)
            if self.carry_reference:  # the autopilot's own position control: stay where it is
                z = np.zeros(3)
                cmd = replace(cmd, reference=Reference(state.pos_ned_m.copy(), z, z, yaw_rad=yaw_of_q(state.q_wxyz)))
        return act, cmd, out, dt, new_state

    def logged_output(self, out, act):
        """The controller output a CSV row shows: this cycle's, else the last one while tracking."""
        return out if out is not None else (self.last_out if act.setpoint == Setpoint.TRACK else None)


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    figures: dict
    loop: dict
    mode_changes: list
    phases: list
    columns: dict = field(default_factory=dict)
    flavour: str = ""
    wall_s: float = 0.0


class Record:
    def __init__(self) -> None:
        self.columns: dict[str, list] = {}

    def add(self, **values) -> None:
        for k, v in values.items():
            self.columns.setdefault(k, []).append(v)


_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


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
    encoder = ENCODERS[output]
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
                requested = request_streams(link, lp, cfg, changes, log) if lp.request_intervals else {}
            except L.LinkError as exc:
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
                    return _run(link, agg, stats, feed, cfg, fcfg, flavour, target, encoder, guid_thrust, duration_s,
                                clock, interrupt, log, t_start, controller, bus=bus, streams=streams[0],
                                progress_s=progress_s)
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


def _run(link, agg, stats, feed, cfg, fcfg, flavour, target, encoder, guid_thrust, duration_s,
         clock, interrupt, log, t_start, controller: Controller, bus=None,
         streams: Optional[StreamSupervisor] = None,
         progress_s: Optional[float] = None) -> FlightResult:
    sp, mp = fcfg.safety, fcfg.mission
    traj = make_trajectory(cfg.trajectory)
    if bus is not None:
        traj = bus.wrap(traj)  # switchable by <ns>/cmd/trajectory
    duration = duration_s or mp.duration_s or cfg.sim.duration_s
    mission = Mission(mp, flavour, traj, duration, sp.failsafe_mode,
                      autopilot_takeoff=cfg.controller.output == "position" and flavour == "ardupilot")
    authority = torque_authority_nm(cfg.vehicle)
    guard = SafetyGuard(sp)
    vclock = VehicleClock(cfg.controller.dt_max_s)
    stale = StaleWatch(sp.stale_after_s)  # the attitude (the state's time)
    stale_pos = StaleWatch(sp.stale_after_s)  # the position, on its own
    streams = streams or StreamSupervisor({})
    satwatch = SaturationWatch(sp.saturation_window_s, sp.saturation_fraction_max)
    sat_reason: Optional[str] = None
    reboots0 = agg.counters.reboots
    rec = Record()
    mode_changes: list[dict] = []
    last_mode: Optional[str] = None

    period_s = 1.0 / cfg.controller.rate_hz
    # controller.clock vehicle: deadlines on the vehicle's time (offboard.flight.pacing); the rest local
    pace = VehiclePacedClock(clock, period_s, PACE_STALL_S) if cfg.controller.clock == "vehicle" else None

    def sleep(seconds: float) -> None:  # wait on the socket; timestamp what arrives
        wait_s = seconds if pace is None else pace.to_wall_s(seconds)
        link._wait(wait_s)  # noqa: SLF001 - see report: MavlinkLink lacks a public wait
        feed(link.poll(), clock())
        if pace is not None and agg.attitude is not None:
            pace.observe(agg.attitude.t_s, agg.attitude.rx_s)

    step = CycleCommand(controller, guard, vclock, authority, mp.ground_idle_thrust,
                        carry_reference=cfg.controller.output == "position")
    last_hb = -math.inf
    last_progress = -math.inf
    prev_phase = None
    result_code, reason = 1, "loop ended"
    quiet_gc = QuietGC(min(0.004, 0.3 * period_s))  # no full-collection pauses on deadlines
    with quiet_gc:
        # The grid starts after QuietGC's entry collection (tens of ms in a fresh process),
        # so that set-up is not counted as missed deadlines.
        sched = Scheduler(period_s, clock if pace is None else pace, sleep)
        while True:
            k = sched.wait()
            t_cycle = clock()
            stats.cycle(k, t_cycle)
            feed(link.poll(), t_cycle)
            if t_cycle - last_hb >= 1.0:
                link.send_heartbeat()
                last_hb = t_cycle
            hb = agg.heartbeat
            if hb is not None and hb.mode != last_mode:
                last_mode = hb.mode
                mode_changes.append({"t": round(t_cycle - t_start, 3), "mode": hb.mode})
                log(f"mode {hb.mode}")
            state = agg.state()
            stale.observe(None if state is None else state.t_s, t_cycle)
            stale_pos.observe(None if agg.position is None else agg.position.t_s, t_cycle)
            fresh = state is not None and not stale.stale(t_cycle) and not stale_pos.stale(t_cycle)
            for mid, hz in streams.due(t_cycle):  # a stream behind its rate: ask again (counted)
                link.send(link.codec.set_message_interval(target[0], target[1], mid, 1e6 / hz))
            phase_now = mission.phase
            error = _link_fault(link, agg, reboots0) or (sat_reason if phase_now in TRACK_PHASES else None)
            if state is not None and not fresh:
                stats.stale_cycles += 1
                if phase_now != Phase.WAIT_ESTIMATE and error is None:
                    error = _stale_reason(agg, t_cycle, sp.stale_after_s)
            if state is not None and fresh:
                try:
                    guard.check_state(state, in_flight=phase_now in TRACK_PHASES)
                except SafetyError as exc:
                    error = str(exc)
            obs = Observation(
                now_s=t_cycle, state=state, fresh=fresh, armed=agg.armed, mode=agg.mode,
                landed_state=None if agg.landed is None else agg.landed.landed_state,
                acks={c: Ack(a.rx_s, a.result) for c, a in agg.acks.items()},
                interrupt=interrupt(), error=error,
                texts=tuple((t.rx_s, t.text) for t in agg.statustexts),
                missing=_missing(agg) if state is None else "")
            if bus is not None:  # commands, gain changes (a new controller), operator requests; non-blocking
                step.controller, operator = bus.poll(k, mission, step.controller, state)
                obs = replace(obs, operator=operator)
            act = mission.step(obs)
            if bus is not None:
                bus.acted(k, act)
            if progress_s and act.phase == prev_phase and t_cycle - last_progress >= progress_s:
                last_progress = t_cycle
                log(progress_line(t_cycle - t_start, act, state, step.last_out))
            if act.phase != prev_phase:
                last_progress = t_cycle
                log(f"phase {act.phase.value}" + (f": {act.reason}" if act.phase == Phase.FAILSAFE else ""))
                if prev_phase == Phase.WAIT_ESTIMATE:
                    streams.begin_flight(t_cycle)
                prev_phase = act.phase
            act, cmd, out, dt, new_state = step.decide(act, obs, state, fresh, mission)
            if new_state and out is not None and cmd is not None and act.phase in TRACK_PHASES \
                    and not act.ground_hold:
                lim = out.limits
                off_track = (float(np.linalg.norm(out.e_pos_ned_m)) > sp.saturation_err_m
                             or float(np.linalg.norm(out.e_att)) > sp.saturation_att_err)
                sat_reason = satwatch.observe(t_cycle, off_track if step.carry_reference else bool(
                    lim.thrust_clamped or lim.tilt_clamped or lim.torque_clamped
                    or cmd.thrust_norm >= sp.thrust_max_norm or off_track))
            t_tx = None
            if cmd is not None:
                try:
                    link.send(encoder(link.codec, target, link.time_boot_ms(), cmd, flavour, guid_thrust))
                except L.ThrustSemanticsError as exc:
                    act = mission.step(replace(obs, error=str(exc)))
                else:
                    t_tx = clock()
                    rx = None
                    if new_state and agg.attitude is not None and agg.position is not None:
                        rx = max(agg.attitude.rx_s, agg.position.rx_s)
                    stats.command_sent(rx, t_tx)
                    step.last_cmd = cmd
            if act.command is not None:
                link.send(link.codec.command_long(target[0], target[1], act.command[0], act.command[1]))
            # log the cycle
            o = step.logged_output(out, act)
            record_cycle(rec, wall=t_cycle - t_start, tick=k, act=act, state=state, new_state=bool(new_state),
                         fly0=mission.fly_epoch_vehicle_s, dt=dt, out=o, cmd=cmd, work_ms=(clock() - t_cycle) * 1e3,
                         latency_ms=np.nan if (t_tx is None or not new_state) else (t_tx - t_cycle) * 1e3)
            if bus is not None:  # queued for the bus's publisher thread
                bus.cycle(k, t_cycle - t_start, state, agg.armed, agg.mode, act, out, mission, stats, sched.missed)
            stats.work(clock() - t_cycle)
            quiet_gc.idle(sched.deadline() - clock() if pace is None else pace.to_wall_s(sched.deadline() - pace()))
            if act.finished:
                result_code, reason = act.exit_code, act.reason
                break
    stats.missed = sched.missed
    if bus is not None:
        bus.finish(k, clock() - t_start, mission.phase.value, agg.armed, agg.mode, mission, stats, sched.missed,
                   result_code, reason)
    cols = flight_time_axis({k: np.asarray(v) for k, v in rec.columns.items()}, mission.fly_epoch_vehicle_s)
    figures = result_figures(cols, cfg)
    loop = stats.as_dict()
    loop["telemetry"] = vars(agg.counters)  # what the aggregator rejected, and why
    loop["telemetry"]["streams"] = streams.as_dict(clock())  # per stream: rate, longest gap, re-requests
    loop["signing"] = link.codec.signing_counters()
    loop["second_source"] = link.second_source
    loop["foreign_datagrams"] = link.foreign_datagrams
    loop["saturation_fraction"] = satwatch.fraction
    loop["scheduling"] = policy_name()
    return FlightResult(result_code, reason, figures, loop, mode_changes,
                        [{"t": round(t - t_start, 3), "phase": p.value} for t, p in mission.history],
                        cols, flavour, clock() - t_start)


def progress_line(elapsed_s: float, act, state, out) -> str:
    """A line while a phase goes on: elapsed wall time, phase, position error now (from the
    reference, else from the controller's last output)."""
    err = None
    if state is not None and act.reference is not None:
        err = float(np.linalg.norm(state.pos_ned_m - act.reference.pos_ned_m))
    elif out is not None:
        err = float(np.linalg.norm(out.e_pos_ned_m))
    what = f", position error {err:.3g} m" if err is not None and math.isfinite(err) else ""
    t = f", t = {act.traj_t_s:.1f} s" if act.traj_t_s is not None else ""
    return f"{elapsed_s:5.0f} s  {act.phase.value}{t}{what}"


def flight_time_axis(cols: dict, fly0: Optional[float]) -> dict:
    """flight.csv's ``t``: the vehicle's clock from the start of FLY (negative before it), one
    monotonic axis through every phase (during a flight the mission sees the reference's own
    clock, which waits on the ground and restarts at FLY). A flight that never reached FLY
    counts from its first tracked cycle; rows without a state keep NaN."""
    if not cols or "t_vehicle" not in cols:
        return cols
    tv = np.asarray(cols["t_vehicle"], dtype=float)
    if fly0 is None:
        track = np.isin(cols["phase"], [PHASE_CODE[p] for p in TRACK_PHASES]) & np.isfinite(tv)
        if not track.any():
            return cols
        fly0 = float(tv[track][0])
    return {**cols, "t": tv - fly0}


def record_cycle(rec: Record, *, wall, tick, act, state, new_state, fly0, dt, out, cmd, work_ms,
                 latency_ms) -> None:
    """One row of flight.csv (shared by the pymavlink and the MAVSDK runners)."""
    o, ref = out, act.reference
    rec.add(
        wall=wall, tick=tick, phase=PHASE_CODE[act.phase], phase_name=act.phase.value, new_state=bool(new_state),
        t_vehicle=np.nan if state is None else state.t_s,
        t=(state.t_s - fly0) if (state is not None and fly0 is not None)
        else (np.nan if act.traj_t_s is None else act.traj_t_s),
        dt=dt, pos=_NAN3 if state is None else state.pos_ned_m, vel=_NAN3 if state is None else state.vel_ned_m_s,
        q=_NAN4 if state is None else state.q_wxyz, rate=_NAN3 if state is None else state.rate_frd_rad_s,
        ref_pos=_NAN3 if ref is None else ref.pos_ned_m, ref_vel=_NAN3 if ref is None else ref.vel_ned_m_s,
        q_d=_NAN4 if o is None else o.q_d_wxyz, e_pos=_NAN3 if o is None else o.e_pos_ned_m,
        e_vel=_NAN3 if o is None else o.e_vel_ned_m_s, e_att=_NAN3 if o is None else o.e_att,
        s=_NAN3 if o is None else o.s, K_hat=_NAN3 if o is None else o.K_hat,
        n_hat=_NAN3 if o is None else o.n_hat, d_hat=_NAN3 if o is None else o.d_hat,
        thrust_n=np.nan if o is None else o.thrust_n, torque=_NAN3 if o is None else o.torque_frd_nm,
        saturated=bool(o is not None and (o.limits.thrust_clamped or o.limits.tilt_clamped
                                          or o.limits.torque_clamped)),
        cmd_rate=_NAN3 if cmd is None else cmd.rate_frd_rad_s, cmd_q=_NAN4 if cmd is None else cmd.q_d_wxyz,
        cmd_torque=_NAN3 if cmd is None else cmd.torque_norm,
        cmd_thrust=np.nan if cmd is None else cmd.thrust_norm,
        work_ms=work_ms, latency_ms=latency_ms,
    )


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


def _nan_command() -> Command:
    n = np.full(3, np.nan)
    return Command(n, np.full(4, np.nan), math.nan, n, math.nan)


def result_figures(cols: dict, cfg) -> dict:
    """The figures of ``simulate`` over the FLY phase's fresh cycles (t = trajectory clock)."""
    if not cols:
        return {}
    sel = (cols["phase"] == PHASE_CODE[Phase.FLY]) & cols["new_state"].astype(bool)
    sel &= np.isfinite(cols["e_pos"]).all(axis=1)
    K0 = float(min(cfg.attitude.K_hat0))
    # A flight shorter than twice the preset's settle time is judged on its second half
    # (the mission takes off to the trajectory's start, so there is no initial offset).
    t_fly = cols["t"][sel]
    span = float(t_fly[-1] - t_fly[0]) if len(t_fly) > 1 else 0.0
    settle = min(cfg.sim.settle_time_s, 0.5 * span)
    att_settle = min(cfg.sim.att_settle_time_s, 0.5 * span)
    f = flight_figures(cols["t"][sel], cols["e_pos"][sel], cols["e_att"][sel], cols["s"][sel],
                       cols["torque"][sel], cols["K_hat"][sel] if sel.any() else np.zeros((1, 3)),
                       cols["n_hat"][sel] if sel.any() else np.zeros((1, 3)), cols["saturated"][sel],
                       cols["pos"][sel], t_fly[0] + settle if span else settle,
                       t_fly[0] + att_settle if span else att_settle,
                       cfg.acceptance.reach_threshold, cfg.attitude.mu1, K0, 0,
                       bool(sel.any() and not np.isfinite(cols["cmd_thrust"][sel]).all()))
    return {**f.as_dict(), "settle_time_s": settle, "att_settle_time_s": att_settle}


SAFE_END_REASONS = ("landed", "holding")  # FlightResult.reason of a flight that ended as planned


def accepted(figures: dict, cfg, reason: str) -> bool:
    """The acceptance bounds, for a flight that ended as planned (``reason`` "landed" or
    "holding"; a failsafe, a timeout or an interrupt is never accepted, however well it
    tracked before). The ``position`` output (the autopilot's own position control) is
    judged on position alone (the controller's attitude error is not what it flies)."""
    if reason not in SAFE_END_REASONS:
        return False
    acc = cfg.acceptance
    pos_ok = bool(figures and not figures.get("nan") and figures.get("pos_rmse_settled_m") is not None
                  and figures["pos_rmse_settled_m"] <= acc.pos_rmse_settled_m_max)
    if cfg.controller.output == "position":
        return pos_ok
    return bool(pos_ok and figures.get("att_err_max_settled") is not None
                and figures["att_err_max_settled"] <= acc.att_err_max_settled_max)


