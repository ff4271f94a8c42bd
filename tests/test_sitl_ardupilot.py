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
# flavour (second) that today's code shows, with why. Entries marked (*) are what the bundled
# flavour's current rework (boot in STABILIZE, arming refused in LAND with a STATUSTEXT,
# partial masks rejected, REQUEST_DATA_STREAM groups) should remove; the test prints the
# entries that no longer differ so that they can be deleted.
EXPLAINED: dict[str, str] = {
    "discover.base_mode":
        "ArduCopter sets STABILIZE_ENABLED | MANUAL_INPUT_ENABLED (| GUIDED_ENABLED while its position "
        "controller runs) besides CUSTOM_MODE_ENABLED (81 in STABILIZE); the bundled face sets CUSTOM_MODE_ENABLED only (1)",
    "discover.base_mode_flags": "the same base_mode, as flag names",
    "discover.custom_mode": "(*) ArduCopter boots in STABILIZE (0); the bundled ArduPilot flavour boots in LOITER (5)",
    "unrequested.types":
        "ArduCopter streams nothing but HEARTBEAT to a new ground station until asked; the bundled vehicle streams "
        "PX4's onboard-link defaults in both flavours, plus its own NAMED_VALUE_INT setpoint counters",
    "arm_in_land.ack": "(*) ArduCopter refuses arming in LAND with MAV_RESULT_FAILED (4); the bundled vehicle with DENIED (2)",
    "arm_in_land.statustext":
        "(*) ArduCopter says why in a STATUSTEXT ('Arm: LAND mode not armable'); the bundled vehicle sends none",
    "arm_in_land.statustext_says_land": "(*) the same STATUSTEXT",
    "modes.2_STABILIZE.ack": "(*) the bundled ArduPilot flavour has GUIDED, GUIDED_NOGPS, LOITER, LAND only: STABILIZE DENIED (2)",
    "modes.2_STABILIZE.custom_mode": "(*) so it stays in LOITER (5)",
    "modes.3_ALT_HOLD.ack": "the bundled ArduPilot flavour has no ALT_HOLD: DENIED (2)",
    "modes.3_ALT_HOLD.custom_mode": "so it stays in LOITER (5)",
    "attitude_target.3.taken":
        "(*) ArduCopter takes body rates all three or none, with or without an attitude (type_mask 3 re-initialises "
        "GUIDED); the bundled vehicle checks that only when the attitude is ignored, so it takes 3",
    "attitude_target.ack_85": "the bundled vehicle does not stream POSITION_TARGET_LOCAL_NED (DENIED, 2)",
    "data_stream.LOCAL_POSITION_NED.rate_class_after":
        "(*) ArduCopter's REQUEST_DATA_STREAM(all, 4 Hz) sets the POSITION group, LOCAL_POSITION_NED in it, to 4 Hz; "
        "the bundled vehicle ignores REQUEST_DATA_STREAM (stays at 20 Hz)",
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
    from offboard.sitl import (ArduPilotSitl, ArduPilotSitlConfig, Port, instances_from_env, lock_path, pid_alive,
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
    """The demo starts the SITL, waits until it can arm, flies (today the flight ends in a
    failsafe at take-off: a controller-side problem being worked on), stops the SITL, and
    writes the usual outputs plus the SITL's folder; the exit code is the flight's."""
    from offboard.sitl import pid_alive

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
    assert proc.returncode in (0, 1), stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    print(f"\ndemo: exit {proc.returncode}, {summary['exit_reason']}; modes "
          + " -> ".join(m["mode"] for m in summary["mode_changes"]))
    assert summary["autopilot"] == "ardupilot-sitl" and summary["flavour"] == "ardupilot"
    assert (proc.returncode == 0) == bool(summary["accepted"] and "failsafe" not in stderr)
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
    # what the real firmware must show for the controller's assumptions to hold (design/MAVLINK.md)
    assert real["attitude_target"]["128"]["taken"] is True
    assert real["arm_in_land"]["armed"] is False
    assert real["command_ack_targets"]["pairs"] == [[255, 190]]

    diffs = conformance.differences(real, bundled)
    print(f"\nconformance: real SITL {real['_wall_s']} s, bundled {bundled['_wall_s']} s; "
          f"{len(diffs)} differences (real | bundled):")
    for key, (va, vb) in diffs.items():
        print(f"  {key}: {va!r} | {vb!r}" + ("" if key in EXPLAINED else "   <- NOT EXPLAINED"))
    stale = sorted(set(EXPLAINED) - set(diffs))
    for key in stale:
        print(f"  no longer different (remove from EXPLAINED): {key}")
    unexplained = {k: v for k, v in diffs.items() if k not in EXPLAINED}
    assert not unexplained, f"differences not in EXPLAINED (real, bundled): {unexplained}"
