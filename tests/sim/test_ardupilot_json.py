"""The bundled plant as ArduPilot SITL's JSON physics (sim_bridge.faces.ardupilot_json): the servo
packet and the answer byte for byte, the answer read the way SIM_JSON.cpp's parser reads
it, ArduPilot's motor order against the model's torques, the lockstep, the derived
firmware parameters, and the UDP server."""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from offboard.core.allocation import LAYOUTS, allocation_matrix
from offboard.config import load_config
from sim_bridge.faces import ardupilot_json as J

CFG = load_config(REPO / "config" / "default.yaml", ["sim.physics_rate_hz=400"])


def test_servo_packet_decodes_a_hand_built_packet():
    raw = (b"\x1a\x48"  # magic 18458 = 0x481a
           + b"\x90\x01"  # 400 Hz
           + b"\x04\x03\x02\x01"  # frame 0x01020304
           + b"\xdc\x05" + b"\xe8\x03" + b"\xd0\x07" + b"\x4c\x04"  # 1500, 1000, 2000, 1100
           + b"\x00\x00" * 12)
    pkt = J.decode_servo_packet(raw)
    assert pkt.frame_rate_hz == 400 and pkt.frame_count == 0x01020304
    assert pkt.pwm_us[:4] == (1500, 1000, 2000, 1100) and pkt.pwm_us[4:] == (0,) * 12
    assert J.encode_servo_packet(400, 0x01020304, [1500, 1000, 2000, 1100]) == raw
    assert len(raw) == J.SERVO_PACKET_BYTES == 40


@pytest.mark.parametrize("raw, why", [
    (b"\x1a\x48" + b"\x00" * 37, "39 bytes"),
    (b"\x81\x73" + b"\x90\x01" + b"\x00" * 36, "magic 29569"),  # the 32-channel packet
    (b"\x1a\x48" + b"\x00\x00" + b"\x00" * 36, "frame rate 0"),
])
def test_servo_packet_rejects(raw, why):
    with pytest.raises(J.PacketError, match=why):
        J.decode_servo_packet(raw)


def _parse_like_sim_json(text: str) -> dict:
    """SIM_JSON.cpp ``parse_sensors``: strstr(section), skip len+1, strstr(key), skip len+2,
    then sscanf("[%f, %f, %f]") or atof: no JSON parser, so the layout is what matters."""
    keys = {("", "timestamp"): 1, ("imu", "gyro"): 3, ("imu", "accel_body"): 3, ("", "position"): 3,
            ("", "velocity"): 3, ("", "quaternion"): 4}
    out = {}
    for (section, key), n in keys.items():
        p = text.find(section)
        assert p >= 0
        p = text.find(key, p + len(section) + 1)
        assert p >= 0, key
        p += len(key) + 2
        if n == 1:
            out[key] = float(re.match(r"[-+0-9.eE]+", text[p:]).group(0))
        else:  # sscanf "[%f, %f, %f]": '[' right here, numbers split by ',' and blanks
            m = re.match(r"\[\s*" + r"\s*,\s*".join([r"([-+0-9.eE]+)"] * n) + r"\s*\]", text[p:])
            assert m, f"{key}: no '[' list right after the colon: {text[p:p + 20]!r}"
            out[key] = [float(g) for g in m.groups()]
    return out


def test_state_answer_is_what_the_parser_takes():
    raw = J.encode_state(12.5, [0.1, -0.2, 1e-5], [0.0, 0.25, -9.8], [1.0, -2.0, -3.5], [0.5, 0.0, -0.1],
                         [0.9238795325112867, 0.0, 0.0, 0.3826834323650898])
    assert raw.startswith(b"\n") and raw.endswith(b"\n") and raw.count(b"\n") == 2
    text = raw.decode("ascii").strip("\n")
    assert " " not in text
    for part in ('"timestamp":12.5', '"imu":{"gyro":[', '"accel_body":[', '"position":[', '"velocity":[',
                 '"quaternion":['):
        assert part in text
    assert json.loads(text)["imu"]["gyro"] == [0.1, -0.2, 1e-5]
    got = _parse_like_sim_json(text)
    assert got["timestamp"] == 12.5 and got["gyro"] == [0.1, -0.2, 1e-5] and got["accel_body"] == [0.0, 0.25, -9.8]
    assert got["position"] == [1.0, -2.0, -3.5] and got["velocity"] == [0.5, 0.0, -0.1]
    assert got["quaternion"] == [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]
    with pytest.raises(ValueError, match="not finite"):
        J.encode_state(math.nan, [0] * 3, [0] * 3, [0] * 3, [0] * 3, [1, 0, 0, 0])


