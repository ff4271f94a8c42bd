"""The paper's vehicle as ArduPilot SITL's external physics (``--model JSON``), in lockstep.

    sim-vehicle --physics-for ardupilot [--port P] [--config FILE] [--set KEY=VALUE ...]
                [--log-dir DIR] [--duration S]

ArduPilot's JSON backend (``libraries/SITL/SIM_JSON.cpp`` and
``libraries/SITL/examples/JSON/readme.md`` in ArduPilot's tree) sends, every physics frame,
one binary servo packet to UDP port 9002 + 10 N of this program (``-I N``)::

    uint16 magic = 18458, uint16 frame_rate [Hz], uint32 frame_count, uint16 pwm[16] [us]

little-endian, 40 bytes, and blocks until the answer comes back to the sender's address: one
JSON object framed by ``"\\n"`` on both sides. Its parser (``JSON::parse_sensors``) looks
for ``"key":`` and expects ``[`` or the number right after the colon, so the answer is
written compact (no blanks). Fields: ``timestamp`` (s of physics time; a timestamp that goes
back is taken for a physics reset), ``imu.gyro`` (rad/s, body FRD), ``imu.accel_body``
(m/s^2, body FRD, specific force: (0, 0, -g) at rest), ``position`` (m, NED from the home
given to the firmware), ``velocity`` (m/s, NED) and ``quaternion`` ([w, x, y, z], body to
NED). GPS, barometer and compass are the firmware's own, synthesised from these.

One servo packet is one physics frame of 1/frame_rate s (sub-stepped at the model's
``sim.physics_rate_hz`` when the frame is longer than one model step). A packet that repeats
the previous frame count (the firmware resends after 1 s without an answer) is answered
again with the same state, without stepping: the number of steps always equals the number
of distinct frames, which is the lockstep.

PWM to rotor speed, an ESC linear in speed: ``c = (pwm - 1000) / 1000`` clamped to [0, 1],
rotor speed command ``c * rotor_speed_max_rad_s`` (below 1000 us, or 1000: stopped), so the
thrust of a rotor is ``b (c w_max)^2``. ``config/ardupilot/paper_3kg.parm`` sets the
firmware's thrust curve to match (docs/ardupilot-physics.md).

Motor order. ArduPilot's quad X (``libraries/AP_Motors/AP_MotorsMatrix.cpp``,
``setup_quad_matrix``, ``MOTOR_FRAME_TYPE_X``): motor 1 at 45 deg (front right) CCW, motor 2
at -135 deg (rear left) CCW, motor 3 at -45 deg (front left) CW, motor 4 at 135 deg (rear
right) CW; quad + (``MOTOR_FRAME_TYPE_PLUS``): 1 at 90 (right) CCW, 2 at -90 (left) CCW, 3 at
0 (front) CW, 4 at 180 (rear) CW. Servo output i is motor i (SERVOi_FUNCTION 33..36 by
default). :data:`AP_TO_MODEL` is derived from the angles and spins against the model's own
layout (``offboard.core.allocation.LAYOUTS``) rather than assumed; for both frames it comes out the
identity, since PX4's numbering that the model uses is the same for these two frames.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

from offboard.core.allocation import LAYOUTS

SERVO_MAGIC_16 = 18458  # 16-channel packet (SIM_JSON.h servo_packet_16)
SERVO_FORMAT = "<HHI16H"
SERVO_PACKET_BYTES = struct.calcsize(SERVO_FORMAT)  # 40
DEFAULT_PORT = 9002  # + 10 per SITL instance
PWM_OFF_US = 1000
PWM_FULL_US = 2000
TRUTH_LOG_RATE_HZ = 50.0

# ArduPilot's motor definitions: (angle from the nose, deg, clockwise seen from above; +1 CCW).
AP_MOTORS = {
    "quad_x": ((45.0, 1), (-135.0, 1), (-45.0, -1), (135.0, -1)),
    "quad_plus": ((90.0, 1), (-90.0, 1), (0.0, -1), (180.0, -1)),
}


class PacketError(ValueError):
    """A datagram that is not a 16-channel JSON servo packet."""


@dataclass(frozen=True)
class ServoPacket:
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]  # 16 channels


def decode_servo_packet(data: bytes) -> ServoPacket:
    """The firmware's servo packet (``JSON::output_servos``); :class:`PacketError` otherwise."""
    if len(data) != SERVO_PACKET_BYTES:
        raise PacketError(f"{len(data)} bytes, expected {SERVO_PACKET_BYTES}")
    magic, rate, count, *pwm = struct.unpack(SERVO_FORMAT, data)
    if magic != SERVO_MAGIC_16:
        raise PacketError(f"magic {magic}, expected {SERVO_MAGIC_16} (16 channels)")
    if rate == 0:
        raise PacketError("frame rate 0")
    return ServoPacket(rate, count, tuple(pwm))


