"""`offboard fly` over real UDP on 127.0.0.1 against the bundled vehicle, both as
subprocesses; bounded time, both always terminated."""

from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
import time

import pytest

from offboard.cli.flight_run import start_vehicle, stop_vehicle, vehicle_command  # noqa: E402
from offboard.process.children import free_udp_port

from conftest import REPO, finish

CONFIG = str(REPO / "config" / "default.yaml")
# a short flight: 1 m hover above the start, figures settled after 1 s, wide bounds
SHORT = ["--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "controller.rate_hz=100", "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "acceptance.pos_rmse_settled_m_max=0.2", "--set", "acceptance.att_err_max_settled_max=0.05",
         "--set", "mission.takeoff_time_min_s=2", "--set", "mission.takeoff_settle_s=0.5"]


def _offboard(*args: str) -> list[str]:
    return [sys.executable, "-m", "offboard", *args]


@pytest.fixture
def vehicle(tmp_path):
    port = free_udp_port()
    proc, info = start_vehicle(vehicle_command(port, "px4", CONFIG, tmp_path))
    try:
        yield port, info, tmp_path
    finally:
        stop_vehicle(proc)


def _run(cmd, timeout=60.0):
    return finish(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO), timeout)


@pytest.mark.network
def test_fly_whole_sequence_over_udp(vehicle):
    port, info, tmp = vehicle
    rc, out, err = _run(_offboard("fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG, *SHORT,
                                  "--duration", "3", "--json", "--out", str(tmp / "fly")))
    assert rc == 0, err
    fig = json.loads(out)
    phases = [p["phase"] for p in fig["phases"]]
    assert phases == ["WAIT_ESTIMATE", "STREAM_WARMUP", "ARM", "SWITCH_MODE", "TAKEOFF", "FLY", "LAND", "DISARM",
                      "DONE"]
    assert [m["mode"] for m in fig["mode_changes"]] == ["HOLD", "OFFBOARD", "LAND"]
    # >= 1 s of setpoints before the OFFBOARD switch (PX4 protocol)
    t = {p["phase"]: p["t"] for p in fig["phases"]}
    assert t["SWITCH_MODE"] - t["STREAM_WARMUP"] >= 1.0
    assert fig["exit_reason"] == "landed" and fig["accepted"]
    assert fig["pos_rmse_settled_m"] < 0.2 and not fig["nan"]
    lp = fig["loop"]
    # timing floors are measured by bench/loop_jitter.py, not asserted on a shared machine;
    # here only that the statistics are there and the loop kept its rate
    assert lp["rate_hz"] == 100.0 and lp["cycles"] > 300 and lp["missed_deadlines"] <= 0.01 * lp["cycles"]
    assert lp["rx_rates_hz"]["ATTITUDE_QUATERNION"] > 50
    assert lp["scheduling"] == "SCHED_OTHER"  # fly asks for real time only when configured (offboard.process.rt)
    for key in ("pos_rmse_m", "pos_rmse_settled_m", "final_pos_err_m", "att_err_max_settled", "reach_time_s",
                "reach_time_bound_s", "torque_tv", "K_hat_max", "n_hat_max", "saturated_fraction", "nan", "wall_s",
                "sim_s", "loop", "mode_changes"):
        assert key in fig
    assert (tmp / "fly" / "flight.csv").stat().st_size > 10000
    import numpy as np

    ticks = np.genfromtxt(tmp / "fly" / "flight.csv", delimiter=",", names=True, usecols=("tick",))["tick"]
    # the tick grid starts after the loop's set-up (QuietGC's entry collection): tick 0 is the first row
    assert ticks[0] == 0 and lp["cycles"] == len(ticks)
    # the controller's .tlog reads back with pymavlink: our setpoints and the vehicle's telemetry
    from pymavlink import mavutil

    counts: dict[str, int] = {}
    log = mavutil.mavlink_connection(str(tmp / "fly" / "flight.tlog"))
    try:
        while (m := log.recv_match()) is not None:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    finally:
        log.close()
    assert counts.get("SET_ATTITUDE_TARGET", 0) > 300  # rates output at 100 Hz over several seconds
    assert counts.get("ATTITUDE_QUATERNION", 0) > 300
    assert counts.get("COMMAND_LONG", 0) >= 2 and counts.get("COMMAND_ACK", 0) >= 2  # arm, mode switch


def _listen_mode(port: int, timeout_s: float = 5.0) -> str:
    """Our own listener on the port the vehicle sends to, after the controller let go of it."""
    from offboard.mavlink import link as L

    lk = L.MavlinkLink(time.monotonic)
    lk.open(f"udpin://127.0.0.1:{port}")
    try:
        d = lk.wait_heartbeat(timeout_s)
        agg = L.TelemetryAggregator((d.sysid, d.compid))
        deadline = time.monotonic() + timeout_s
        while agg.mode is None and time.monotonic() < deadline:
            for m in lk.poll():
                agg.update(m, time.monotonic())
            time.sleep(0.02)
        return agg.mode
    finally:
        lk.close()