def test_motor_map_matches_ardupilot_layout():
    # AP_MotorsMatrix.cpp setup_quad_matrix: X is 45 CCW, -135 CCW, -45 CW, 135 CW, which is
    # PX4's (the model's) quad_x order; + is 90 CCW, -90 CCW, 0 CW, 180 CW.
    assert J.AP_TO_MODEL == {"quad_x": (0, 1, 2, 3), "quad_plus": (0, 1, 2, 3)}


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_ardupilot_mixer_pattern_gives_that_torque(axis):
    """ArduPilot's own factors (AP_MotorsMatrix::add_motor: roll cos(angle + 90), pitch
    cos(angle), yaw +1 CCW) for a positive roll, pitch or yaw demand, as PWM through the ESC
    map, must give a positive torque on that axis of the model (FRD) and none on the others."""
    hover = 1500.0
    pwm = []
    for angle, spin in J.AP_MOTORS["quad_x"]:
        factor = (math.cos(math.radians(angle + 90.0)), math.cos(math.radians(angle)), float(spin))[axis]
        pwm.append(round(hover + 100.0 * factor))
    w = np.array(J.pwm_to_rotor_cmd(pwm, "quad_x", CFG.vehicle.rotor_speed_max_rad_s))
    wrench = allocation_matrix(CFG.vehicle) @ (w * w)
    tau = wrench[1:]
    assert tau[axis] > 0.0
    others = [abs(tau[i]) for i in range(3) if i != axis]
    assert max(others) < 1e-3 * tau[axis]


def test_esc_map():
    w_max = 1000.0
    assert J.pwm_to_rotor_cmd([900, 1000, 1500, 2100], "quad_x", w_max) == [0.0, 0.0, 500.0, 1000.0]


def test_rest_then_climb_and_lockstep():
    ph = J.JsonPhysics(CFG)
    g = CFG.gravity_m_s2
    for k in range(40):  # disarmed: PWM 1000, on the ground
        ans = ph.handle(J.ServoPacket(400, k, (1000,) * 16))
    rec = ph.truth_record()
    assert rec["on_ground"] and rec["pos"] == [0.0, 0.0, 0.0]
    assert rec["accel_body"] == pytest.approx([0.0, 0.0, -g], abs=1e-12)
    again = ph.handle(J.ServoPacket(400, 39, (2000,) * 16))  # a resend: same frame, no step
    assert again == ans and ph.steps == 40 and ph.resends == 1
    for k in range(40, 440):  # full throttle for 1 s
        ph.handle(J.ServoPacket(400, k, (2000,) * 16))
    rec = ph.truth_record()
    assert ph.steps == 440 and rec["frame"] == 439 and ph.t == pytest.approx(1.1)
    # 4 b w_max^2 = 73.6 N on 3 kg: a climb, up to the motor lag; the specific force exceeds g
    assert rec["pos"][2] < -5.0 and not rec["on_ground"]
    assert rec["accel_body"][2] < -2.0 * g
    got = _parse_like_sim_json(ph.last_answer.decode().strip("\n"))
    assert got["timestamp"] == pytest.approx(1.1) and got["position"][2] == pytest.approx(rec["pos"][2])


def test_substeps_at_the_model_rate():
    fine = J.JsonPhysics(load_config(REPO / "config" / "default.yaml", ["sim.physics_rate_hz=1200"]))
    coarse = J.JsonPhysics(CFG)
    for k in range(400):
        fine.handle(J.ServoPacket(400, k, (1800,) * 16))  # 3 model steps a frame
        coarse.handle(J.ServoPacket(400, k, (1800,) * 16))
    assert fine.steps == coarse.steps == 400
    assert fine.plant.t == pytest.approx(1.0) and fine.t == pytest.approx(1.0)
    assert fine.plant.x[2] == pytest.approx(coarse.plant.x[2], rel=1e-3)


def _ap_actuator(t, expo, s0, s1):
    """AP_Motors_Thrust_Linearization: thrust t -> actuator (inverse of (1-e)a + e a^2)."""
    a = (-(1.0 - expo) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * t)) / (2.0 * expo)
    return s0 + (s1 - s0) * a


