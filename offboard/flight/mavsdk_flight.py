"""``--backend mavsdk``: the offboard loop over MAVSDK 4.1 (``mavsdk.asyncio``), the only
module that imports mavsdk.

Same pure pieces as the pymavlink runner (:mod:`offboard.flight.mavlink_flight`; the shared cycle in :mod:`offboard.flight.cycle`): the mission state
machine, the controller, the safety guard, stale watch, vehicle clock, LoopStats, the CSV row
(:func:`offboard.flight.cycle.record_cycle`) and the figures. What differs is the edge:

- telemetry: MAVSDK subscriptions (position/velocity NED, attitude quaternion, angular
  velocity body, armed, flight mode, landed state), each drained by an asyncio task into
  :class:`_Telemetry`; the state's time is the quaternion's ``timestamp_us`` (the vehicle's
  ATTITUDE_QUATERNION.time_boot_ms, so ``--speed K`` still works); position/velocity carry no
  timestamp, so their *receive* time is only used for staleness. If ``timestamp_us`` is 0 the
  receive time stands in (said once in the log);
- setpoints: ``offboard.set_attitude_rate(AttitudeRate(deg/s, thrust 0..1))`` for
  ``rates``, ``offboard.set_attitude(Attitude(deg, thrust 0..1))`` for ``attitude`` (degrees
  only here; ``torque`` is not offered: PX4 >= 1.14 ignores actuator controls);
- the mission's COMMAND_LONGs are executed as MAVSDK calls in background tasks: ARM_DISARM ->
  ``action.arm()/disarm()``, DO_SET_MODE OFFBOARD/HOLD/LAND -> ``offboard.start()``,
  ``action.hold()``, ``action.land()``; their result stands in for the COMMAND_ACK (0 on
  success, else MAV_RESULT_FAILED), confirmation is still by HEARTBEAT mode / armed;
- the loop: a compact asyncio runner (absolute deadlines, ``asyncio.sleep``), because the
  pymavlink runner waits on its own socket between ticks.

PX4 flavour only (MAVSDK's flight-mode names are PX4's).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Callable, Optional

import numpy as np

from offboard.mavlink import link as L
from offboard.mavlink import modes
from offboard.controllers import ControllerError, flight_controller
from offboard.flight.cycle import (TRACK_PHASES, CycleCommand, FlightResult, Record, RunOptions, flight_time_axis,
                                   record_cycle, result_figures)
from offboard.flight.vehicle_setup import FlightSetupError
from offboard.flight.params import FlightConfig
from offboard.core.geometry import q_to_euler_rpy
from offboard.flight.safety import Command, SafetyError, SafetyGuard
from offboard.flight.timing import LoopStats, VehicleClock
from offboard.flight.watches import StaleWatch
from offboard.flight.mission import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, Ack, Mission, Observation, Phase
from offboard.flight.outputs import torque_authority_nm
from offboard.process.rt import RealtimeError, policy_name, realtime
from offboard.process.rt import require as require_realtime
from offboard.core.trajectory import make_trajectory
from offboard.core.types import VehicleState

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_FAILED = 4
FLAVOUR = "px4"
OUTPUTS = ("rates", "attitude")


class _Telemetry:
    """The latest of each subscription (written by the subscription tasks, read per cycle)."""

    def __init__(self, stats: LoopStats, clock: Callable[[], float]) -> None:
        self.stats, self.clock = stats, clock
        self.pos = self.vel = None
        self.pos_rx: Optional[float] = None
        self.q = None
        self.q_t: Optional[float] = None  # vehicle clock [s]
        self.q_rx: Optional[float] = None
        self.rate = None
        self.armed: Optional[bool] = None
        self.mode: Optional[str] = None
        self.landed: Optional[int] = None
        self.rx_time_fallback = False

    def state(self) -> Optional[VehicleState]:
        """Position and velocity aligned to the attitude's vehicle timestamp. MAVSDK's
        PositionVelocityNed carries no timestamp and arrives on its own stream, so at a cycle the
        latest position may be a sample older or newer than the latest attitude (10 ms at
        100 Hz: about 8 mm of apparent error at the paper trajectory's speed, measured as 3x the
        cycle-to-cycle noise of the pymavlink runner). The receive-time difference estimates
        that offset; the position is moved by velocity x offset (link.aligned_position)."""
        if self.pos is None or self.q is None or self.rate is None:
            return None
        pos = self.pos
        if self.q_rx is not None and self.pos_rx is not None:
            pos = L.aligned_position(pos, self.vel, self.q_rx - self.pos_rx)
        return VehicleState(self.q_t, pos, self.vel, self.q, self.rate)


async def _drain(gen, on, stats: LoopStats, name: str, clock) -> None:
    async for item in gen:
        rx = clock()
        stats.received(name, rx)
        on(item, rx)


def _mode_of_params(params: tuple[float, ...]) -> Optional[str]:
    for name in ("OFFBOARD", "HOLD", "LAND"):
        for armed in (True, False):
            if tuple(modes.do_set_mode_params(FLAVOUR, name, armed)) == tuple(params[:3]):
                return name
    return None


def fly(fcfg: FlightConfig, url: str, *, duration_s: Optional[float] = None,
        clock: Callable[[], float] = time.monotonic, interrupt: Callable[[], Optional[str]] = lambda: None,
        log: Callable[[str], None] = lambda s: None, progress_s: Optional[float] = None) -> FlightResult:
    """As :func:`offboard.flight.mavlink_flight.fly`, over MAVSDK (without ``progress_s``'s lines)."""
    try:
        import mavsdk.asyncio  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - the binary package may fail in many ways
        raise FlightSetupError(f"--backend mavsdk: cannot import mavsdk ({exc})") from None
    output = fcfg.base.controller.output
    if output not in OUTPUTS:
        raise FlightSetupError(f"--backend mavsdk: output {output!r} not supported (use rates or attitude)")
    lu = L.parse_url(url)
    try:
        require_realtime(fcfg.base.controller.realtime_priority)  # before connecting: fail early
        controller = flight_controller(fcfg.base)
    except (RealtimeError, ControllerError) as exc:
        raise FlightSetupError(str(exc)) from None
    from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe

    def mavsdk_log(level, message, file, line) -> bool:  # its DEBUG/INFO chatter off stderr
        if level >= LogLevel.WARN:
            log(f"mavsdk: {message}")
        return True

    log_subscribe(mavsdk_log)
    try:
        return asyncio.run(_fly(fcfg, lu, RunOptions(duration_s, clock, interrupt, log, None), controller))
    finally:
        log_unsubscribe()


async def _fly(fcfg, lu, how: RunOptions, controller) -> FlightResult:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg, lp = fcfg.base, fcfg.link
    clock, log = how.clock, how.log
    t_start = clock()
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        try:
            await sdk.add_any_connection(lu.mavsdk())
        except Exception as exc:  # noqa: BLE001 - MavsdkConnectionError and friends
            raise FlightSetupError(f"cannot open {lu.mavsdk()}: {exc}") from None
        system = await sdk.first_autopilot(timeout_s=lp.heartbeat_timeout_s)
        if system is None:
            raise FlightSetupError(f"no autopilot HEARTBEAT on {lu} within {lp.heartbeat_timeout_s:g} s "
                                   f"(link.heartbeat_timeout_s)")
        log(f"found autopilot (MAVSDK) on {lu}")
        tel, off, action = TelemetryAsync(system), OffboardAsync(system), ActionAsync(system)
        stats = LoopStats(1.0 / cfg.controller.rate_hz)
        if lp.request_intervals:
            hz = lp.state_rate_hz or min(cfg.controller.rate_hz, 250.0)
            for what, setter, rate in (("attitude quaternion", tel.set_rate_attitude_quaternion, hz),
                                       ("position velocity NED", tel.set_rate_position_velocity_ned, hz),
                                       ("landed state", tel.set_rate_landed_state, 5.0)):
                try:
                    await asyncio.wait_for(setter(rate), 3.0)
                except Exception as exc:  # noqa: BLE001 - TelemetryError or timeout: fly at the default rate
                    log(f"warning: set_rate {what} {rate:g} Hz: {exc!r}")
        tm = _Telemetry(stats, clock)

        def on_pv(pv, rx):
            tm.pos = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m], dtype=float)
            tm.vel = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], dtype=float)
            tm.pos_rx = rx

        def on_q(q, rx):
            tm.q = np.array([q.w, q.x, q.y, q.z], dtype=float)
            ts = getattr(q, "timestamp_us", 0) or 0
            if ts > 0:
                tm.q_t = ts * 1e-6
            else:
                if not tm.rx_time_fallback:
                    log("warning: attitude quaternion without timestamp_us; using the receive time")
                tm.rx_time_fallback = True
                tm.q_t = rx
            tm.q_rx = rx

        def on_rate(w, rx):
            tm.rate = np.array([w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s], dtype=float)

        def on_armed(a, rx):
            tm.armed = bool(a)

        def on_mode(m, rx):
            tm.mode = m.name

        def on_landed(s, rx):
            tm.landed = int(s.value)

        subs = [(tel.subscribe_position_velocity_ned(), on_pv, "POSITION_VELOCITY_NED"),
                (tel.subscribe_attitude_quaternion(), on_q, "ATTITUDE_QUATERNION"),
                (tel.subscribe_attitude_angular_velocity_body(), on_rate, "ANGULAR_VELOCITY_BODY"),
                (tel.subscribe_armed(), on_armed, "ARMED"),
                (tel.subscribe_flight_mode(), on_mode, "FLIGHT_MODE"),
                (tel.subscribe_landed_state(), on_landed, "LANDED_STATE")]
        tasks = [asyncio.create_task(_drain(g, on, stats, name, clock)) for g, on, name in subs]
        try:
            prio = cfg.controller.realtime_priority  # this (asyncio) thread only; MAVSDK's own threads keep theirs
            with realtime(prio) as policy:
                if prio:
                    log(f"loop thread {policy}")
                return await _run(tm, stats, off, action, cfg, fcfg, controller, how, t_start)
        except RealtimeError as exc:
            raise FlightSetupError(str(exc)) from None
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)


