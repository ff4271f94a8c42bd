"""``--backend mavsdk`` (offboard.flight.mavsdk_flight) over real UDP on 127.0.0.1: the demo
flies the bundled vehicle through the whole mission and meets the config's bounds; a
missing vehicle and an unsupported combination give one line and exit 2."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from offboard.process.children import free_udp_port

from conftest import REPO

try:
    import mavsdk.asyncio  # noqa: F401
    _IMPORT_ERROR = None
except Exception as exc:  # noqa: BLE001 - any failure of the binary package
    _IMPORT_ERROR = exc

pytestmark = pytest.mark.skipif(_IMPORT_ERROR is not None, reason=f"mavsdk cannot be imported: {_IMPORT_ERROR}")

CONFIG = str(REPO / "config" / "default.yaml")


def _run(args, timeout):
    p = subprocess.Popen([sys.executable, "-m", "offboard", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=REPO, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)  # the demo's vehicle, in a session of its own, gets SIGTERM as its parent dies
            p.communicate()
    return p.returncode, out, err


@pytest.mark.network
def test_demo_backend_mavsdk_flies(tmp_path):
    from offboard.flight.params import load_flight_config

    rc, out, err = _run(["demo", "--backend", "mavsdk", "--duration", "10", "--json", "--out", str(tmp_path / "d")],
                        timeout=90)
    assert rc == 0, err[-3000:]
    fig = json.loads(out)
    acc = load_flight_config(Path(CONFIG), []).base.acceptance
    assert fig["backend"] == "mavsdk" and fig["accepted"] and fig["exit_reason"] == "landed"
    assert math.isfinite(fig["pos_rmse_settled_m"]) and fig["pos_rmse_settled_m"] < acc.pos_rmse_settled_m_max
    assert [m["mode"] for m in fig["mode_changes"]] == ["HOLD", "OFFBOARD", "LAND"]
    assert [p["phase"] for p in fig["phases"]][-4:] == ["FLY", "LAND", "DISARM", "DONE"]
    lp = fig["loop"]
    assert lp["backend"] == "mavsdk" and lp["state_time"] == "ATTITUDE_QUATERNION timestamp_us"
    assert lp["rate_hz"] == 100.0 and lp["missed_deadlines"] <= 0.01 * lp["cycles"] and lp["stale_cycles"] == 0
    assert lp["rx_rates_hz"]["ATTITUDE_QUATERNION"] > 50 and lp["rx_rates_hz"]["POSITION_VELOCITY_NED"] > 50
    assert (tmp_path / "d" / "flight.csv").stat().st_size > 10000
    # MAVSDK's own INFO/DEBUG lines are kept off stderr
    assert "mavsdk_impl.cpp" not in err
    # the vehicle saw only well-formed setpoints
    end = [json.loads(x) for x in (tmp_path / "d" / "vehicle.jsonl").read_text().splitlines() if '"end"' in x][-1]
    assert not any(end["counters"].values()), end["counters"]


@pytest.mark.network
def test_fly_backend_mavsdk_missing_vehicle_one_line_exit_2():
    port = free_udp_port()
    rc, out, err = _run(["fly", "--backend", "mavsdk", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG,
                         "--set", "link.heartbeat_timeout_s=1"], timeout=20)
    lines = err.strip().splitlines()
    assert rc == 2 and out == "" and len(lines) == 1, err
    assert lines[0].startswith("offboard: error: no autopilot HEARTBEAT")


def test_demo_backend_mavsdk_refuses_ardupilot_and_torque():
    for extra in (["--autopilot", "ardupilot"], ["--output", "torque"]):
        rc, out, err = _run(["demo", "--backend", "mavsdk", *extra], timeout=20)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and "--backend mavsdk" in lines[0], err


@pytest.mark.network
def test_sigint_mid_flight_backend_mavsdk_leaves_the_vehicle_landing(tmp_path):
    import select
    import time

    from offboard.cli.flight_run import start_vehicle, stop_vehicle, vehicle_command
    from test_fly import SHORT, _listen_mode

    port = free_udp_port()
    proc, _ = start_vehicle(vehicle_command(port, "px4", CONFIG, tmp_path))
    p = None
    try:
        p = subprocess.Popen([sys.executable, "-m", "offboard", "fly", "--backend", "mavsdk", "--url",
                              f"udpin://127.0.0.1:{port}", "--config", CONFIG, *SHORT, "--duration", "60", "--json"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        deadline = time.monotonic() + 30.0
        lines = []
        while time.monotonic() < deadline and not any("phase FLY" in x for x in lines):
            if select.select([p.stderr], [], [], 0.2)[0]:
                lines.append(p.stderr.readline())
        assert any("phase FLY" in x for x in lines), "".join(lines)
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20.0)
        assert p.returncode == 130, err
        assert "failsafe: interrupted (SIGINT); vehicle in LAND" in err
        assert json.loads(out)["mode_changes"][-1]["mode"] == "LAND"
        assert _listen_mode(port) == "LAND"
    finally:
        if p is not None and p.poll() is None:
            p.kill()
            p.communicate()
        stop_vehicle(proc)


def test_position_is_aligned_to_the_attitude_timestamp():
    """PositionVelocityNed has no timestamp: a position received 10 ms before the attitude is
    moved forward by velocity x 10 ms (and by at most ALIGN_MAX_S)."""
    import numpy as np

    from offboard.flight.timing import LoopStats
    from offboard.mavlink.link import ALIGN_MAX_S
    from offboard.flight.mavsdk_flight import _Telemetry

    tm = _Telemetry(LoopStats(0.01), lambda: 0.0)
    tm.pos, tm.vel, tm.pos_rx = np.array([1.0, 2.0, -3.0]), np.array([0.8, -0.4, 0.1]), 5.000
    tm.q, tm.q_t, tm.q_rx, tm.rate = np.array([1.0, 0, 0, 0]), 12.34, 5.010, np.zeros(3)
    st = tm.state()
    assert st.t_s == 12.34
    np.testing.assert_allclose(st.pos_ned_m, [1.0 + 0.008, 2.0 - 0.004, -3.0 + 0.001], atol=1e-12)
    np.testing.assert_array_equal(tm.pos, [1.0, 2.0, -3.0])  # the stored sample is not changed
    tm.pos_rx = 5.010 + 1.0  # a position far newer than the attitude: bounded shift backwards
    np.testing.assert_allclose(tm.state().pos_ned_m, tm.pos - tm.vel * ALIGN_MAX_S, atol=1e-12)