@pytest.mark.parametrize("config", ["default.yaml", "x500.yaml"])
def test_firmware_params_hover_and_thrust_curve(config):
    cfg = load_config(REPO / "config" / config, [])
    v = cfg.vehicle
    p = J.firmware_params(v, cfg.gravity_m_s2)
    s0, s1, e = p["MOT_SPIN_MIN"], p["MOT_SPIN_MAX"], p["MOT_THST_EXPO"]

    def thrust_n(t):  # ArduPilot's thrust t through the firmware's curve, PWM, the ESC, 4 rotors
        pwm = p["MOT_PWM_MIN"] + (p["MOT_PWM_MAX"] - p["MOT_PWM_MIN"]) * _ap_actuator(t, e, s0, s1)
        w = J.pwm_to_rotor_cmd([pwm] * 4, v.frame, v.rotor_speed_max_rad_s)[0]
        return 4.0 * v.rotor_thrust_coeff * w * w

    assert thrust_n(p["MOT_THST_HOVER"]) == pytest.approx(v.mass_kg * cfg.gravity_m_s2, rel=2e-3)
    # linear in t above the thrust at spin-min: the curve matches the ESC everywhere
    f0 = thrust_n(0.0)
    for t in (0.2, 0.5, 0.8, 1.0):
        assert (thrust_n(t) - f0) / (thrust_n(1.0) - f0) == pytest.approx(t, rel=2e-3)
    assert p["FRAME_CLASS"] == 1 and p["FRAME_TYPE"] == 1


def test_rate_p_from_torque_authority():
    p = J.firmware_params(CFG.vehicle, CFG.gravity_m_s2)
    v = CFG.vehicle
    # u = 1 of roll moves each rotor's thrust t by 0.5: rotors at +-0.5 of the span about hover
    f_span = v.rotor_thrust_coeff * v.rotor_speed_max_rad_s ** 2 * (1.0 - p["MOT_SPIN_MIN"] ** 2)
    y = np.array([y for (_x, y), _ in LAYOUTS["quad_x"]])
    roll_factor = np.array([math.cos(math.radians(a + 90.0)) for a, _ in J.AP_MOTORS["quad_x"]])
    roll_factor *= 0.5 / abs(roll_factor).max()
    tau_max = float(-(y * v.arm_length_m) @ (roll_factor * f_span))
    assert tau_max == pytest.approx(25.44, abs=0.01)
    assert p["ATC_RAT_RLL_P"] * tau_max / v.inertia_kg_m2[0] == pytest.approx(J.RATE_BW_RP_RAD_S, rel=1e-3)


def test_declination_of_the_sitl_home_is_preset():
    """EKF3 aligns its yaw to the compass before the GPS fix that sets COMPASS_DEC: with the
    fresh SITL's 0 its heading started 12.8 deg off, and the in-flight yaw alignment at 2.5 m
    then moved it by the 1.2 deg still left (the attitude error peak of a default-preset
    flight, 0.0115 > 0.01). The value is the one COMPASS_AUTODEC set at the SITL's home in a
    flight's dataflash log (PARM COMPASS_DEC 0.2233572), i.e. AP_Declination's at that place."""
    from offboard.lab.sitl import ARDUPILOT_HOME

    assert ARDUPILOT_HOME.startswith("-35.363261,149.165230,")
    for config in ("default.yaml", "x500.yaml"):
        cfg = load_config(REPO / "config" / config, [])
        assert J.firmware_params(cfg.vehicle, cfg.gravity_m_s2)["COMPASS_DEC"] == pytest.approx(0.2233572, abs=1e-7)


def test_demo_parm_path_is_absolute(tmp_path, monkeypatch):
    """The firmware runs in its own folder: a relative --out must still name its .parm file."""
    from offboard.cli.sitl import BundledPhysics

    monkeypatch.chdir(tmp_path)
    (tmp_path / "rel").mkdir()
    phys = BundledPhysics("config/default.yaml", [], Path("rel"), lambda s: None)
    sc = phys.sitl_config(tmp_path / "arducopter", CFG)
    parm = sc.extra_defaults[0]
    assert parm.is_absolute() and parm.is_file() and parm == tmp_path / "rel" / "ardupilot-physics.parm"
    assert "COMPASS_DEC      0.223357" in parm.read_text()