class _Commands:
    """The mission's COMMAND_LONGs as MAVSDK calls, one in flight per command id."""

    def __init__(self, off, action, clock, log) -> None:
        self.off, self.action, self.clock, self.log = off, action, clock, log
        self.acks: dict[int, Ack] = {}
        self.pending: dict[int, asyncio.Task] = {}

    def submit(self, cmd: int, params: tuple[float, ...]) -> None:
        t = self.pending.get(cmd)
        if t is not None and not t.done():
            return  # MAVSDK retries on its own; the mission re-asks on its schedule
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            what, call = ("arm", self.action.arm) if params[0] >= 0.5 else ("disarm", self.action.disarm)
        elif cmd == MAV_CMD_DO_SET_MODE:
            name = _mode_of_params(params)
            call = {"OFFBOARD": self.off.start, "HOLD": self.action.hold, "LAND": self.action.land}.get(name)
            what = f"mode {name}"
            if call is None:
                self.log(f"warning: no MAVSDK call for DO_SET_MODE {params}")
                return
        else:
            self.log(f"warning: no MAVSDK call for command {cmd}")
            return
        self.pending[cmd] = asyncio.create_task(self._do(cmd, what, call))

    async def _do(self, cmd: int, what: str, call) -> None:
        try:
            await call()
        except Exception as exc:  # noqa: BLE001 - ActionError / OffboardError carry .result
            self.acks[cmd] = Ack(self.clock(), MAV_RESULT_FAILED)
            self.log(f"{what}: {getattr(exc, 'result', exc)!s}")
        else:
            self.acks[cmd] = Ack(self.clock(), MAV_RESULT_ACCEPTED)

    async def close(self) -> None:
        for t in self.pending.values():
            if not t.done():
                try:
                    await asyncio.wait_for(asyncio.shield(t), 3.0)
                except Exception:  # noqa: BLE001
                    t.cancel()