def encode_servo_packet(frame_rate_hz: int, frame_count: int, pwm_us) -> bytes:
    """The inverse of :func:`decode_servo_packet` (what the firmware sends; for tests)."""
    pwm = list(pwm_us) + [0] * (16 - len(pwm_us))
    return struct.pack(SERVO_FORMAT, SERVO_MAGIC_16, frame_rate_hz, frame_count, *pwm[:16])


def _vec(v) -> str:
    return "[" + ",".join(repr(float(a)) for a in v) + "]"


def encode_state(timestamp_s: float, gyro_frd_rad_s, accel_body_frd_m_s2, pos_ned_m, vel_ned_m_s, q_wxyz) -> bytes:
    """The answer: one compact JSON object framed by newlines (what ``JSON::recv_fdm`` takes
    between two newlines). Raises ValueError on a non-finite value (the parser would read it
    as a number it is not)."""
    vals = [timestamp_s, *gyro_frd_rad_s, *accel_body_frd_m_s2, *pos_ned_m, *vel_ned_m_s, *q_wxyz]
    if not all(math.isfinite(float(a)) for a in vals):
        raise ValueError("state not finite")
    text = (f'{{"timestamp":{float(timestamp_s)!r},"imu":{{"gyro":{_vec(gyro_frd_rad_s)},'
            f'"accel_body":{_vec(accel_body_frd_m_s2)}}},"position":{_vec(pos_ned_m)},'
            f'"velocity":{_vec(vel_ned_m_s)},"quaternion":{_vec(q_wxyz)}}}')
    return ("\n" + text + "\n").encode("ascii")


def motor_map(frame: str) -> tuple[int, ...]:
    """``m[i]``: the model's rotor (index in ``offboard.core.allocation.LAYOUTS[frame]``) that is
    ArduPilot's motor i + 1, matched by position and spin direction."""
    layout = LAYOUTS[frame]
    out = []
    for angle_deg, spin in AP_MOTORS[frame]:
        x, y = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
        hits = [j for j, ((xj, yj), sj) in enumerate(layout) if abs(xj - x) < 1e-9 and abs(yj - y) < 1e-9 and sj == spin]
        if len(hits) != 1:
            raise ValueError(f"frame {frame}: ArduPilot motor at {angle_deg:g} deg has no single match in the model")
        out.append(hits[0])
    return tuple(out)


AP_TO_MODEL = {frame: motor_map(frame) for frame in AP_MOTORS}


def pwm_to_rotor_cmd(pwm_us, frame: str, rotor_speed_max_rad_s: float) -> list[float]:
    """Servo outputs 1..4 (ArduPilot's motors 1..4) to the model's 4 rotor speed commands
    [rad/s] (in the model's order): linear ESC, 1000 us and below stopped, 2000 us full."""
    cmd = [0.0] * 4
    for i, j in enumerate(AP_TO_MODEL[frame]):
        c = (pwm_us[i] - PWM_OFF_US) / (PWM_FULL_US - PWM_OFF_US)
        cmd[j] = min(max(c, 0.0), 1.0) * rotor_speed_max_rad_s
    return cmd


