"""The paper's vehicle behind ArduPilot's own firmware: ``offboard demo --autopilot
ardupilot-sitl --physics bundled`` runs the real ArduCopter SITL with the bundled model as its
JSON physics (sim_bridge.faces.ardupilot_json), flies 20 s from the ground and lands, accepted by
config/default.yaml's bounds, at SITL --speedup 2 with the loop's ticks on the vehicle's time
(about 70 s of wall time on a loaded 2-core machine, 85 s at 1x; at 4x the loop missed 9 % of
its deadlines there). Without the binary this test skips (one reason line); with CI=true it
fails (tests/conftest.py)."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import sys
import time

import pytest

from conftest import REPO

pytestmark = [pytest.mark.sitl, pytest.mark.network]


def test_demo_on_bundled_physics_behind_real_firmware(ardupilot_sitl_binary, tmp_path):
    from offboard.process.children import run_to_end
    from offboard.lab.sitl import pid_alive

    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "offboard", "demo", "--autopilot", "ardupilot-sitl", "--physics", "bundled",
           "--sitl-binary", str(ardupilot_sitl_binary.path), "--config", "config/default.yaml", "--speedup", "2",
           "--duration", "20", "--set", "sim.settle_time_s=10", "--realtime", "off", "--out", str(out)]
    t0 = time.monotonic()
    done, timed_out = run_to_end(cmd, 300.0, grace_s=30.0, cwd=REPO)
    stderr = done.stderr
    if timed_out:
        for pid in (int(x) for x in re.findall(r"(?:started: instance \d+,|physics.*?,) pid (\d+)", stderr)):
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)
        pytest.fail(f"demo did not finish within 300 s: {stderr[-2000:]}")
    assert "Traceback" not in stderr, stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    ph = summary["physics"]
    print(f"\nbundled physics: exit {done.returncode}, {summary['exit_reason']}, settled rmse "
          f"{summary['pos_rmse_settled_m']} m; {json.dumps(ph)}")
    print(f"wall time {time.monotonic() - t0:.0f} s")
    assert done.returncode == 0, stderr[-3000:]
    assert summary["accepted"] and summary["exit_reason"] == "landed" and "FAILSAFE" not in stderr
    # default.yaml's bound, without EKF3's in-flight yaw step (COMPASS_DEC of the home preset)
    assert summary["att_err_max_settled"] <= 0.01
    # EKF3's heading right from the start: 20 s end below the 2.5 m of its in-flight yaw
    # alignment, and with COMPASS_DEC 0 its yaw was still 1.5-2 deg off the truth here
    assert ph["truth_vs_ekf_att_max_deg"] < 0.6 and ph["truth_att_err_max_settled"] <= 0.01
    # the loop's ticks at rate_hz of the vehicle's time, whatever the speed-up achieved
    with (out / "flight.csv").open() as f:
        rows = list(csv.DictReader(f))
    tv = [float(r["t_vehicle"]) for r in rows if r["t_vehicle"] not in ("", "nan")]
    assert len(rows) / (tv[-1] - tv[0]) == pytest.approx(summary["loop"]["rate_hz"], rel=0.03)
    # lockstep: one physics step per servo frame, every frame of the firmware answered
    assert ph["lockstep"] and ph["steps"] == ph["frames"] > 20 * 400 and ph["bad_packets"] == 0
    # the firmware's estimate (GPS, baro, compass synthesised from our truth) against the truth
    assert ph["truth_vs_ekf_rmse_m"] < 0.08 and ph["truth_vs_ekf_max_m"] < 0.25
    assert ph["truth_vs_ekf_samples"] > 1000
    assert ph["truth_pos_rmse_settled_m"] < 0.1 and ph["truth_tilt_max_deg"] < 20.0
    for name in ("flight.csv", "physics/physics.jsonl", "ardupilot-physics.parm", "sitl/arducopter.log"):
        assert (out / name).is_file(), name
    assert not pid_alive(summary["sitl"]["pid"])
