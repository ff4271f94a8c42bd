"""offboard/sitl.py with PX4's own firmware (../shared/sitl/px4): start through run.sh, a
PX4 HEARTBEAT on 14540+N, stopped by its process group with nothing left behind. (Flying
PX4 SITL is not tested here.)"""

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
