"""Against PX4's own firmware (../shared/sitl/px4, SIH physics): the harness (start through
run.sh, a PX4 HEARTBEAT on 14540+N, stopped by its process group with nothing left behind),
``offboard demo --autopilot px4-sitl`` from the ground with the rates output, landed, the
torque output refused before anything is armed, and the protocol conformance of the bundled
PX4 flavour against it (tests/conformance_px4.py).

Without the binary these tests skip (one reason line); with CI=true they fail instead
(tests/conftest.py, ``require_sitl_binary``). About 2.5 minutes in all on two cores.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import time

import pytest

from conftest import REPO, MavClient, require_sitl_binary

pytestmark = [pytest.mark.sitl, pytest.mark.network]

MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128
TORQUE_REFUSAL = re.compile(r"offboard: error: PX4 (\d+)\.(\d+)\.(\d+) does not take SET_ACTUATOR_CONTROL_TARGET "
                            r"\(the torque output; removed in PX4 1\.14\): fly it with --output rates or "
                            r"--output attitude")


def test_px4_harness_starts_real_binary_and_stops_it():
    from offboard.lab.sitl import Px4Sitl, Px4SitlConfig, pid_alive

    found = require_sitl_binary("px4")
    with Px4Sitl(Px4SitlConfig(found.path)) as p:
        assert p.mavlink_port == 14540 + p.instance and p.alive()
        client = MavClient(p.mavlink_port)
        try:
            hb = client.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=15.0)
        finally:
            client.close()
        assert hb.autopilot == MAV_AUTOPILOT_PX4
        assert hb.get_srcSystem() == 1 + p.instance  # PX4 SITL: MAV_SYS_ID = 1 + instance
    deadline = time.monotonic() + 5.0
    while pid_alive(p.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not pid_alive(p.pid)
    assert (p.folder / "px4.log").is_file()
    p.remove_folder()


def test_px4_demo_missing_binary_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--autopilot", "px4-sitl", "--sitl-binary",
                        str(tmp_path / "nowhere" / "px4"), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "PX4 SITL binary not found" in lines[0] and "no such file" in lines[0], p.stderr


def test_px4_demo_from_the_ground_with_rates_lands_accepted(tmp_path):
    from offboard.flight.mission import PHASE_CODE, Phase
    from offboard.lab.sitl import pid_alive

    require_sitl_binary("px4")
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--autopilot", "px4-sitl", "--output", "rates",
                        "--duration", "20", "--json", "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=170)
    assert p.returncode == 0, p.stderr[-3000:]
    fig = json.loads(p.stdout)
    assert fig["autopilot"] == "px4-sitl" and fig["flavour"] == "px4" and fig["output"] == "rates"
    assert fig["accepted"] and fig["exit_reason"] == "landed", fig["exit_reason"]
    phases = [x["phase"] for x in fig["phases"]]
    assert phases[-5:] == ["TAKEOFF", "FLY", "LAND", "DISARM", "DONE"], phases
    assert [m["mode"] for m in fig["mode_changes"]][:2] == ["HOLD", "OFFBOARD"]
    assert fig["sitl"]["readiness"]["params"] == pytest.approx({"EKF2_GYR_NOISE": 0.1, "EKF2_ACC_NOISE": 1.0})
    assert not pid_alive(fig["sitl"]["pid"])
    # from the ground: TAKEOFF began where the vehicle stood (PX4's height estimate drifts a few
    # tenths on the ground) and climbed the preset's takeoff_climb_m (1 m) from there, to within 5 cm
    # (the climb's corner is a minimum-jerk stop; the vehicle reaches it within about 2 cm)
    takeoff = PHASE_CODE[Phase.TAKEOFF]
    with open(out / "flight.csv", newline="") as f:
        z = [float(r["pos_z"]) for r in csv.DictReader(f) if float(r["phase"]) == takeoff]
    assert z and z[0] - min(z) > 0.95, (z[0], min(z))
    console = (out / "sitl" / "px4.log").read_text(errors="replace")
    assert "Takeoff detected" in console and "Landing detected" in console  # PX4's own land detector
    assert list((out / "sitl" / "log").glob("*/*.ulg")), "PX4's ulog not copied"


def test_px4_torque_output_refused_before_arming(px4_sitl, tmp_path):
    p = subprocess.run([sys.executable, "-m", "offboard", "fly", "--url", px4_sitl.url, "--config",
                        "config/px4-sih.yaml", "--set", "controller.output=torque", "--duration", "5"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2, p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    m = TORQUE_REFUSAL.fullmatch(last)
    assert m and tuple(map(int, m.groups()))[:2] >= (1, 14), last
    assert "Traceback" not in p.stderr and "phase ARM" not in p.stderr
    client = MavClient(px4_sitl.port)
    try:
        hb = client.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=5.0)
    finally:
        client.close()
    assert not hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED
    assert "Armed by" not in (px4_sitl.folder / "px4.log").read_text(errors="replace")


# Every difference between the real PX4 SITL (first value) and the bundled PX4 flavour (second)
# in tests/conformance_px4.py's script, with why. The test prints the entries that no longer
# differ so that they can be deleted.
# Fixed in the bundled flavour on the way (no longer listed): OFFBOARD selectable while
# disarmed without setpoints (arming there refused), refusals TEMPORARILY_REJECTED with PX4's
# words (STATUSTEXT in 50-character chunks), MISSION selectable while disarmed, base_mode flags
# per mode, SYS_STATUS's pre-arm bit (the offboard signal of each type_mask), no SIM_FS_LAND_T.
EXPLAINED_PX4: dict[str, str] = {
    "discover.system_status":
        "PX4 reports MAV_STATE_UNINIT (0) until its pre-flight checks first pass (about 4 s after boot: the "
        "heading estimate settles), and the script discovers it within a second of its start; the bundled "
        "vehicle, whose estimate is the truth, is STANDBY (3) from its first HEARTBEAT",
    "intervals.245.rate_class":
        "only on a loaded machine: PX4 keeps EXTENDED_SYS_STATE at the 5 Hz asked for when it has the CPU "
        "(5.0 Hz measured), but on two shared cores it fell to under 4.47 Hz, nearer the nominal 4 Hz",
    "unrequested.types":
        "PX4's onboard link streams about 28 message types unasked (ALTITUDE, BATTERY_STATUS, CURRENT_MODE, "
        "ESTIMATOR_STATUS, GPS_RAW_INT, HOME_POSITION, OPEN_DRONE_ID_*, POSITION_TARGET_LOCAL_NED, SERVO_OUTPUT_RAW, "
        "VFR_HUD, ...); the bundled vehicle streams the ten the controller reads, plus its NAMED_VALUE_INT setpoint "
        "counters, and sends PX4's EVENTs as STATUSTEXT (it has no event metadata to send EVENTs with)",
}


def test_conformance_real_px4_vs_bundled_px4(sim_vehicle):
    import conformance
    import conformance_px4
    from offboard.lab.sitl import Px4Sitl, Px4SitlConfig, SitlError

    found = require_sitl_binary("px4")
    bundled_vehicle = sim_vehicle(autopilot="px4")
    sitl = Px4Sitl(Px4SitlConfig(found.path))
    try:
        p = sitl.start()
    except SitlError as exc:
        pytest.fail(str(exc), pytrace=False)
    try:
        real = conformance_px4.run(p.url)  # one after the other: PX4 alone is heavy on two cores
    finally:
        sitl.stop()
        p.remove_folder()
    bundled = conformance_px4.run(f"udpin://127.0.0.1:{bundled_vehicle.port}")
    assert real["completed"], real["_errors"]
    assert bundled["completed"], bundled["_errors"]
    assert real["discover"]["autopilot"] == bundled["discover"]["autopilot"] == MAV_AUTOPILOT_PX4
    # what the controller relies on (docs/autopilots.md): PX4 says why it refuses to arm, and
    # counts rate and attitude setpoints as its offboard signal
    assert real["offboard_disarmed"]["arm"]["armed"] is False and real["offboard_disarmed"]["arm"]["says_arming_denied"]
    assert real["offboard_signal"]["128"]["signal"] is True and real["command_ack_targets"]["pairs"] == [[255, 190]]

    diffs = conformance.differences(real, bundled)
    print(f"\nconformance: real PX4 {real['_wall_s']} s, bundled {bundled['_wall_s']} s; "
          f"{len(diffs)} differences (real | bundled):")
    for key, (va, vb) in diffs.items():
        print(f"  {key}: {va!r} | {vb!r}" + ("" if key in EXPLAINED_PX4 else "   <- NOT EXPLAINED"))
    for key in sorted(set(EXPLAINED_PX4) - set(diffs)):
        print(f"  no longer different (remove from EXPLAINED_PX4): {key}")
    print("  real PX4's texts:", real["_texts"][-12:])
    unexplained = {k: v for k, v in diffs.items() if k not in EXPLAINED_PX4}
    assert not unexplained, f"differences not in EXPLAINED_PX4 (real, bundled): {unexplained}"


def test_compare_on_px4_flies_each_row_on_its_own_sitl(tmp_path):
    """`compare --autopilot px4-sitl`: ours, PX4's cascade row and PX4's own position control,
    each one demo from the ground on a fresh SITL, in one table with the firmware's figures."""
    from offboard.lab.sitl import pid_alive

    require_sitl_binary("px4")
    out = tmp_path / "cmp"
    p = subprocess.run([sys.executable, "-m", "offboard", "compare", "--autopilot", "px4-sitl", "--controllers",
                        "abc_aftsmc,px4_cascade,autopilot", "--only", "paper", "--duration", "12", "--json",
                        "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout)
    assert res["autopilot"] == "px4-sitl" and [r["controller"] for r in res["rows"]] == [
        "abc_aftsmc", "px4_cascade", "autopilot"]
    for r in res["rows"]:
        summary = json.loads((out / r["controller"] / "summary.json").read_text())
        assert r["accepted"] and r["exit_reason"] == "landed", r
        assert r["pos_rmse_settled_m"] == summary["pos_rmse_settled_m"] < 0.35  # the preset's bound
        assert not pid_alive(summary["sitl"]["pid"])
    assert [r["output"] for r in res["rows"]] == ["rates", "rates", "position"]
    assert json.loads((out / "px4_cascade" / "summary.json").read_text())["controller"] == "px4_cascade"
    table = (out / "compare.md").read_text().splitlines()
    assert len(table) == 5 and "PX4's own position control (`autopilot`)" in table[4]
    # the position row's attitude error would be our idle controller's, not the autopilot's
    assert res["rows"][2]["att_err_max_settled"] is None and "(not its measure)" in table[4]
    assert res["rows"][0]["att_err_max_settled"] == json.loads((out / "abc_aftsmc" / "summary.json").read_text())[
        "att_err_max_settled"]


def test_compare_on_firmware_refuses_what_it_cannot_do(tmp_path):
    for argv, message in ((["--controllers", "nope"], "--controllers: unknown nope"),
                          (["--only", "offset_1m"], "--only offset_1m: on the firmware each row flies the demo's"),
                          (["--monte-carlo", "3"], "--monte-carlo: not with --autopilot"),
                          (["--physics", "bundled"], "--physics bundled: only with --autopilot ardupilot-sitl")):
        p = subprocess.run([sys.executable, "-m", "offboard", "compare", "--autopilot", "px4-sitl", *argv,
                            "--out", str(tmp_path / "x")], capture_output=True, text=True, cwd=REPO, timeout=60)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and message in p.stderr, p.stderr
    p = subprocess.run([sys.executable, "-m", "offboard", "compare", "--physics", "bundled"], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2 and "only with --autopilot" in p.stderr
