"""A link-loss fault scenario against PX4's own firmware (offboard.lab.faults_px4): a fresh PX4
SITL (../shared/sitl/px4), the lossy relay, ``offboard fly`` on config/px4-sih.yaml; the link
cut for 5 s in FLY. PX4's own failsafe (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0 and no manual
control: its fallback chain ends in RTL) takes the vehicle home and lands it; the controller
fails safe on stale telemetry, and with the link back it leaves the RTL alone.

Without the binary this skips (one line); with CI=true it fails (tests/conftest.py). About
40 s (PX4's start and pre-arm checks about 5 s, the flight, RTL's landing).
"""

from __future__ import annotations

import pytest

from conftest import require_sitl_binary
from offboard.lab import faults as F
from offboard.lab import faults_px4

pytestmark = [pytest.mark.sitl, pytest.mark.network]


def test_link_cut_against_the_real_px4_ends_in_its_rtl(tmp_path):
    found = require_sitl_binary("px4")
    oc = F.LINK_SCENARIOS["cut_5s"](vehicle=faults_px4.Px4SitlVehicle(str(found.path)), timeout_s=90.0,
                                    workdir=tmp_path / "cut_5s")
    print(f"\n{F.TABLE_HEAD}\n{F.row(oc)}\nwall {oc.wall_s:.1f} s, PX4 ready after {oc.vehicle_end.get('ready_s')} s")
    assert oc.allowed, (oc.end_state, oc.modes)
    assert oc.controller_rc == 1 and oc.exit_reason.startswith("telemetry stale"), oc.exit_reason
    assert oc.exit_reason.endswith(("; vehicle in AUTO.RTL, left to the autopilot", "; vehicle disarmed")), \
        oc.exit_reason
    rtl = oc.first_mode_after_fault("RTL")
    # PX4: the failsafe 1.04 s after the last setpoint, its HEARTBEAT (1 Hz) up to a second later
    assert rtl is not None and rtl <= F.COM_OF_LOSS_T + F.HEARTBEAT_S + 0.5, oc.modes
    assert "LAND" not in [m for t, m in oc.modes if t >= 0.0], oc.modes  # nothing asked over PX4's RTL
    assert (tmp_path / "cut_5s" / "sitl" / "px4.log").is_file()
