"""Take-off from the ground, ArduCopter's command order and refusal reasons, and per-stream
telemetry supervision: the pure parts (mission, cascade hold, commands, aggregator,
supervisor), no sockets."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from offboard.mavlink import modes  # noqa: E402
from offboard.config import load_config  # noqa: E402
from offboard.control.cascade import Cascade  # noqa: E402
from offboard.flight.cycle import CycleCommand  # noqa: E402
from offboard.flight.params import MissionParams, SafetyParams  # noqa: E402
from offboard.core.geometry import q_from_euler_rpy, yaw_of_q  # noqa: E402
from offboard.mavlink.link import Codec, LinkUrl, TelemetryAggregator, parse_url  # noqa: E402
from offboard.flight.safety import Command, SafetyGuard  # noqa: E402
from offboard.flight.timing import VehicleClock
from offboard.flight.watches import StreamSupervisor
from offboard.flight.mission import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, Ack, Mission,  # noqa: E402
                                     Observation, Phase, Setpoint, TakeoffPath)
from offboard.flight.outputs import ENCODERS, command_of, ground_command, torque_authority_nm  # noqa: E402
from offboard.core.trajectory import HoverTrajectory, PaperTrajectory, WaypointTrajectory  # noqa: E402
from offboard.core.types import Reference, VehicleState  # noqa: E402
from conftest import vehicle_state


def _state(pos, t=0.0, vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)):
    return vehicle_state(pos, q, vel=vel, t=t)


class GroundVehicle:
    """Armed in the offboard mode on the ground; lifts off only once ``lift_at`` (vehicle
    time) has passed, then follows the reference perfectly."""

    def __init__(self, flavour="ardupilot", lift_at=math.inf, yaw=0.3, landed_state=1):
        self.flavour, self.lift_at = flavour, lift_at
        self.z, self.xy = 0.0, np.zeros(2)
        self.q = q_from_euler_rpy(0.0, 0.0, yaw)
        self.landed_state = landed_state

    def obs(self, now):
        st = _state((*self.xy, self.z), t=now, q=self.q)
        return Observation(now_s=now, state=st, fresh=True, armed=True, mode=modes.offboard_mode(self.flavour),
                           landed_state=self.landed_state)

    def follow(self, now, act):
        if act.reference is None or now < self.lift_at:
            return
        self.xy = act.reference.pos_ned_m[:2].copy()
        self.z = float(act.reference.pos_ned_m[2])
        if self.z < -0.05:
            self.landed_state = 2


def _takeoff(veh, p=MissionParams(), traj=None, steps=4000, dt=0.01):
    m = Mission(p, veh.flavour, traj or PaperTrajectory(), 5.0)
    # straight into TAKEOFF as the runner would after ARM / SWITCH_MODE
    m.step(veh.obs(0.0))
    m._ground_start = True
    m._hold_ref = HoverTrajectory((0.0, 0.0, 0.0), 0.0)
    m._enter(Phase.TAKEOFF, 0.0)
    acts = []
    for i in range(1, steps):
        now = i * dt
        act = m.step(veh.obs(now))
        acts.append((now, act))
        if act.finished or act.phase != Phase.TAKEOFF:
            break
        veh.follow(now, act)
    return m, acts


def test_takeoff_climbs_straight_up_before_moving_across():
    veh = GroundVehicle(lift_at=0.5)
    p = MissionParams(takeoff_climb_m=1.5)
    m, acts = _takeoff(veh, p)
    take = [a for _, a in acts if a.phase == Phase.TAKEOFF]
    start = PaperTrajectory().sample(0.0).pos_ned_m  # (4, 4, -1): 1 m up, 5.7 m across
    refs = np.array([a.reference.pos_ned_m for a in take])
    # no lateral reference until the reference is at the climb height (1.5 m, above the start's 1 m)
    across = np.hypot(refs[:, 0], refs[:, 1]) > 1e-9
    assert across.any()
    first = int(np.argmax(across))
    assert refs[first - 1, 2] == pytest.approx(-1.5, abs=1e-6) and np.all(refs[:first, :2] == 0.0)
    # it ends at the trajectory's start (moving into the trajectory: the lead-in of the settle time)
    np.testing.assert_allclose(refs[-1], start, atol=1e-3)  # one 10 ms step of 0.067 m/s before it
    assert acts[-1][1].phase == Phase.FLY


def test_takeoff_holds_the_ground_until_lift_off_and_the_reference_waits():
    veh = GroundVehicle(lift_at=3.0)  # the autopilot spools up for 3 s
    p = MissionParams()
    m, acts = _takeoff(veh, p)
    ground = [(t, a) for t, a in acts if t < 3.0]
    assert ground and all(a.ground_hold for _, a in ground)
    # while the vehicle sits there, the climb's reference leads it by at most ground_lead_m
    assert max(-a.reference.pos_ned_m[2] for _, a in ground) == pytest.approx(p.ground_lead_m, abs=0.01)
    # the heading is the vehicle's own through the climb (0.3 rad), the trajectory's (0) at the end
    assert all(a.reference.yaw_rad == pytest.approx(0.3) for _, a in ground)
    air = [a for t, a in acts if t > 3.2 and a.phase == Phase.TAKEOFF]
    assert air and not any(a.ground_hold for a in air)
    assert air[-1].reference.yaw_rad == pytest.approx(0.0, abs=1e-9)


def test_takeoff_without_lift_off_fails_with_a_reason():
    veh = GroundVehicle(lift_at=math.inf)
    p = MissionParams(liftoff_timeout_s=2.0)
    m, acts = _takeoff(veh, p)
    last = acts[-1][1]
    assert last.phase == Phase.FAILSAFE and "no lift-off within" in last.reason
    # the climb to 1 m at 0.8 m/s peak lasts 2.34 s (min-jerk), then the 2 s time-out
    assert acts[-1][0] == pytest.approx(1.0 / 0.8 * 1.875 + 2.0, abs=0.05)


def test_a_land_detector_still_saying_ground_does_not_hold_a_vehicle_clearly_up():
    veh = GroundVehicle(lift_at=0.0)
    # a slow land detector: the landed state stays ON_GROUND while the vehicle climbs
    veh.follow = lambda now, act, v=veh: (GroundVehicle.follow(v, now, act), setattr(v, "landed_state", 1))
    m, acts = _takeoff(veh, MissionParams())
    held = [a.ground_hold for _, a in acts if a.phase == Phase.TAKEOFF]
    ups = [-float(a.reference.pos_ned_m[2]) for _, a in acts if a.phase == Phase.TAKEOFF]
    # held while below 3 x liftoff_height_m (0.3 m), released above it for good
    i = held.index(False)
    assert i > 0 and ups[i - 1] <= 0.3 + 0.02 and not any(held[i:])


def test_takeoff_path_yaw_turn_is_min_jerk_and_shortest():
    path = WaypointTrajectory([(0, 0, 0), (0, 0, -1), (3, 0, -1)], cruise_speed_m_s=1.0)
    tp = TakeoffPath(path, yaw0_rad=3.0, yaw1_rad=-3.0, turn_start_s=2.0, turn_end_s=6.0)
    assert tp.sample(1.0).yaw_rad == pytest.approx(3.0)
    # shortest way from 3.0 to -3.0 is +0.283 rad through pi, not -6 rad
    mid = tp.sample(4.0)
    assert math.remainder(mid.yaw_rad - 3.0, 2 * math.pi) == pytest.approx(0.5 * (2 * math.pi - 6.0), abs=1e-9)
    assert tp.sample(6.5).yaw_rad == pytest.approx(-3.0)
    # rate = d(yaw)/dt by central differences
    h = 1e-5
    fd = math.remainder(tp.sample(3.0 + h).yaw_rad - tp.sample(3.0 - h).yaw_rad, 2 * math.pi) / (2 * h)
    assert tp.sample(3.0).yaw_rate_rad_s == pytest.approx(fd, rel=1e-5)
    assert tp.sample(2.0).yaw_rate_rad_s == 0.0 and tp.sample(6.0).yaw_rate_rad_s == pytest.approx(0.0, abs=1e-12)


# --- the cascade and the command while on the ground --------------------------------------------------

def _cfg():
    return load_config("config/ardupilot-sitl.yaml")  # its mission section is for `fly`


def test_cascade_hold_keeps_every_adaptive_estimate():
    cfg = _cfg()
    held, free = Cascade.from_config(cfg), Cascade.from_config(cfg)
    ref = Reference(np.array([2.0, -1.0, -1.0]), np.zeros(3), np.zeros(3))  # far away: everything adapts
    st = _state((0.0, 0.0, 0.0), q=q_from_euler_rpy(0.0, 0.0, 0.3))
    k0 = (list(held.position.n_hat), list(held.position.d_hat), list(held.attitude.K_hat))
    for i in range(200):
        st = VehicleState(i * 0.01, st.pos_ned_m, st.vel_ned_m_s, st.q_wxyz, st.rate_frd_rad_s)
        out_h = held.update(st, ref, 0.01, hold=True)
        out_f = free.update(st, ref, 0.01)
    assert (list(held.position.n_hat), list(held.position.d_hat), list(held.attitude.K_hat)) == k0
    assert free.attitude.K_hat[0] > k0[2][0] + 0.5 and abs(free.position.d_hat[0]) > 0.1
    assert out_h.valid and out_h.thrust_n > 0.0
    assert held.rate_filter.q is None  # restarts at lift-off


def test_cycle_command_on_the_ground_is_level_at_the_vehicle_heading_with_zero_rates():
    cfg = _cfg()
    casc = Cascade.from_config(cfg)
    step = CycleCommand(casc, SafetyGuard(SafetyParams()), VehicleClock(cfg.controller.dt_max_s),
                        torque_authority_nm(cfg.vehicle), 0.0)
    yaw = 0.7
    st = _state((0.0, 0.0, 0.0), t=1.0, q=q_from_euler_rpy(0.0, 0.0, yaw))
    ref = Reference(np.array([3.0, 3.0, -0.3]), np.array([0.5, 0.5, -0.5]), np.zeros(3))
    from offboard.flight.mission import Action
    act = Action(Phase.TAKEOFF, Setpoint.TRACK, ref, ground_hold=True)
    obs = Observation(now_s=1.0, state=st, fresh=True, armed=True, mode="GUIDED")
    _act, cmd, out, _dt, _new = step.decide(act, obs, st, True, None)
    np.testing.assert_array_equal(cmd.rate_frd_rad_s, np.zeros(3))
    np.testing.assert_array_equal(cmd.torque_norm, np.zeros(3))
    assert yaw_of_q(cmd.q_d_wxyz) == pytest.approx(yaw) and cmd.q_d_wxyz[1] == cmd.q_d_wxyz[2] == 0.0
    assert cmd.thrust_norm == pytest.approx(out.thrust_norm)  # the controller's thrust
    # the same cycle off the ground asks for tilt and rates toward the reference
    casc2 = Cascade.from_config(cfg)
    step2 = CycleCommand(casc2, SafetyGuard(SafetyParams()), VehicleClock(cfg.controller.dt_max_s),
                         torque_authority_nm(cfg.vehicle), 0.0)
    _a, cmd2, _o, _d, _n = step2.decide(Action(Phase.TAKEOFF, Setpoint.TRACK, ref), obs, st, True, None)
    assert np.abs(cmd2.rate_frd_rad_s).max() > 0.05


def test_ground_command_quaternion():
    c = ground_command(0.4, -2.5)
    assert yaw_of_q(c.q_d_wxyz) == pytest.approx(-2.5) and np.linalg.norm(c.q_d_wxyz) == pytest.approx(1.0)
    assert c.thrust_norm == 0.4 and c.yaw_rate_rad_s == 0.0


# --- ArduCopter: GUIDED before arming, the STATUSTEXT reason in refusals --------------------------------

def test_ardupilot_switches_to_guided_before_arming_and_px4_arms_first():
    for flavour, first in (("ardupilot", MAV_CMD_DO_SET_MODE), ("px4", MAV_CMD_COMPONENT_ARM_DISARM)):
        m = Mission(MissionParams(warmup_s=1.0), flavour, PaperTrajectory(), 5.0)
        sent = []
        mode, armed = ("STABILIZE" if flavour == "ardupilot" else "HOLD"), False
        for i in range(400):
            now = i * 0.01
            act = m.step(Observation(now_s=now, state=_state((0, 0, 0), t=now), fresh=True, armed=armed,
                                     mode=mode, landed_state=1))
            if act.command is not None:
                cmd, params = act.command
                sent.append(cmd)
                if cmd == MAV_CMD_DO_SET_MODE:
                    mode = modes.mode_from_do_set_mode(flavour, *params[:3])
                elif cmd == MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = True
            if m.phase == Phase.TAKEOFF:
                break
        assert sent[0] == first and set(sent) == {MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM}
        assert m.phase == Phase.TAKEOFF and armed and mode == modes.offboard_mode(flavour)


def test_arming_refusal_names_the_autopilots_statustext():
    p = MissionParams(warmup_s=1.0, command_retries=1, command_timeout_s=0.5)
    m = Mission(p, "px4", PaperTrajectory(), 5.0)
    texts = [(0.2, "old news: not this one")]
    act = None
    for i in range(400):
        now = i * 0.01
        acks = {}
        if m.phase == Phase.ARM and m.t_phase is not None and now > m.t_phase + 0.05:
            acks = {MAV_CMD_COMPONENT_ARM_DISARM: Ack(now, 4)}
            if len(texts) == 1:
                texts.append((now, "Arm: LAND mode not armable"))
        act = m.step(Observation(now_s=now, state=_state((0, 0, 0), t=now), fresh=True, armed=False, mode="HOLD",
                                 landed_state=1, acks=acks, texts=tuple(texts)))
        if act.finished:
            break
    assert act.finished and act.exit_code == 1
    assert act.reason == ('arming not confirmed after 2 attempts (last MAV_RESULT 4): '
                          'the autopilot says "Arm: LAND mode not armable"')


def test_estimate_timeout_says_what_is_missing():
    m = Mission(MissionParams(estimate_timeout_s=0.5), "ardupilot", PaperTrajectory(), 5.0)
    for i in range(100):
        act = m.step(Observation(now_s=i * 0.01, armed=False, mode="STABILIZE",
                                 missing="no attitude (ATTITUDE_QUATERNION, ATTITUDE or ODOMETRY)"))
        if act.finished:
            break
    assert act.reason == ("no valid position and attitude estimate within 0.5 s "
                          "(no attitude (ATTITUDE_QUATERNION, ATTITUDE or ODOMETRY))")


# --- aggregator: broadcast ACKs, STATUSTEXT --------------------------------------------------------------

def _from_vehicle(codec_msg_bytes):
    return Codec(255, 190).parse(codec_msg_bytes)


def test_aggregator_takes_broadcast_acks_and_keeps_statustexts():
    veh = Codec(1, 1)
    agg = TelemetryAggregator((1, 1), own_sysid=255, own_compid=190)
    mav = veh.mavlink
    for tgt, cmd in (((0, 0), 511), ((255, 190), 400), ((7, 1), 176)):
        (m,) = _from_vehicle(veh.pack(mav.command_ack_encode(cmd, 0, 0, 0, *tgt)))
        agg.update(m, 1.0)
    assert set(agg.acks) == {511, 400}  # the one for 7/1 is somebody else's
    c = agg.counters
    assert c.broadcast_acks == 1 and c.not_for_us == 1
    for t, sev, text in ((2.0, 6, "EKF3 IMU0 is using GPS"), (3.0, 2, "Arm: LAND mode not armable"),
                         (4.0, 7, "debug chatter")):
        (m,) = _from_vehicle(veh.pack(mav.statustext_encode(sev, text.encode())))
        agg.update(m, t)
    assert [s.text for s in agg.statustexts] == ["EKF3 IMU0 is using GPS", "Arm: LAND mode not armable",
                                                 "debug chatter"]
    assert agg.statustext_since(2.5) == "Arm: LAND mode not armable"  # debug (7) is below INFO
    assert agg.statustext_since(4.5) is None


def test_url_is_shown_as_written():
    assert str(parse_url("tcp://127.0.0.1:5760")) == "tcp://127.0.0.1:5760"
    assert str(parse_url("udpin://127.0.0.1:14550")) == "udpin://127.0.0.1:14550"
    assert LinkUrl("tcp", "h", 1).mavsdk() == "tcpout://h:1"


# --- the attitude output's mask per autopilot ---------------------------------------------------------------

def test_attitude_output_sends_all_three_rates_to_ardupilot_and_the_yaw_rate_to_px4():
    codec, rx = Codec(), Codec(1, 1)
    cmd = Command(np.zeros(3), np.array([1.0, 0, 0, 0]), 0.05, np.zeros(3), 0.6, np.array([0.1, -0.2, 0.3]))
    (m,) = rx.parse(ENCODERS["attitude"](codec, (1, 1), 0, cmd, "ardupilot", True))
    assert m.type_mask == 0  # ArduCopter: all three rates or none (3 would re-initialise GUIDED)
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3))
    (m,) = rx.parse(ENCODERS["attitude"](codec, (1, 1), 0, cmd, "px4", False))
    assert m.type_mask == 3 and m.body_yaw_rate == pytest.approx(0.05) and m.body_roll_rate == 0.0


def test_command_of_carries_the_desired_rates_as_feed_forward():
    cfg = _cfg()
    casc = Cascade.from_config(cfg)
    st = _state((0.0, 0.0, -1.0))
    out = None
    for i in range(50):
        st = VehicleState(i * 0.01, st.pos_ned_m, st.vel_ned_m_s, st.q_wxyz, st.rate_frd_rad_s)
        out = casc.update(st, PaperTrajectory().sample(i * 0.01), 0.01)
    cmd = command_of(out, torque_authority_nm(cfg.vehicle))
    np.testing.assert_array_equal(cmd.rate_ff_frd_rad_s, out.w_d_frd_rad_s)


# --- per-stream supervision ---------------------------------------------------------------------------------

def test_stream_supervisor_re_requests_a_slowed_stream_and_reports_it():
    sup = StreamSupervisor({"ATTITUDE_QUATERNION": (31, 100.0), "LOCAL_POSITION_NED": (32, 100.0)})
    sup.start(0.0)
    asked = []
    t = 0.0
    # 2 s at 100 Hz for both, then the position drops to 4 Hz (another GCS) for 3 s
    for k in range(500):
        t = k * 0.01
        sup.received("ATTITUDE_QUATERNION", t)
        if t < 2.0 or k % 25 == 0:
            sup.received("LOCAL_POSITION_NED", t)
        asked += [(round(t, 2), mid) for mid, _hz in sup.due(t)]
    assert all(mid == 32 for _, mid in asked)
    # first re-request 4 periods (40 ms) + one cycle after the last 100 Hz sample, then once a second
    assert asked[0][0] == pytest.approx(2.05, abs=0.011) and len(asked) == 3
    d = sup.as_dict(t)
    pos, att = d["LOCAL_POSITION_NED"], d["ATTITUDE_QUATERNION"]
    assert pos["re_requests"] == 3 and att["re_requests"] == 0
    assert pos["max_age_s"] == pytest.approx(0.25, abs=0.011) and att["max_age_s"] == pytest.approx(0.01, abs=1e-6)
    assert pos["min_rate_hz"] == pytest.approx(4.0, abs=0.5) and att["rate_hz"] == pytest.approx(100.0, abs=0.5)
    assert pos["requested_hz"] == 100.0 and pos["message_id"] == 32
