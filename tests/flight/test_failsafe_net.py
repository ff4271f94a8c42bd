"""Failsafes over real UDP on 127.0.0.1, vehicle and controller as subprocesses (bounded
time, both always terminated):

- killing the controller (SIGKILL, so no Ctrl-C path runs) mid-flight makes the vehicle
  fail safe on its own as PX4 does (COM_OBL_RC_ACT 0, no manual control: RTL) within
  COM_OF_LOSS_T (1 s) + one heartbeat; RTL lands it at home and it disarms, seen by an
  independent pymavlink listener and in the vehicle's own vehicle.jsonl;
- a stale link (the vehicle SIGSTOPped for longer than safety.stale_after_s) stops the
  controller's setpoints: it goes to FAILSAFE ("telemetry stale") and sends no command
  while nothing fresh arrives, rather than flying on the last state.
"""

from __future__ import annotations

import csv
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.cli.flight_run import start_vehicle, stop_vehicle, vehicle_command  # noqa: E402
from offboard.process.children import free_udp_port

from conftest import REPO

pytestmark = pytest.mark.network

CONFIG = str(REPO / "config" / "default.yaml")
SHORT = ["--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "controller.rate_hz=100", "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "mission.takeoff_time_min_s=2", "--set", "mission.takeoff_settle_s=0.5"]
COM_OF_LOSS_T = 1.0
HEARTBEAT_S = 1.0
PX4_RTL = (4 << 16) | (5 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_OFFBOARD = 6 << 16


@pytest.fixture
def vehicle(tmp_path):
    port = free_udp_port()
    proc, info = start_vehicle(vehicle_command(port, "px4", CONFIG, tmp_path / "vehicle"))
    try:
        yield port, proc, tmp_path
    finally:
        if proc.poll() is None:
            try:
                os.kill(proc.pid, signal.SIGCONT)  # in case a test left it stopped
            except ProcessLookupError:
                pass
        stop_vehicle(proc)


def _controller(port: int, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG,
           *SHORT, *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_stderr(p: subprocess.Popen, part: str, timeout_s: float) -> list[str]:
    deadline = time.monotonic() + timeout_s
    lines: list[str] = []
    while time.monotonic() < deadline and p.poll() is None:
        r, _, _ = select.select([p.stderr], [], [], 0.2)
        if r:
            line = p.stderr.readline()
            lines.append(line)
            if part in line:
                return lines
    raise AssertionError(f"no {part!r} on the controller's stderr within {timeout_s} s:\n{''.join(lines)}")


def _reap(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.communicate(timeout=10)


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def test_sigkill_of_the_controller_makes_the_vehicle_fail_safe(vehicle):
    from pymavlink import mavutil

    port, vproc, tmp = vehicle
    p = _controller(port, "--duration", "60")
    try:
        _wait_stderr(p, "phase FLY", 25.0)
        time.sleep(0.5)
        p.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        p.wait(timeout=5)
    finally:
        _reap(p)
    # our own listener on the port the vehicle sends to (free now that the controller is dead)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190)
    seen: list[tuple[float, int, bool]] = []  # (seconds after the kill, custom_mode, armed)
    try:
        deadline = t_kill + COM_OF_LOSS_T + 15.0  # RTL from 1 m: about 4.5 s to disarmed
        while time.monotonic() < deadline:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is None or m.get_srcComponent() != 1:
                continue
            seen.append((time.monotonic() - t_kill, int(m.custom_mode), bool(m.base_mode & 128)))
            if not seen[-1][2]:
                break
    finally:
        conn.close()
    assert seen, "no HEARTBEAT from the vehicle after the kill"
    rtl = [t for t, cm, _ in seen if cm == PX4_RTL]
    assert rtl, f"vehicle never went to RTL: {seen}"
    # PX4 falls back after COM_OF_LOSS_T; the listener sees it at the next heartbeat at the latest
    assert rtl[0] <= COM_OF_LOSS_T + HEARTBEAT_S + 0.3, seen
    assert not seen[-1][2], f"RTL did not land and disarm: {seen}"
    stop_vehicle(vproc)
    rows = _jsonl(tmp / "vehicle" / "vehicle.jsonl")
    ev = [r for r in rows if r["type"] == "event"]
    modes = [(r["t"], r["data"]["new"], r["data"]["reason"]) for r in ev if r["kind"] == "mode"]
    i_off = max(i for i, m in enumerate(modes) if m[1] == "OFFBOARD" and "failsafe cleared" not in m[2])
    after = modes[i_off + 1:]
    # RTL, and once disarmed the user's mode again (the real PX4 SITL shows OFFBOARD then)
    assert [m[1] for m in after[:2]] == ["RTL", "OFFBOARD"], modes
    assert "offboard setpoint lost" in after[0][2] and "COM_OF_LOSS_T" in after[0][2]
    fs = [r for r in ev if r["kind"] == "failsafe"]
    assert fs and COM_OF_LOSS_T <= fs[0]["data"]["age_s"] <= COM_OF_LOSS_T + 0.1, fs
    assert fs[0]["text"] == "Failsafe activated: switching to RTL" and fs[0]["data"]["chain"] == \
        ["POSCTL", "ALTCTL", "STABILIZED", "RTL"]
    truth = [r for r in rows if r["type"] == "truth"][-1]
    assert truth["on_ground"] and abs(truth["pos"][0]) < 0.5 and abs(truth["pos"][1]) < 0.5


def test_stale_link_stops_the_controllers_setpoints(vehicle):
    port, vproc, tmp = vehicle
    out = tmp / "fly"
    stale_after = 0.3
    stop_s = 1.5
    p = _controller(port, "--duration", "60", "--json", "--out", str(out),
                    "--set", f"safety.stale_after_s={stale_after}")
    try:
        _wait_stderr(p, "phase FLY", 25.0)
        time.sleep(0.5)
        os.kill(vproc.pid, signal.SIGSTOP)
        try:
            lines = _wait_stderr(p, "phase FAILSAFE", stale_after + 2.0)
        finally:
            time.sleep(stop_s)
            os.kill(vproc.pid, signal.SIGCONT)
        stdout, stderr = p.communicate(timeout=20.0)
    finally:
        _reap(p)
    assert any("telemetry stale" in x for x in lines), lines
    assert p.returncode == 1, stderr
    fig = json.loads(stdout)
    assert fig["exit_reason"].startswith("telemetry stale"), fig["exit_reason"]
    assert fig["loop"]["stale_cycles"] > 0
    # the CSV of every cycle: once the state is stale, no setpoint went out
    with open(out / "flight.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    wall = [float(r["wall"]) for r in rows]
    tv = [float(r["t_vehicle"]) for r in rows]
    cmd = [math.isfinite(float(r["cmd_thrust"] or "nan")) for r in rows]  # NaN = nothing sent
    # the last cycle with a new vehicle timestamp before the gap
    i_last = None
    for i in range(1, len(rows)):
        if tv[i] == tv[i - 1] and i_last is None and wall[i] - wall[_last_change(tv, i)] > stale_after:
            i_last = _last_change(tv, i)
            break
    assert i_last is not None, "no stale gap in the log"
    gap = [i for i in range(i_last + 1, len(rows)) if tv[i] == tv[i_last]]
    stale_rows = [i for i in gap if wall[i] - wall[i_last] > stale_after + 0.02]
    assert len(stale_rows) > 50, "expected > 0.5 s of stale cycles at 100 Hz"
    sent_while_stale = [i for i in stale_rows if cmd[i]]
    assert not sent_while_stale, f"setpoints sent on stale data at walls {[wall[i] for i in sent_while_stale[:5]]}"
    # and before the gap it was streaming
    assert all(cmd[i] for i in range(i_last - 20, i_last + 1))


def _last_change(tv: list[float], i: int) -> int:
    j = i
    while j > 0 and tv[j - 1] == tv[i]:
        j -= 1
    return j
