"""The offboard loop's pure parts: scheduler, statistics, vehicle clock, staleness, safety
guards, output encoders and the mission state machine (a scripted fake vehicle, no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.mavlink import modes
from offboard.config import ConfigError
from offboard.flight.params import MissionParams, SafetyParams, load_flight_config
from offboard.mavlink.link import Codec, ThrustSemanticsError
from offboard.flight.safety import Command, SafetyError, SafetyGuard, clamp_tilt, tilt_rad
from offboard.flight.timing import LoopStats, Scheduler, VehicleClock
from offboard.flight.watches import StaleWatch
from offboard.flight.mission import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, Mission, Observation, Phase,
                                     Setpoint)
from offboard.flight.outputs import ENCODERS, command_of, torque_authority_nm
from offboard.core.trajectory import PaperTrajectory
from conftest import FakeClock, ScriptedVehicle, run_mission, vehicle_state


# --- scheduler --------------------------------------------------------------------------------

def test_scheduler_no_drift_over_10000_periods():
    # GIVEN sleeps that overshoot by up to 0.3 ms and work that takes 1 ms per cycle
    rng = np.random.default_rng(1)
    clk = FakeClock(overshoot=lambda: float(rng.uniform(0.0, 3e-4)))
    period = 0.01
    sch = Scheduler(period, clk, clk.sleep)
    starts = []
    for _ in range(10001):
        k = sch.wait()
        starts.append((k, clk()))
        clk.t += 1e-3
    # THEN every tick starts within the overshoot after start + k * period: errors never add up
    lag = np.array([t - (sch.start_s + k * period) for k, t in starts])
    assert lag.min() >= 0.0
    assert lag.max() <= 3e-4 + 1e-9
    assert starts[-1][0] == 10000
    assert sch.missed == 0


def test_scheduler_counts_and_skips_missed_deadlines():
    clk = FakeClock()
    sch = Scheduler(0.01, clk, clk.sleep)
    ks = []
    for i in range(20):
        ks.append(sch.wait())
        if i == 5:
            clk.t += 0.035  # a stall of 3.5 periods
    # ticks 6 and 7 passed during the stall (missed, skipped, not run back to back);
    # tick 8 runs late, at once; from tick 9 on the grid keeps its phase
    assert sch.missed == 2
    assert ks[:6] == list(range(6))
    assert ks[6] == 8 and ks[-1] == 21
    assert clk() == pytest.approx(sch.start_s + 21 * 0.01)


# --- statistics ------------------------------------------------------------------------------

def test_stats_percentiles_match_numpy():
    rng = np.random.default_rng(2)
    period = 0.004
    st = LoopStats(period)
    t = 0.0
    starts = []
    for k in range(2000):
        t_k = k * period + float(rng.uniform(0, 5e-4))
        starts.append(t_k)
        st.cycle(k, t_k)
    jit = np.abs(np.diff(starts) - period) * 1e3
    d = st.as_dict()
    assert d["jitter_p50_ms"] == pytest.approx(np.percentile(jit, 50))
    assert d["jitter_p99_ms"] == pytest.approx(np.percentile(jit, 99))
    assert d["jitter_max_ms"] == pytest.approx(jit.max())
    lat = rng.uniform(0, 2e-3, 500)
    for x in lat:
        st.command_sent(1.0, 1.0 + x)
    d = st.as_dict()
    assert d["latency_p99_ms"] == pytest.approx(np.percentile(lat * 1e3, 99))
    assert d["commands_sent"] == 500 and d["rate_hz"] == pytest.approx(250.0)


def test_stats_message_rates():
    st = LoopStats(0.01)
    for i in range(101):
        st.received("ATTITUDE_QUATERNION", i * 0.01)
        if i % 2 == 0:
            st.received("LOCAL_POSITION_NED", i * 0.01)
    r = st.as_dict()["rx_rates_hz"]
    assert r["ATTITUDE_QUATERNION"] == pytest.approx(101.0)
    assert r["LOCAL_POSITION_NED"] == pytest.approx(51.0)


# --- vehicle clock, staleness -------------------------------------------------------------------

def test_vehicle_clock_dt_from_vehicle_time_clamped():
    vc = VehicleClock(dt_max_s=0.05)
    assert vc.step(10.0) == 0.0
    assert vc.step(10.02) == pytest.approx(0.02)
    assert vc.step(10.02) == 0.0  # repeated timestamp
    assert vc.step(10.01) == 0.0  # older
    assert vc.step(10.50) == pytest.approx(0.05) and vc.clamped == 1


def test_trajectory_clock_follows_a_fast_vehicle():
    # GIVEN a vehicle at --speed 4: its clock advances 40 ms per 10 ms wall cycle
    vc = VehicleClock(dt_max_s=0.1)
    vc.epoch(5.0)
    dts = [vc.step(5.0 + 0.04 * k) for k in range(101)]
    # THEN dt and the trajectory time are vehicle seconds, not wall seconds
    assert dts[1] == pytest.approx(0.04)
    assert vc.since_epoch(5.0 + 0.04 * 100) == pytest.approx(4.0)


def test_stale_watch():
    sw = StaleWatch(0.3)
    assert sw.stale(0.0)
    sw.observe(1.0, now_s=0.0)
    sw.observe(1.0, now_s=0.2)  # same vehicle timestamp: not fresh news
    assert not sw.stale(0.29)
    assert sw.stale(0.31)
    sw.observe(1.01, now_s=0.31)
    assert not sw.stale(0.5)


# --- safety -------------------------------------------------------------------------------------

def _cmd(thrust=0.5, rate=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)):
    return Command(np.array(rate, float), np.array(q, float), 0.0, np.array(torque, float), thrust)


def test_nan_guard_holds_last_good_then_fails():
    g = SafetyGuard(SafetyParams(nan_hold_cycles=3))
    good = g.filter(_cmd(0.42), in_flight=True)
    bad = _cmd(math.nan)
    for _ in range(3):
        assert g.filter(bad, in_flight=True) is good
    with pytest.raises(SafetyError, match="non-finite"):
        g.filter(bad, in_flight=True)


def test_nan_guard_without_a_good_command_fails_at_once():
    with pytest.raises(SafetyError):
        SafetyGuard(SafetyParams()).filter(_cmd(rate=(math.inf, 0, 0)), in_flight=True)


def test_thrust_rate_torque_limits():
    p = SafetyParams(thrust_min_norm=0.1, thrust_max_norm=0.8, rate_max_deg_s=90.0)
    g = SafetyGuard(p)
    c = g.filter(_cmd(0.95, rate=(3.0, -3.0, 0.5), torque=(2.0, -0.5, -7.0)), in_flight=True)
    assert c.thrust_norm == 0.8
    np.testing.assert_allclose(c.rate_frd_rad_s, [math.pi / 2, -math.pi / 2, 0.5])
    np.testing.assert_allclose(c.torque_norm, [1.0, -0.5, -1.0])
    assert g.filter(_cmd(0.0), in_flight=True).thrust_norm == 0.1
    assert g.filter(_cmd(0.0), in_flight=False).thrust_norm == 0.0  # on the ground: idle allowed


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, 3.0])
@pytest.mark.parametrize("tilt_deg, axis", [(80.0, (1, 0)), (70.0, (0.6, -0.8)), (179.0, (0, 1))])
def test_clamp_tilt_keeps_heading(yaw, tilt_deg, axis):
    from offboard.core.geometry import q_mul

    a = math.radians(tilt_deg) / 2
    q_tilt = np.array([math.cos(a), axis[0] * math.sin(a), axis[1] * math.sin(a), 0.0])
    q_yaw = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    q = q_mul(q_yaw, q_tilt)
    c = clamp_tilt(q, math.radians(45.0))
    assert tilt_rad(c) == pytest.approx(math.radians(45.0))
    assert np.linalg.norm(c) == pytest.approx(1.0)
    # same tilt direction and heading: c = q_yaw (x) q_tilt45 about the same axis
    b = math.radians(45.0) / 2
    want = q_mul(q_yaw, np.array([math.cos(b), axis[0] * math.sin(b), axis[1] * math.sin(b), 0.0]))
    assert abs(abs(float(np.dot(c, want))) - 1.0) < 1e-9
    q_small = q_mul(q_yaw, np.array([math.cos(0.1), math.sin(0.1), 0, 0]))
    assert clamp_tilt(q_small, math.radians(45.0)) is q_small


def _state(pos=(0.0, 0.0, -2.0), q=(1.0, 0.0, 0.0, 0.0), t=0.0):
    return vehicle_state(pos, q, t=t)


def test_geofence_and_tilt_guard():
    g = SafetyGuard(SafetyParams(fence_center_ne_m=(1.0, 1.0), fence_radius_m=10.0, alt_min_m=0.5, alt_max_m=20.0,
                                 tilt_max_deg=50.0))
    g.check_state(_state((8.0, 8.0, -5.0)), in_flight=True)  # 9.9 m from the centre
    with pytest.raises(SafetyError, match="geofence.*fence_radius_m"):
        g.check_state(_state((9.0, 8.0, -5.0)), in_flight=True)
    with pytest.raises(SafetyError, match="altitude 20.10"):
        g.check_state(_state((0.0, 0.0, -20.1)), in_flight=True)
    with pytest.raises(SafetyError, match="altitude 0.20"):
        g.check_state(_state((0.0, 0.0, -0.2)), in_flight=True)
    g.check_state(_state((0.0, 0.0, 0.0)), in_flight=False)  # on the ground, before take-off
    a = math.radians(55.0) / 2
    with pytest.raises(SafetyError, match="tilt 55.0"):
        g.check_state(_state(q=(math.cos(a), math.sin(a), 0, 0)), in_flight=True)
    with pytest.raises(SafetyError, match="not finite"):
        g.check_state(_state((math.nan, 0, 0)), in_flight=False)


# --- outputs ---------------------------------------------------------------------------------------

def test_torque_authority_matches_the_vehicle_decoder():
    from offboard.core.allocation import allocation_matrix
    from offboard.control.px4_loops import torque_max_nm

    cfg = load_flight_config("config/default.yaml").base
    v = cfg.vehicle
    np.testing.assert_allclose(torque_authority_nm(v), torque_max_nm(allocation_matrix(v), v.rotor_speed_min_rad_s,
                                                                      v.rotor_speed_max_rad_s))
    # brute force: the largest roll torque over the corners of the rotor-speed box
    A = allocation_matrix(v)
    lo, hi = v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2
    corners = np.array(np.meshgrid(*[[lo, hi]] * 4)).reshape(4, -1)
    assert (A[1] @ corners).max() == pytest.approx(torque_authority_nm(v)[0])


def test_encoders_per_output_mode():
    codec, rx = Codec(), Codec(1, 1)
    cmd = Command(np.array([0.1, -0.2, 0.3]), np.array([1.0, 0, 0, 0]), 0.05, np.array([0.5, -0.25, 0.1]), 0.6)
    (m,) = rx.parse(ENCODERS["rates"](codec, (1, 1), 1234, cmd, "px4", False))
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 128
    assert m.body_roll_rate == pytest.approx(0.1) and m.thrust == pytest.approx(0.6)
    (m,) = rx.parse(ENCODERS["attitude"](codec, (1, 1), 1234, cmd, "px4", False))
    assert m.type_mask == 3 and m.body_yaw_rate == pytest.approx(0.05)  # yaw-rate feed-forward
    (m,) = rx.parse(ENCODERS["torque"](codec, (1, 1), 1234, cmd, "px4", False))
    assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    np.testing.assert_allclose(m.controls[:4], [0.5, -0.25, 0.1, 0.6], rtol=1e-6)
    with pytest.raises(ThrustSemanticsError, match="GUID_OPTIONS"):
        ENCODERS["rates"](codec, (1, 1), 0, cmd, "ardupilot", False)
    (m,) = rx.parse(ENCODERS["rates"](codec, (1, 1), 0, cmd, "ardupilot", True))
    assert m.thrust == pytest.approx(0.6)


def test_command_of_normalises_torque():
    from offboard.control.cascade import Cascade
    from offboard.flight.mission import Setpoint  # noqa: F401

    cfg = load_flight_config("config/default.yaml").base
    out = Cascade.from_config(cfg).update(_state((0.0, 0.0, -1.0)), PaperTrajectory().sample(0.0), 0.0)
    auth = torque_authority_nm(cfg.vehicle)
    c = command_of(out, auth)
    np.testing.assert_allclose(c.torque_norm * auth, out.torque_frd_nm)
    assert c.thrust_norm == out.thrust_norm


# --- flight config -----------------------------------------------------------------------------------

def test_flight_config_sections_and_errors():
    f = load_flight_config("config/default.yaml", ["mission.on_done=hold", "safety.fence_radius_m=12",
                                                   "controller.rate_hz=100"])
    assert f.mission.on_done == "hold" and f.safety.fence_radius_m == 12.0 and f.base.controller.rate_hz == 100.0
    with pytest.raises(ConfigError, match=r"\(with --set\): mission.warmup_s: must be >= 1.0"):
        load_flight_config("config/default.yaml", ["mission.warmup_s=0.5"])
    with pytest.raises(ConfigError, match="safety.thrust_min_norm: must be below"):
        load_flight_config("config/default.yaml", ["safety.thrust_min_norm=0.9", "safety.thrust_max_norm=0.5"])


# --- mission ------------------------------------------------------------------------------------------

def _phases(m):
    out = []
    for _, p in m.history:
        if not out or out[-1] != p:
            out.append(p)
    return out


def test_mission_whole_sequence_from_the_ground():
    veh = ScriptedVehicle()
    m, acts = run_mission(veh)
    assert _phases(m) == [Phase.WAIT_ESTIMATE, Phase.STREAM_WARMUP, Phase.ARM, Phase.SWITCH_MODE, Phase.TAKEOFF,
                          Phase.FLY, Phase.LAND, Phase.DISARM, Phase.DONE]
    assert acts[-1].finished and acts[-1].exit_code == 0
    # setpoints streamed >= 1 s before the OFFBOARD request, and never a gap from there to LAND
    t_first_sp = next(t for t, s in veh.setpoints if s != "none")
    t_switch = next(t for t, c, p in veh.commands if c == MAV_CMD_DO_SET_MODE)
    assert t_switch - t_first_sp >= 1.0 - 1e-9
    arm = [c for c in veh.commands if c[1] == MAV_CMD_COMPONENT_ARM_DISARM]
    assert arm[0][2][0] == 1.0 and arm[-1][2][0] == 0.0  # armed, then disarmed when landed
    fly = [a for a in acts if a.phase == Phase.FLY]
    assert fly[0].traj_t_s == pytest.approx(0.0) and fly[-1].traj_t_s == pytest.approx(3.0 - 0.01, abs=0.011)
    # the take-off ends at the trajectory's start: its lead-in meets the start with the
    # trajectory's own velocity (0.067 m/s of climb), so one cycle before it is a fraction of a mm short
    take = [a for a in acts if a.phase == Phase.TAKEOFF]
    start = PaperTrajectory().sample(0.0)
    np.testing.assert_allclose(take[-1].reference.pos_ned_m, start.pos_ned_m, atol=1e-3)
    np.testing.assert_allclose(take[-1].reference.vel_ned_m_s, start.vel_ned_m_s, atol=1e-3)


def test_mission_already_armed_airborne_skips_arming_and_holds_at_the_end():
    veh = ScriptedVehicle(armed=True, airborne=True)
    m, acts = run_mission(veh, MissionParams(on_done="hold"))
    assert Phase.ARM in _phases(m)
    assert not [c for c in veh.commands if c[1] == MAV_CMD_COMPONENT_ARM_DISARM]
    assert _phases(m)[-2:] == [Phase.HOLD, Phase.DONE] and veh.mode == "HOLD"
    # airborne: the warm-up streams a position hold, not ground idle
    assert {a.setpoint for a in acts if a.phase == Phase.STREAM_WARMUP} == {Setpoint.TRACK}


def test_mission_retries_a_rejected_offboard_switch():
    veh = ScriptedVehicle(reject_offboard=2)
    m, acts = run_mission(veh)
    switches = [c for c in veh.commands if c[1] == MAV_CMD_DO_SET_MODE and c[2][1] == 6.0]
    assert len(switches) == 3 and acts[-1].exit_code == 0
    gaps = np.diff([c[0] for c in switches])
    assert np.all(gaps >= MissionParams().command_timeout_s - 1e-9)


def test_mission_switch_never_confirmed_fails_without_commanding_a_disarmed_vehicle():
    veh = ScriptedVehicle(ignore_modes=("OFFBOARD",))
    p = MissionParams(command_retries=2, command_timeout_s=0.5)
    m, acts = run_mission(veh, p)
    # the vehicle is armed now: the failsafe asks for LAND before finishing
    assert acts[-1].finished and acts[-1].exit_code == 1
    assert "switch to OFFBOARD not confirmed after 3 attempts" in acts[-1].reason
    assert veh.commands[-1][1] == MAV_CMD_DO_SET_MODE and modes.mode_from_do_set_mode("px4", *veh.commands[-1][2]) == "LAND"
    assert "vehicle in LAND" in acts[-1].reason


def test_mission_interrupt_in_flight_lands_first():
    veh = ScriptedVehicle()

    def inject(now, m):
        return {"interrupt": "interrupted (SIGINT)"} if m.phase == Phase.FLY and now > 8.0 else {}

    m, acts = run_mission(veh, duration=30.0, inject=inject)
    assert acts[-1].exit_code == 1 and acts[-1].reason.startswith("interrupted (SIGINT)")
    assert veh.mode == "LAND" and "vehicle in LAND" in acts[-1].reason
    fs = [a for a in acts if a.phase == Phase.FAILSAFE and not a.finished]
    assert fs and all(a.setpoint == Setpoint.TRACK for a in fs)  # stream kept until the switch


def test_mission_hold_failsafe_mode():
    veh = ScriptedVehicle()
    m, acts = run_mission(veh, duration=30.0, failsafe="hold",
                          inject=lambda now, m: {"error": "geofence"} if m.phase == Phase.FLY else {})
    assert veh.mode == "HOLD" and acts[-1].reason == "geofence; vehicle in HOLD"


def test_mission_stale_telemetry_stops_the_stream():
    veh = ScriptedVehicle(ignore_modes=("LAND",))  # and the vehicle cannot be reached either
    p = MissionParams(command_retries=1, command_timeout_s=0.2)
    m, acts = run_mission(veh, p, duration=30.0,
                          inject=lambda now, m: {"fresh": False} if now > 7.0 else {})
    assert acts[-1].exit_code == 1 and acts[-1].reason.startswith("telemetry stale")
    assert "not confirmed" in acts[-1].reason
    fs = [a for a in acts if a.phase == Phase.FAILSAFE]
    assert all(a.setpoint == Setpoint.NONE for a in fs)


def test_mission_arming_not_allowed_waits_then_fails():
    veh = ScriptedVehicle()
    p = MissionParams(arm=False, command_retries=1, command_timeout_s=0.5)
    m, acts = run_mission(veh, p)
    assert not veh.commands and acts[-1].exit_code == 1
    assert "not armed" in acts[-1].reason


def test_mission_no_estimate_times_out():
    veh = ScriptedVehicle()
    m = Mission(MissionParams(estimate_timeout_s=2.0), "px4", PaperTrajectory(), 5.0)
    for i in range(1000):
        act = m.step(Observation(now_s=i * 0.01, state=None, fresh=False, armed=False, mode="HOLD"))
        if act.finished:
            break
    assert act.exit_code == 1 and "estimate within 2 s" in act.reason and i * 0.01 == pytest.approx(2.01)


def test_mission_ardupilot_uses_guided_and_land():
    veh = ScriptedVehicle(flavour="ardupilot")
    m, acts = run_mission(veh)
    names = [modes.mode_from_do_set_mode("ardupilot", *c[2]) for c in veh.commands if c[1] == MAV_CMD_DO_SET_MODE]
    assert names == ["GUIDED", "LAND"] and acts[-1].exit_code == 0


# --- the vehicle's own failsafe (mission.autopilot_failsafe) -------------------------------------

def _mode_cmds(veh, after=0.0):
    return [(t, modes.mode_from_do_set_mode(veh.flavour, *p[:3])) for t, c, p in veh.commands
            if c == MAV_CMD_DO_SET_MODE and t >= after]


def _autopilot_switches(at_s, to):
    def inject(now, m):
        if m.phase == Phase.FLY and now >= at_s and not getattr(inject, "done", False):
            inject.done, inject.t = True, now
            inject.veh.mode = to
        return {}
    return inject


@pytest.mark.parametrize("flavour,mode,said", [("px4", "RTL", "AUTO.RTL"), ("px4", "LAND", "AUTO.LAND"),
                                               ("px4", "HOLD", "AUTO.LOITER"), ("ardupilot", "SMART_RTL", "SMART_RTL"),
                                               ("px4", "POSCTL", "POSCTL (a pilot mode), left to the pilot")])
def test_mission_vehicle_leaving_offboard_on_its_own_ends_the_flight_without_a_fight(flavour, mode, said):
    veh = ScriptedVehicle(flavour=flavour)
    inject = _autopilot_switches(8.0, mode)
    inject.veh = veh
    m, acts = run_mission(veh, duration=30.0, inject=inject)
    off = modes.offboard_mode(flavour)
    assert acts[-1].exit_code == 1 and acts[-1].reason.startswith(
        f"the autopilot switched from {off} to {modes.long_name(flavour, mode)}; vehicle in {said}"), acts[-1].reason
    assert _mode_cmds(veh, after=8.0) == [] and veh.mode == mode
    assert acts[-1].phase == Phase.FAILSAFE and acts[-2].phase == Phase.FLY  # no request in between
    t_switch = next(i for i, a in enumerate(acts) if a.phase == Phase.FAILSAFE) * 0.01
    assert inject.t + 0.2 - 1e-9 <= t_switch <= inject.t + 0.22  # LEFT_OFFBOARD_CONFIRM_S: a reboot's error first


def test_mission_a_reboot_into_hold_is_ours_to_fail_safe_not_the_autopilots_choice():
    """The reboot's HOLD heartbeat comes a cycle before its clock step: the error wins and LAND is asked."""
    veh = ScriptedVehicle()
    st: dict = {}

    def inject(now, m):
        if m.phase == Phase.FLY and now >= 8.0:
            veh.mode = "HOLD"
            st.setdefault("t", now)
            if now >= st["t"] + 0.02:
                return {"error": "vehicle rebooted (its boot clock went back): failing safe"}
        return {}

    m, acts = run_mission(veh, duration=30.0, inject=inject)
    assert acts[-1].reason == "vehicle rebooted (its boot clock went back): failing safe; vehicle in LAND"