class JsonPhysics:
    """The plant (``sim_bridge.physics.dynamics.Plant``) stepped one frame per servo packet. Pure:
    bytes in, bytes out, no socket and no clock."""

    def __init__(self, cfg):
        from sim_bridge.physics.plant import initial_x, plant_vehicle
        from sim_bridge.physics.dynamics import Plant, PlantParams

        if not cfg.sim.motors:
            raise ValueError("sim.motors: the ArduPilot physics needs the rotor model (sim.motors: true)")
        if cfg.vehicle.frame not in AP_MOTORS:
            raise ValueError(f"vehicle.frame {cfg.vehicle.frame}: no ArduPilot motor layout known")
        self.cfg = cfg
        v = plant_vehicle(cfg)
        # The ESC can stop a rotor (disarmed): the model's idle is the firmware's MOT_SPIN_ARM.
        params = replace(PlantParams.build(v, cfg.sim, cfg.gravity_m_s2), rotor_min=0.0)
        x0 = initial_x(cfg)
        if cfg.sim.ground and x0[2] >= cfg.sim.ground_down_m:
            x0[13:17] = [0.0] * 4
        self.plant = Plant(params, x0, cfg.sim.ground, cfg.sim.ground_down_m)
        self.plant.set_input([0.0] * 4)
        self.g = cfg.gravity_m_s2
        self.frame = cfg.vehicle.frame
        self.w_max = v.rotor_speed_max_rad_s
        self.physics_rate_hz = cfg.sim.physics_rate_hz
        self.t = 0.0
        self.steps = 0  # physics frames stepped
        self.resends = 0  # packets answered again without a step
        self.last_frame: Optional[int] = None
        self.last_answer: Optional[bytes] = None
        self.last_pwm: tuple[int, ...] = (0,) * 16
        self.accel_body = [0.0, 0.0, -self.g]

    def handle(self, pkt: ServoPacket) -> bytes:
        if pkt.frame_count == self.last_frame and self.last_answer is not None:
            self.resends += 1
            return self.last_answer
        dt = 1.0 / pkt.frame_rate_hz
        n = max(1, math.ceil(dt * self.physics_rate_hz - 1e-9))
        h = dt / n
        p = self.plant
        p.set_input(pwm_to_rotor_cmd(pkt.pwm_us, self.frame, self.w_max))
        v0 = p.x[3:6]
        for _ in range(n):
            p.step(h)
        self.t += dt
        self.steps += 1
        x = p.x
        a_ned = [(x[3 + i] - v0[i]) / dt for i in range(3)]
        a_ned[2] -= self.g  # specific force: acceleration minus gravity (NED, +z down)
        self.accel_body = _ned_to_body(x[6:10], a_ned)
        self.last_frame = pkt.frame_count
        self.last_pwm = pkt.pwm_us
        self.last_answer = encode_state(self.t, x[10:13], self.accel_body, x[0:3], x[3:6], x[6:10])
        return self.last_answer

    def finite(self) -> bool:
        return all(math.isfinite(a) for a in self.plant.x)

    def truth_record(self) -> dict:
        x = self.plant.x
        return {"type": "truth", "t": self.t, "frame": self.last_frame, "steps": self.steps, "pos": x[0:3],
                "vel": x[3:6], "q": x[6:10], "rate": x[10:13], "rotor": x[13:17], "accel_body": self.accel_body,
                "pwm": list(self.last_pwm[:4]), "on_ground": self.plant.on_ground}


def _ned_to_body(q, v) -> list[float]:
    """R(q)^T v for the body-to-NED quaternion q = [w, x, y, z]."""
    w, x, y, z = q
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return [r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2] for i in range(3)]