@pytest.mark.network
def test_sigint_mid_flight_leaves_the_vehicle_landing(vehicle):
    port, info, tmp = vehicle
    p = subprocess.Popen(_offboard("fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG, *SHORT,
                                   "--duration", "60", "--json"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 30.0
        lines = []
        while time.monotonic() < deadline:
            r, _, _ = select.select([p.stderr], [], [], 0.2)
            if r:
                line = p.stderr.readline()
                lines.append(line)
                if "phase FLY" in line:
                    break
        assert any("phase FLY" in x for x in lines), "".join(lines)
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20.0)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130
    assert "failsafe: interrupted (SIGINT); vehicle in LAND" in err
    fig = json.loads(out)
    assert fig["mode_changes"][-1]["mode"] == "LAND"
    # seen by an independent listener: the vehicle is in LAND, not in OFFBOARD without setpoints
    assert _listen_mode(port) == "LAND"


def _one_line_exit_2(rc, out, err):
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("offboard: error: "), err
    return lines[0]


def test_bad_url_one_line_exit_2():
    line = _one_line_exit_2(*_run(_offboard("fly", "--url", "udp//nowhere", "--config", CONFIG), timeout=20))
    assert "bad URL 'udp//nowhere'" in line


def test_bad_config_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: " + CONFIG + "\nsafety:\n  fence_radius_m: -3\n")
    line = _one_line_exit_2(*_run(_offboard("fly", "--url", "udpin://127.0.0.1:14999", "--config", str(bad)),
                                  timeout=20))
    assert "safety.fence_radius_m: must be > 0.0" in line and "bad.yaml" in line


@pytest.mark.network
def test_missing_vehicle_one_line_exit_2():
    port = free_udp_port()
    t0 = time.monotonic()
    line = _one_line_exit_2(*_run(_offboard("fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG,
                                            "--set", "link.heartbeat_timeout_s=1"), timeout=20))
    assert "no autopilot HEARTBEAT" in line and time.monotonic() - t0 < 10.0


MINIMAL_CONTROLLER = '''
import numpy as np
from offboard import ControlOutput, ThrustCurve


class HoverP:
    """Only the flight's members: name, reset, update (a thrust-vector P-D and an attitude P)."""

    name = "hover_p"

    def __init__(self, cfg):
        self.m, self.g = cfg.vehicle.mass_kg, cfg.gravity_m_s2
        self.curve = ThrustCurve.for_vehicle(cfg.vehicle, cfg.gravity_m_s2)  # thrust [N] -> throttle

    def reset(self):
        pass

    def update(self, state, ref, dt_s, *, hold=False):
        e_p, e_v = state.pos_ned_m - ref.pos_ned_m, state.vel_ned_m_s - ref.vel_ned_m_s
        f = self.m * (ref.acc_ned_m_s2 - 4.0 * e_p - 3.0 * e_v - np.array([0.0, 0.0, self.g]))
        w, x, y, z = state.q_wxyz
        body_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        thrust = float(max(-f @ body_z, 0.0))
        b3 = -f / np.linalg.norm(f)
        tilt_body = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)],
                              [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
                              [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]]) @ b3
        rate = 6.0 * np.array([-tilt_body[1], tilt_body[0], 0.0])  # tilt the body z onto b3
        return ControlOutput(True, thrust, self.curve.to_norm(thrust), np.zeros(3), rate,
                             np.array([1.0, 0.0, 0.0, 0.0]), e_pos_ned_m=e_p, e_vel_ned_m_s=e_v)
'''


@pytest.mark.network
def test_fly_a_controller_of_ones_own_package(vehicle):
    """``fly --controller mypkg.mod:HoverP`` from the folder that holds mypkg: a class outside
    the package that has only the members a flight calls, flown from the ground to a landing."""
    port, info, tmp = vehicle
    (tmp / "mypkg").mkdir()
    (tmp / "mypkg" / "__init__.py").write_text("")
    (tmp / "mypkg" / "mod.py").write_text(MINIMAL_CONTROLLER)
    p = subprocess.run(_offboard("fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG, *SHORT,
                                 "--controller", "mypkg.mod:HoverP", "--duration", "4", "--json",
                                 "--out", str(tmp / "fly")),
                       capture_output=True, text=True, cwd=tmp, timeout=90)
    assert p.returncode == 0, p.stderr[-3000:]
    fig = json.loads(p.stdout)
    assert fig["controller"] == "mypkg.mod:HoverP" and fig["exit_reason"] == "landed" and fig["accepted"]
    assert fig["pos_rmse_settled_m"] < 0.2