def test_mission_override_asks_for_land_over_the_autopilots_rtl():
    veh = ScriptedVehicle()
    inject = _autopilot_switches(8.0, "RTL")
    inject.veh = veh
    m, acts = run_mission(veh, MissionParams(autopilot_failsafe="override"), duration=30.0, inject=inject)
    assert [n for _, n in _mode_cmds(veh, after=8.0)] == ["LAND"] and veh.mode == "LAND"
    assert acts[-1].reason == "the autopilot switched from OFFBOARD to AUTO.RTL; vehicle in LAND"


def test_mission_own_failsafe_keeps_an_rtl_but_lands_a_hold():
    """Our failsafe (a guard) finds the vehicle in RTL: nothing asked; in HOLD (not where a
    flight ends by itself, and not the autopilot's switch in flight): LAND asked."""
    for mode, land_asked in (("RTL", False), ("HOLD", True)):
        veh = ScriptedVehicle()

        def inject(now, m, veh=veh, mode=mode):
            if m.phase == Phase.FLY and now > 8.0:
                veh.mode = mode
                return {"error": "geofence"}
            return {}

        m, acts = run_mission(veh, duration=30.0, inject=inject)
        assert ([n for _, n in _mode_cmds(veh, after=8.0)] == ["LAND"]) == land_asked, (mode, veh.commands[-3:])
        assert acts[-1].reason == ("geofence; vehicle in LAND" if land_asked
                                   else "geofence; vehicle in AUTO.RTL, left to the autopilot"), acts[-1].reason


