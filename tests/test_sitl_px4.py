"""offboard/sitl.py with PX4's own firmware (../shared/sitl/px4): start through run.sh, a
PX4 HEARTBEAT on 14540+N, stopped by its process group with nothing left behind; and the
protocol conformance of the bundled PX4 flavour against it (tests/conformance_px4.py)."""

from __future__ import annotations

import time

import pytest

from conftest import MavClient, require_sitl_binary

pytestmark = [pytest.mark.sitl, pytest.mark.network]

MAV_AUTOPILOT_PX4 = 12


def test_px4_harness_starts_real_binary_and_stops_it():
    from offboard.sitl import Px4Sitl, Px4SitlConfig, pid_alive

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
    from offboard.sitl import Px4Sitl, Px4SitlConfig, SitlError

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
    # what the controller relies on (design/MAVLINK.md): PX4 says why it refuses to arm, and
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