def serve(cfg, port: int, log_dir: Optional[str], duration_s: Optional[float], config_dict: Optional[dict] = None,
          out=sys.stdout) -> int:
    """Bind 127.0.0.1:port, answer servo packets until SIGINT/SIGTERM or ``duration_s`` of
    physics time. Prints ``READY {...}``; writes ``physics.jsonl`` (start, truth at 50 Hz,
    events, end) in ``log_dir``. Exit status 0, 1 if the physics diverges, 2 for a bad port."""
    try:
        physics = JsonPhysics(cfg)
    except ValueError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        print(f"sim-vehicle: error: --port {port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    jsonl = None
    if log_dir:
        try:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            jsonl = open(Path(log_dir) / "physics.jsonl", "w", encoding="utf-8")
        except OSError as exc:
            sock.close()
            print(f"sim-vehicle: error: --log-dir {log_dir}: {exc.strerror or exc}", file=sys.stderr)
            return 2

    def log(obj) -> None:
        if jsonl is not None:
            jsonl.write(json.dumps(obj) + "\n")

    stop = {"sig": None}

    def _stop(signum, _frame) -> None:
        stop["sig"] = signum

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    ready = {"physics_for": "ardupilot", "local": f"127.0.0.1:{sock.getsockname()[1]}",
             "vehicle": cfg.vehicle.name, "frame": cfg.vehicle.frame, "physics_rate_hz": cfg.sim.physics_rate_hz,
             "motor_map": list(AP_TO_MODEL[cfg.vehicle.frame])}
    log({"type": "start", "wall_epoch_s": time.time(), **ready, "config": config_dict})
    print("READY " + json.dumps(ready), file=out, flush=True)
    bad = 0
    rc = 0
    wall0 = time.monotonic()
    first_wall = None
    peer = None
    frame_rate = rate_logged = None
    rate_since = 0
    log_every = 1
    try:
        while stop["sig"] is None:
            r, _, _ = select.select([sock], [], [], 0.2)
            if not r:
                continue
            data, addr = sock.recvfrom(2048)
            try:
                pkt = decode_servo_packet(data)
            except PacketError as exc:
                bad += 1
                if bad <= 5:
                    log({"type": "event", "t": physics.t, "kind": "bad_packet", "text": str(exc)})
                continue
            if peer != addr:
                log({"type": "event", "t": physics.t, "kind": "peer", "text": f"servo packets from {addr[0]}:{addr[1]}"})
                peer = addr
            if frame_rate != pkt.frame_rate_hz:  # the firmware moves it by 1 Hz a frame to SIM_RATE_HZ
                frame_rate, rate_since = pkt.frame_rate_hz, physics.steps
                log_every = max(1, round(frame_rate / TRUTH_LOG_RATE_HZ))
            elif rate_logged != frame_rate and physics.steps - rate_since >= 100:
                rate_logged = frame_rate
                log({"type": "event", "t": physics.t, "kind": "frame_rate", "text": f"{frame_rate} Hz",
                     "data": {"frame_rate_hz": frame_rate}})
            if first_wall is None:
                first_wall = time.monotonic()
            steps = physics.steps
            try:
                answer = physics.handle(pkt)
            except ValueError:
                log({"type": "event", "t": physics.t, "kind": "diverged", "text": "physics not finite"})
                print(f"sim-vehicle: error: physics diverged at t = {physics.t:.3f} s", file=sys.stderr)
                rc = 1
                break
            sock.sendto(answer, addr)
            if physics.steps != steps and physics.steps % log_every == 0:
                log(physics.truth_record())
            if duration_s is not None and physics.t >= duration_s - 1e-9:
                break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        wall = time.monotonic() - (first_wall if first_wall is not None else wall0)
        log({"type": "end", "t": physics.t, "steps": physics.steps, "last_frame": physics.last_frame,
             "resends": physics.resends, "bad_packets": bad, "wall_s": wall,
             "real_time_factor": physics.t / wall if wall > 0 else None})
        sock.close()
        if jsonl is not None:
            jsonl.close()
    return rc


# --- firmware parameters for a model (config/ardupilot/*.parm) ---------------------------------

SIM_RATE_HZ = 400
SPIN_ARM = 0.10  # the ESC's idle when armed (the model's idle speed is 0.1 w_max for both vehicles)
SPIN_MIN = 0.15
SPIN_MAX = 1.0  # the modelled ESC is linear to full speed
RATE_BW_RP_RAD_S = 15.0  # roll/pitch rate-loop crossover chosen (motor lag 0.02 s: pole at 50 rad/s)
RATE_BW_YAW_RAD_S = 1.0  # yaw: ~30 times less torque authority per unit inertia
ANGLE_P_RP = 4.0  # [1/s], below a quarter of the rate loop's crossover
ANGLE_P_YAW = 0.25
ACCEL_USE = 0.5  # share of the torque authority left at hover that the shaping may command
# COMPASS_DEC [rad] at the SITL's home (offboard.sitl.ARDUPILOT_HOME, ArduPilot's CMAC field), the
# value COMPASS_AUTODEC takes from the firmware's own table (AP_Declination) at the first GPS fix.
SITL_HOME_DECLINATION_RAD = 0.2233572


def firmware_params(v, gravity_m_s2: float) -> dict[str, float]:
    """ArduCopter parameters that fly the model ``v`` (offboard.core.params.VehicleParams) through
    this physics: frame, thrust curve, hover throttle, rate and angle gains, accelerations.

    Thrust curve (``libraries/AP_Motors/AP_Motors_Thrust_Linearization.cpp``): the mixer's
    thrust t in [0, 1] is sent as actuator ``s0 + (s1 - s0) a`` with ``(1 - e) a + e a^2 = t``
    (s0 = MOT_SPIN_MIN, s1 = MOT_SPIN_MAX, e = MOT_THST_EXPO; PWM = MOT_PWM_MIN + 1000 x
    actuator). The ESC here makes a rotor's thrust ``b (c w_max)^2`` at actuator c, so the thrust
    above the one at spin-min, normalised, is ``(2 s0 a + D a^2) / (2 s0 + D)`` with
    D = s1 - s0: exactly ArduPilot's curve with ``e = D / (2 s0 + D)``. What the curve leaves
    out is the thrust at spin-min, ``(s0 / s1)^2`` of the maximum, a constant the hover
    throttle absorbs. MOT_THST_HOVER is then the t of a quarter of the weight per rotor.

    Rate gains. ArduPilot's rate controller outputs a normalised torque u in [-1, 1]; the
    mixer (``AP_MotorsMatrix::normalise_rpy_factors``) scales roll, pitch and yaw factors to
    +-0.5, so u = 1 changes each rotor's t by 0.5, i.e. its thrust by 0.5 F_span with
    F_span = b w_max^2 (s1^2 - s0^2). The torque at u = 1 is therefore, for quad X,
    ``tau_rp = 4 * 0.5 F_span * L / sqrt(2)`` about roll and pitch and
    ``tau_y = 4 * 0.5 F_span * c / b`` about yaw (quad +: ``2 * 0.5 F_span L`` for roll
    and pitch, the two rotors on the axis add nothing). With only P, ``J w_dot = P tau_max e``
    is a first-order loop of crossover ``P tau_max / J``: P = bandwidth * J / tau_max. I = P
    (roll, pitch) and P / 10 (yaw), ArduCopter's own ratios; D = 0.027 P, the ratio of
    ArduCopter's defaults (0.0036 / 0.135).

    Accelerations (ATC_ACCEL_*_MAX, centi-degrees/s^2): ``ACCEL_USE`` of the acceleration
    the rotors can give at hover, where a rotor has ``min(t_hover, 1 - t_hover)`` of
    headroom, i.e. u up to twice that.

    Declination. A fresh SITL (no eeprom.bin) has COMPASS_DEC 0 and EKF3 aligns its yaw to the
    compass (``NavEKF3_core::setYawFromMag``, ``AP_NavEKF3_MagFusion.cpp``) about 5 s after
    start, before the GPS fix that sets the declination: the heading starts one declination
    (12.8 deg) off. The ground heading fusion of EK3_MAG_CAL 3 takes that out over minutes
    (still 2.2 deg at take-off), and the in-flight yaw alignment at 2.5 m
    (``controlMagYawReset``, EKF3_MAG_FINAL_RESET_ALT) then moves the estimate by what is left
    in one step. COMPASS_DEC at the home, as a vehicle that had a GPS fix there before would
    have saved it, makes the first alignment right (COMPASS_AUTODEC still sets it at the fix).
    Elsewhere than at the SITL's home this entry is no worse than the default 0."""
    L, b, c = v.arm_length_m, v.rotor_thrust_coeff, v.rotor_drag_coeff
    w_max = v.rotor_speed_max_rad_s
    s0, s1 = SPIN_MIN, SPIN_MAX
    d = s1 - s0
    expo = d / (2.0 * s0 + d)
    c_hover = math.sqrt(v.mass_kg * gravity_m_s2 / (4.0 * b)) / w_max
    t_hover = (c_hover * c_hover - s0 * s0) / (s1 * s1 - s0 * s0)
    f_span = b * w_max * w_max * (s1 * s1 - s0 * s0)
    if v.frame == "quad_x":
        tau_rp = 4.0 * 0.5 * f_span * L / math.sqrt(2.0)
    else:
        tau_rp = 2.0 * 0.5 * f_span * L
    tau_y = 4.0 * 0.5 * f_span * c / b
    jx, jy, jz = v.inertia_kg_m2
    p_r = RATE_BW_RP_RAD_S * jx / tau_rp
    p_p = RATE_BW_RP_RAD_S * jy / tau_rp
    p_y = RATE_BW_YAW_RAD_S * jz / tau_y
    u_head = 2.0 * min(t_hover, 1.0 - t_hover)
    # ArduPilot's ranges: ATC_ACCEL_R/P_MAX 0..180000, ATC_ACCEL_Y_MAX 0..72000 cdeg/s^2
    acc = lambda tau, j, hi: min(100.0 * math.degrees(ACCEL_USE * u_head * tau / j), hi)  # noqa: E731
    r = lambda x, n=4: float(f"{x:.{n}g}")  # noqa: E731
    return {
        "FRAME_CLASS": 1, "FRAME_TYPE": 1 if v.frame == "quad_x" else 0,
        "MOT_PWM_MIN": PWM_OFF_US, "MOT_PWM_MAX": PWM_FULL_US,
        "MOT_SPIN_ARM": SPIN_ARM, "MOT_SPIN_MIN": SPIN_MIN, "MOT_SPIN_MAX": SPIN_MAX,
        "MOT_THST_EXPO": r(expo), "MOT_THST_HOVER": r(t_hover),
        "MOT_BAT_VOLT_MAX": 0, "MOT_BAT_VOLT_MIN": 0,  # the modelled ESC has no battery sag
        "ATC_RAT_RLL_P": r(p_r), "ATC_RAT_RLL_I": r(p_r), "ATC_RAT_RLL_D": r(0.027 * p_r),
        "ATC_RAT_PIT_P": r(p_p), "ATC_RAT_PIT_I": r(p_p), "ATC_RAT_PIT_D": r(0.027 * p_p),
        "ATC_RAT_YAW_P": r(p_y), "ATC_RAT_YAW_I": r(0.1 * p_y), "ATC_RAT_YAW_D": 0,
        "ATC_ANG_RLL_P": ANGLE_P_RP, "ATC_ANG_PIT_P": ANGLE_P_RP, "ATC_ANG_YAW_P": ANGLE_P_YAW,
        "ATC_ACCEL_R_MAX": round(acc(tau_rp, jx, 180000.0), -2),
        "ATC_ACCEL_P_MAX": round(acc(tau_rp, jy, 180000.0), -2),
        "ATC_ACCEL_Y_MAX": round(acc(tau_y, jz, 72000.0), -1),
        # SITL's physics frame rate (default 1200 Hz): one frame per main-loop cycle
        # (SCHED_LOOP_RATE 400) is a third of the packets for the same control.
        "SIM_RATE_HZ": SIM_RATE_HZ,
        "COMPASS_DEC": SITL_HOME_DECLINATION_RAD,
    }


PARM_HEADER = """ArduCopter parameters for {name} behind `sim-vehicle --physics-for ardupilot`
(sim_bridge.faces.ardupilot_json.firmware_params; docs/ardupilot-physics.md says how each is derived).
Load after ArduPilot's copter.parm: arducopter --model JSON:127.0.0.1 --defaults copter.parm,THIS
Regenerate: sim-vehicle --physics-for ardupilot --config {config} --print-parm > THIS"""


def format_parm(params: dict[str, float], header: str) -> str:
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    lines += [f"{k:<16} {v:g}" for k, v in params.items()]
    return "\n".join(lines) + "\n"


# --- ground truth against the flight's log -----------------------------------------------------

def read_truth_log(path) -> tuple[dict, dict]:
    """``physics.jsonl`` -> (arrays t, pos, q, on_ground of the truth records; the lockstep
    figures of its end record). ValueError without truth or end record."""
    import numpy as np

    t, pos, q, ground, end = [], [], [], [], None
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            r = json.loads(line)
            if r.get("type") == "truth":
                t.append(r["t"])
                pos.append(r["pos"])
                q.append(r["q"])
                ground.append(bool(r["on_ground"]))
            elif r.get("type") == "end":
                end = r
    if not t or end is None:
        raise ValueError(f"{path}: no truth records or no end record")
    figures = {"steps": end["steps"], "frames": None if end["last_frame"] is None else end["last_frame"] + 1,
               "lockstep": end["last_frame"] is not None and end["steps"] == end["last_frame"] + 1,
               "resends": end["resends"], "bad_packets": end["bad_packets"], "sim_s": end["t"],
               "wall_s": end["wall_s"], "real_time_factor": end["real_time_factor"]}
    return {"t": np.array(t), "pos": np.array(pos), "q": np.array(q), "on_ground": np.array(ground)}, figures


def truth_figures(truth: dict, t_vehicle_s, t_traj_s, est_pos_ned_m, ref_pos_ned_m, settle_s: float,
                  est_q=None, q_d=None, att_window=None) -> dict:
    """The truth at the flight's samples (linear interpolation at the vehicle's time stamps,
    which in lockstep are the physics' time): position error of the firmware's estimate
    (``truth_vs_ekf_*``, every sample in the truth's span; ``_settled`` from ``settle_s`` of
    trajectory time), the true tracking error against the reference once settled
    (``truth_pos_rmse_settled_m``, what the flight's own RMSE measures on the estimate), and
    the largest true tilt in the air.

    With the flight's estimated and desired quaternions ([w, x, y, z] rows) and a boolean
    ``att_window`` (the samples the flight's ``att_err_max_settled`` is taken over): the
    largest angle between the firmware's attitude estimate and the truth
    (``truth_vs_ekf_att_max_deg``) and the attitude error |vec(q_d^-1 q)| on the true
    attitude (``truth_att_err_max_settled``; the flight's own figure is on the estimate)."""
    import numpy as np

    tv = np.asarray(t_vehicle_s, dtype=float)
    tt = np.asarray(t_traj_s, dtype=float)
    est = np.asarray(est_pos_ned_m, dtype=float)
    ref = np.asarray(ref_pos_ned_m, dtype=float)
    ok = np.isfinite(tv) & np.isfinite(est).all(axis=1) & (tv >= truth["t"][0]) & (tv <= truth["t"][-1])
    tru = np.column_stack([np.interp(tv[ok], truth["t"], truth["pos"][:, i]) for i in range(3)])
    err = np.linalg.norm(est[ok] - tru, axis=1)
    settled = np.isfinite(tt[ok]) & (tt[ok] >= settle_s)
    track = settled & np.isfinite(ref[ok]).all(axis=1)
    q = truth["q"]
    cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    air = ~truth["on_ground"]

    def rms(x):
        return float(np.sqrt(np.mean(x * x))) if x.size else None

    att = {}
    if est_q is not None and q_d is not None and att_window is not None:
        win = ok & np.asarray(att_window, dtype=bool)
        qe, qd = np.asarray(est_q, dtype=float)[win], np.asarray(q_d, dtype=float)[win]
        fin = np.isfinite(qe).all(axis=1) & np.isfinite(qd).all(axis=1)
        qt = np.column_stack([np.interp(tv[win][fin], truth["t"], q[:, i]) for i in range(4)])
        qt /= np.linalg.norm(qt, axis=1, keepdims=True)
        qe, qd = qe[fin], qd[fin]
        if len(qt):
            dot_est = np.abs(np.sum(qe * qt, axis=1))
            # |vec(q_d^-1 q)| = sqrt(1 - (q_d . q)^2) for unit quaternions
            dot_d = np.abs(np.sum(qd * qt, axis=1))
            att = {"truth_vs_ekf_att_max_deg": float(np.degrees(2.0 * np.arccos(np.clip(dot_est, 0, 1))).max()),
                   "truth_att_err_max_settled": float(np.sqrt(np.clip(1.0 - dot_d ** 2, 0, 1)).max())}
    return {
        **att,
        "truth_vs_ekf_rmse_m": rms(err), "truth_vs_ekf_max_m": float(err.max()) if err.size else None,
        "truth_vs_ekf_rmse_settled_m": rms(err[settled]), "truth_vs_ekf_samples": int(err.size),
        "truth_pos_rmse_settled_m": rms(np.linalg.norm(ref[ok][track] - tru[track], axis=1)),
        "truth_tilt_max_deg": float(np.degrees(np.arccos(np.clip(cos_tilt[air], -1, 1))).max()) if air.any() else 0.0,
    }