def test_mission_after_a_long_stale_stretch_px4_learns_its_mode_before_asking():
    """Link cut for 5 s in FLY: the controller fails safe on stale telemetry and asks for LAND
    once (lost); PX4 goes to RTL 1 s into the cut on its own (COM_OF_LOSS_T); from then on
    nothing is sent, neither a mode request nor a setpoint (which would take PX4 back into
    OFFBOARD); the link back, the mode is seen at the next HEARTBEAT (0.6 s later) and kept."""
    veh = ScriptedVehicle()
    st: dict = {}

    def inject(now, m):
        if m.phase == Phase.FLY:
            st.setdefault("t0", now + 1.0)
        t0 = st.get("t0")
        if t0 is None or now < t0:
            return {}
        if now < t0 + 5.0:
            veh.ignore_modes = ("LAND",)  # requests are lost
            if now >= t0 + 1.0:
                veh.mode = "RTL"
            return {"fresh": False, "mode": "OFFBOARD"}
        veh.ignore_modes = ()
        return {"mode": "OFFBOARD"} if now < t0 + 5.6 else {}  # fresh state again, the HEARTBEAT not yet

    m, acts = run_mission(veh, duration=30.0, inject=inject)
    t0 = st["t0"]
    assert acts[-1].reason == "telemetry stale; vehicle in AUTO.RTL, left to the autopilot", acts[-1].reason
    sent = _mode_cmds(veh, after=t0)
    assert len(sent) == 1 and sent[0][0] < t0 + 1.0 and veh.mode == "RTL"
    quiet = [a for i, a in enumerate(acts) if i * 0.01 >= t0 + 1.0]
    assert quiet and all(a.command is None and a.setpoint == Setpoint.NONE for a in quiet)


def test_mission_link_never_back_is_left_to_the_vehicles_failsafe():
    veh = ScriptedVehicle()
    p = MissionParams(command_retries=2, command_timeout_s=0.5)
    m, acts = run_mission(veh, p, duration=30.0,
                          inject=lambda now, m: {"fresh": False, "mode": "OFFBOARD"} if now > 7.0 else {})
    assert acts[-1].reason.startswith("telemetry stale; no telemetry for 1.5") and \
        acts[-1].reason.endswith("s: left to the vehicle's own failsafe"), acts[-1].reason
    sent = _mode_cmds(veh, after=7.0)  # requests within PX4_OFFBOARD_LOSS_S of the last fresh state, then none
    assert len(sent) == 2 and all(t < 7.0 + 1.0 for t, _ in sent), sent