async def _send(off, output: str, cmd: Command) -> None:
    from mavsdk.asyncio.plugins.offboard import Attitude, AttitudeRate

    thrust = float(min(max(cmd.thrust_norm, 0.0), 1.0))  # MAVSDK's thrust 0..1 (PX4 normalised thrust)
    if output == "rates":
        r = np.degrees(cmd.rate_frd_rad_s)
        await off.set_attitude_rate(AttitudeRate(float(r[0]), float(r[1]), float(r[2]), thrust))
    else:
        roll, pitch, yaw = (math.degrees(a) for a in q_to_euler_rpy(cmd.q_d_wxyz))
        await off.set_attitude(Attitude(roll, pitch, yaw, thrust))


async def _run(tm, stats, off, action, cfg, fcfg, controller, how: RunOptions, t_start: float) -> FlightResult:
    sp, mp = fcfg.safety, fcfg.mission
    clock, interrupt, log = how.clock, how.interrupt, how.log
    output = cfg.controller.output
    traj = make_trajectory(cfg.trajectory)
    duration = how.duration_s or mp.duration_s or cfg.sim.duration_s
    mission = Mission(mp, FLAVOUR, traj, duration, sp.failsafe_mode)
    authority = torque_authority_nm(cfg.vehicle)
    guard = SafetyGuard(sp)
    vclock = VehicleClock(cfg.controller.dt_max_s)
    stale = StaleWatch(sp.stale_after_s)
    cmds = _Commands(off, action, clock, log)
    rec = Record()
    mode_changes: list[dict] = []
    last_mode: Optional[str] = None
    period = 1.0 / cfg.controller.rate_hz
    t0 = clock()
    k, missed = 0, 0
    step = CycleCommand(controller, guard, vclock, authority, mp.ground_idle_thrust)
    prev_phase = None
    result_code, reason = 1, "loop ended"
    try:
        while True:
            # absolute deadlines: tick k at t0 + k * period; a late tick skips the ones it missed
            deadline = t0 + k * period
            delay = deadline - clock()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                await asyncio.sleep(0)  # let the subscriptions run
                late = int(-delay // period)
                if late >= 1:
                    missed += late
                    k += late
            t_cycle = clock()
            stats.cycle(k, t_cycle)
            if tm.mode is not None and tm.mode != last_mode:
                last_mode = tm.mode
                mode_changes.append({"t": round(t_cycle - t_start, 3), "mode": tm.mode})
                log(f"mode {tm.mode}")
            state = tm.state()
            stale.observe(None if state is None else state.t_s, t_cycle)
            pos_old = tm.pos_rx is None or t_cycle - tm.pos_rx > sp.stale_after_s
            fresh = state is not None and not stale.stale(t_cycle) and not pos_old
            if state is not None and not fresh:
                stats.stale_cycles += 1
            error = None
            if fresh:
                try:
                    guard.check_state(state, in_flight=mission.phase in TRACK_PHASES)
                except SafetyError as exc:
                    error = str(exc)
            obs = Observation(now_s=t_cycle, state=state, fresh=fresh, armed=tm.armed, mode=tm.mode,
                              landed_state=tm.landed, acks=dict(cmds.acks), interrupt=interrupt(), error=error)
            act = mission.step(obs)
            if act.phase != prev_phase:
                log(f"phase {act.phase.value}" + (f": {act.reason}" if act.phase == Phase.FAILSAFE else ""))
                prev_phase = act.phase
            act, cmd, out, dt, new_state = step.decide(act, obs, state, fresh, mission)
            t_tx = None
            if cmd is not None:
                await _send(off, output, cmd)
                t_tx = clock()
                stats.command_sent(tm.q_rx if new_state else None, t_tx)
                step.last_cmd = cmd
            if act.command is not None:
                cmds.submit(*act.command)
            o = step.logged_output(out, act)
            record_cycle(rec, wall=t_cycle - t_start, tick=k, act=act, state=state, new_state=bool(new_state),
                         fly0=mission.fly_epoch_vehicle_s, dt=dt, out=o, cmd=cmd,
                         work_ms=(clock() - t_cycle) * 1e3,
                         latency_ms=np.nan if (t_tx is None or not new_state) else (t_tx - t_cycle) * 1e3)
            stats.work(clock() - t_cycle)
            k += 1
            if act.finished:
                result_code, reason = act.exit_code, act.reason
                break
    finally:
        await cmds.close()
    stats.missed = missed
    cols = flight_time_axis({c: np.asarray(v) for c, v in rec.columns.items()}, mission.fly_epoch_vehicle_s)
    figures = result_figures(cols, cfg)
    res = FlightResult(result_code, reason, figures, stats.as_dict(), mode_changes,
                       [{"t": round(t - t_start, 3), "phase": p.value} for t, p in mission.history],
                       cols, FLAVOUR, clock() - t_start)
    res.loop["backend"] = "mavsdk"
    res.loop["scheduling"] = policy_name()
    res.loop["state_time"] = "receive time" if tm.rx_time_fallback else "ATTITUDE_QUATERNION timestamp_us"
    return res