@pytest.mark.parametrize("config, parm", [("default.yaml", "paper_3kg.parm"), ("x500.yaml", "x500.parm")])
def test_checked_in_parm_files_are_current(config, parm):
    out = subprocess.run([sys.executable, "-m", "sim_bridge", "--physics-for", "ardupilot", "--config",
                          f"config/{config}", "--print-parm"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout == (REPO / "config" / "ardupilot" / parm).read_text()


@pytest.mark.parametrize("args, msg", [
    (["--port", "9002"], "--port goes with --physics-for"),
    (["--physics-for", "ardupilot", "--fault", "reboot@1"], "--fault is not offered"),
    (["--physics-for", "ardupilot", "--port", "70000"], "--port 70000: must be in 1..65535"),
    (["--print-parm"], "--print-parm goes with --physics-for"),
])
def test_cli_errors(args, msg):
    out = subprocess.run([sys.executable, "-m", "sim_bridge", *args], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and msg in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_server_answers_in_lockstep(tmp_path):
    from conftest import free_udp_port
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--physics-for", "ardupilot", "--port", str(port),
                             "--set", "sim.physics_rate_hz=400", "--log-dir", str(tmp_path), "--duration", "0.5"],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        ready = json.loads(proc.stdout.readline().split(" ", 1)[1])
        assert ready["local"] == f"127.0.0.1:{port}" and ready["motor_map"] == [0, 1, 2, 3]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            s.settimeout(10.0)
            s.sendto(b"junk", ("127.0.0.1", port))
            stamps = []
            for k in range(200):
                s.sendto(J.encode_servo_packet(400, k, [1000] * 4), ("127.0.0.1", port))
                data, _ = s.recvfrom(4096)
                stamps.append(_parse_like_sim_json(data.decode().strip("\n"))["timestamp"])
                if k == 10:  # a resend of frame 10 is answered with the same state
                    s.sendto(J.encode_servo_packet(400, k, [1000] * 4), ("127.0.0.1", port))
                    assert s.recvfrom(4096)[0] == data
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    assert stamps == pytest.approx([(k + 1) / 400 for k in range(200)])
    recs = [json.loads(line) for line in (tmp_path / "physics.jsonl").read_text().splitlines()]
    end = recs[-1]
    assert end["type"] == "end" and end["steps"] == 200 and end["last_frame"] == 199
    assert end["resends"] == 1 and end["bad_packets"] == 1
    truth = [r for r in recs if r["type"] == "truth"]
    assert len(truth) == 25 and truth[0]["accel_body"] == pytest.approx([0.0, 0.0, -CFG.gravity_m_s2])


def test_truth_figures_against_a_hand_computed_case():
    t = np.linspace(0.0, 10.0, 501)
    pos = np.column_stack([t, np.zeros_like(t), -np.ones_like(t)])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    q[100] = [math.cos(0.5 * 0.1), math.sin(0.5 * 0.1), 0.0, 0.0]  # 0.1 rad of roll once, in the air
    truth = {"t": t, "pos": pos, "q": q, "on_ground": np.zeros(t.size, dtype=bool)}
    tv = np.array([1.05, 2.0, 3.0, 4.0, np.nan, 20.0])  # between samples, a gap, past the end
    est = np.column_stack([tv + 0.03, np.zeros(6), -np.ones(6) + 0.04])  # 5 cm off everywhere
    ref = np.column_stack([tv, np.full(6, 0.1), -np.ones(6)])
    f = J.truth_figures(truth, tv, tv - 1.0, est, ref, settle_s=1.5)
    assert f["truth_vs_ekf_samples"] == 4
    assert f["truth_vs_ekf_rmse_m"] == pytest.approx(0.05) and f["truth_vs_ekf_max_m"] == pytest.approx(0.05)
    assert f["truth_vs_ekf_rmse_settled_m"] == pytest.approx(0.05)
    assert f["truth_pos_rmse_settled_m"] == pytest.approx(0.1)  # samples at t 3 and 4
    assert f["truth_tilt_max_deg"] == pytest.approx(math.degrees(0.1))
    assert "truth_att_err_max_settled" not in f  # no attitudes given


def test_truth_attitude_figures_against_a_hand_computed_case():
    """The estimate 1.2 deg of yaw off a level truth, the desired attitude 0.5 deg of yaw off
    the estimate: the flight sees sin(0.25 deg); the truth is 0.7 deg off q_d."""
    t = np.linspace(0.0, 10.0, 501)
    truth = {"t": t, "pos": np.zeros((t.size, 3)), "q": np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1)),
             "on_ground": np.zeros(t.size, dtype=bool)}
    tv = np.array([1.0, 2.0, 3.0, 4.0])

    def yaw_q(deg):
        a = math.radians(deg)
        return [math.cos(0.5 * a), 0.0, 0.0, math.sin(0.5 * a)]

    est_q = np.array([yaw_q(1.2)] * 4)
    q_d = np.array([yaw_q(0.7)] * 3 + [yaw_q(-5.0)])  # the last sample outside the window
    f = J.truth_figures(truth, tv, tv, np.zeros((4, 3)), np.zeros((4, 3)), 0.0, est_q, q_d,
                        np.array([True, True, True, False]))
    assert f["truth_vs_ekf_att_max_deg"] == pytest.approx(1.2, abs=1e-9)
    assert f["truth_att_err_max_settled"] == pytest.approx(math.sin(math.radians(0.35)), rel=1e-9)


def test_demo_physics_bundled_needs_the_real_firmware():
    out = subprocess.run([sys.executable, "-m", "offboard", "demo", "--physics", "bundled"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--physics bundled: only with --autopilot ardupilot-sitl" in out.stderr
