"""Against ArduPilot's own firmware (../shared/sitl/arducopter): the harness, the demo's
missing-binary path, and the protocol conformance of the bundled ArduPilot flavour.

Without the binary these tests skip (one reason line); with CI=true they fail instead
(tests/conftest.py, ``require_sitl_binary``).
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import conformance
from conftest import REPO, MavClient

pytestmark = [pytest.mark.sitl, pytest.mark.network]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_QUADROTOR = 2

# Every difference between the real ArduCopter SITL (first value) and the bundled ArduPilot
# flavour (second) that remains, with why. The test fails on a difference that is not here,
# and on an entry here that no longer differs (the list stays exact).
EXPLAINED: dict[str, str] = {
    "unrequested.types":
        "the bundled vehicle also sends its own NAMED_VALUE_INT counters (rejected setpoints by kind), which "
        "its tests read; ArduCopter sends nothing but HEARTBEAT until asked",
    "modes.3_ALT_HOLD.ack": "the bundled ArduPilot flavour has no ALT_HOLD (it needs a pilot's throttle): DENIED (2)",
    "modes.3_ALT_HOLD.custom_mode": "so it stays in the mode it was in",
    "attitude_target.ack_85":
        "the bundled vehicle does not stream POSITION_TARGET_LOCAL_NED (its SET_MESSAGE_INTERVAL is DENIED, 2)",
}


def _lock_free(path) -> bool:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def test_harness_starts_real_binary_and_stops_it(ardupilot_sitl_binary):
    from offboard.lab.sitl import (ArduPilotSitl, ArduPilotSitlConfig, Port, instances_from_env, lock_path, pid_alive,
                                   port_free)

    sitl = ArduPilotSitl(ArduPilotSitlConfig(ardupilot_sitl_binary.path, start_timeout_s=15.0))
    with sitl as p:
        assert p.alive()
        assert p.instance in instances_from_env()
        assert not _lock_free(lock_path("ardupilot", p.instance))  # held while it runs
        client = MavClient(p.mavlink_port)
        try:
            hbs = []
            deadline = time.monotonic() + 10.0
            while len(hbs) < 2 and time.monotonic() < deadline:
                hbs.append(client.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1,
                                       timeout=max(0.1, deadline - time.monotonic())))
        finally:
            client.close()
        assert all(hb.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == MAV_TYPE_QUADROTOR for hb in hbs)
        assert not port_free(Port("tcp", 5762 + 10 * p.instance))  # -I N took effect: SERIAL1 on 5762 + 10 N
        assert p.folder.is_dir() and p.console_log.is_file()
    assert p.exit_code in (0, -15), p.exit_code
    assert not pid_alive(p.pid)
    with pytest.raises(ProcessLookupError):
        os.kill(p.pid, 0)
    assert _lock_free(lock_path("ardupilot", p.instance))
    assert p.folder.is_dir(), "the folder is left for the caller"
    assert "ArduCopter" in p.console_log.read_text(errors="replace")
    p.remove_folder()
    assert not p.folder.exists()


def test_demo_with_a_missing_sitl_binary_exits_2_with_one_line():
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--autopilot", "ardupilot-sitl",
                        "--sitl-binary", "/nonexistent"], cwd=REPO, capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert "/nonexistent" in lines[0] and "not found" in lines[0]
    assert p.stdout == ""


def test_demo_flies_against_the_real_sitl_and_keeps_its_log(ardupilot_sitl_binary, tmp_path):
    """The demo starts the SITL, waits until it can arm, flies from the ground, lands, stops
    the SITL, and writes the usual outputs plus the SITL's folder; accepted, exit 0."""
    from offboard.lab.sitl import pid_alive

    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "offboard", "demo", "--autopilot", "ardupilot-sitl", "--sitl-binary",
           str(ardupilot_sitl_binary.path), "--duration", "10", "--realtime", "off", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the demo lands/holds, then stops the SITL on its way out
        try:
            stdout, stderr = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        pids = [int(x) for x in re.findall(r"started: instance \d+, pid (\d+)", stderr)]
        for pid in pids:
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)
        pytest.fail(f"demo did not finish within 240 s: {stderr[-2000:]}")
    assert "Traceback" not in stderr, stderr[-3000:]
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    print(f"\ndemo: exit {proc.returncode}, {summary['exit_reason']}; modes "
          + " -> ".join(m["mode"] for m in summary["mode_changes"]))
    assert summary["autopilot"] == "ardupilot-sitl" and summary["flavour"] == "ardupilot"
    assert summary["accepted"] and summary["exit_reason"] == "landed" and "FAILSAFE" not in stderr
    ready = summary["sitl"]["readiness"]
    assert ready["ready_s"] is not None and ready["gps_fix_type"] >= 3
    assert not pid_alive(summary["sitl"]["pid"])
    for name in ("flight.csv", "flight.tlog", "summary.json", "sitl/arducopter.log"):
        assert (out / name).is_file(), name
    if any(p["phase"] == "SWITCH_MODE" for p in summary["phases"]):  # it armed: ArduPilot logs from arming on
        assert list((out / "sitl" / "logs").glob("*.BIN")), "no dataflash log copied"
    assert not Path(summary["sitl"]["folder"]).exists(), "the temporary SITL folder is removed after the copy"


def test_conformance_real_sitl_vs_bundled_ardupilot(ardupilot_sitl, sim_vehicle):
    bundled_vehicle = sim_vehicle(autopilot="ardupilot")
    with ThreadPoolExecutor(1) as pool:  # the two runs side by side (about 35 s each)
        bundled_run = pool.submit(conformance.run, f"udpin://127.0.0.1:{bundled_vehicle.port}")
        real = conformance.run(ardupilot_sitl.url)
        bundled = bundled_run.result(timeout=120)
    assert real["completed"], real["_errors"]
    assert bundled["completed"], bundled["_errors"]
    assert real["discover"]["autopilot"] == bundled["discover"]["autopilot"] == MAV_AUTOPILOT_ARDUPILOTMEGA
    # what the real firmware must show for the controller's assumptions to hold (docs/autopilots.md)
    assert real["attitude_target"]["128"]["taken"] is True
    assert real["arm_in_land"]["armed"] is False
    assert real["command_ack_targets"]["pairs"] == [[255, 190]]

    diffs = conformance.differences(real, bundled)
    print(f"\nconformance: real SITL {real['_wall_s']} s, bundled {bundled['_wall_s']} s; "
          f"{len(diffs)} differences (real | bundled):")
    for key, (va, vb) in diffs.items():
        print(f"  {key}: {va!r} | {vb!r}" + ("" if key in EXPLAINED else "   <- NOT EXPLAINED"))
    stale = sorted(set(EXPLAINED) - set(diffs))
    unexplained = {k: v for k, v in diffs.items() if k not in EXPLAINED}
    assert not unexplained, f"differences not in EXPLAINED (real, bundled): {unexplained}"
    assert not stale, f"no longer different, remove from EXPLAINED: {stale}"
