"""`offboard fly` against the bundled ArduPilot flavour over real UDP on 127.0.0.1: the torque
output refused before anything is armed, the take-off from the ground, and what the flight
changed on the vehicle put back (or kept, when the config says so). Bounded time; every
process is stopped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from offboard.cli.flight_run import start_vehicle, stop_vehicle, vehicle_command  # noqa: E402
from offboard.process.children import free_udp_port  # noqa: E402

from conftest import REPO

CONFIG = str(REPO / "config" / "default.yaml")
SHORT = ["--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "controller.rate_hz=100", "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "acceptance.pos_rmse_settled_m_max=0.2", "--set", "acceptance.att_err_max_settled_max=0.05",
         "--set", "mission.takeoff_settle_s=0.5", "--set", "mission.set_guid_options=true",
         "--set", "safety.stale_after_s=1.0"]  # a loaded test machine stalls the vehicle process now and then


@pytest.fixture
def ardupilot(tmp_path, request):
    port = free_udp_port()
    extra = tuple(getattr(request, "param", ()))
    proc, info = start_vehicle(vehicle_command(port, "ardupilot", CONFIG, tmp_path / "vehicle", extra))
    try:
        yield port, tmp_path
    finally:
        stop_vehicle(proc)


def _fly(port, *args, timeout=90.0):
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG, *args]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def _events(tmp):
    path = tmp / "vehicle" / "vehicle.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _param(port, name, timeout=5.0):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, source_component=190)
    try:
        deadline = time.monotonic() + timeout
        conn.wait_heartbeat(timeout=timeout)
        while time.monotonic() < deadline:
            conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None and m.param_id == name:
                return m.param_value
        raise AssertionError(f"no PARAM_VALUE for {name}")
    finally:
        conn.close()


@pytest.mark.network
def test_torque_output_refused_on_ardupilot_before_arming(ardupilot):
    port, tmp = ardupilot
    rc, out, err = _fly(port, *SHORT, "--set", "controller.output=torque", "--duration", "2")
    assert rc == 2, err
    assert err.strip().splitlines()[-1].endswith(
        "ArduCopter does not take SET_ACTUATOR_CONTROL_TARGET (the torque output): "
        "fly it with --output rates or --output attitude")
    assert "Traceback" not in err
    assert not [e for e in _events(tmp) if e.get("type") == "event" and e["kind"] == "arm"]
    assert not [e for e in _events(tmp) if e.get("type") == "event" and e["kind"] == "param"]  # nothing changed


@pytest.mark.network
@pytest.mark.parametrize("restore", [True, False])
def test_guided_options_put_back_after_the_flight_unless_kept(ardupilot, restore):
    port, tmp = ardupilot
    rc, out, err = _fly(port, *SHORT, "--duration", "3", "--json", "--set", f"mission.restore_on_exit={str(restore).lower()}")
    assert rc == 0, err[-2000:]
    fig = json.loads(out)
    phases = [p["phase"] for p in fig["phases"]]
    # ArduCopter: GUIDED first, then arm
    assert phases[:5] == ["WAIT_ESTIMATE", "STREAM_WARMUP", "SWITCH_MODE", "ARM", "TAKEOFF"]
    assert fig["exit_reason"] == "landed"
    assert "set GUID_OPTIONS 0 -> 8" in err
    value = _param(port, "GUID_OPTIONS")
    if restore:
        assert value == 0 and "restored on the vehicle: GUID_OPTIONS 8 -> 0" in err
    else:
        assert value == 8 and "kept on the vehicle (mission.restore_on_exit is false): GUID_OPTIONS = 8" in err
    streams = fig["loop"]["telemetry"]["streams"]
    assert set(streams) == {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"}
    pos = streams["LOCAL_POSITION_NED"]
    assert pos["requested_hz"] == 100.0 and pos["message_id"] == 32
    assert 40.0 < pos["rate_hz"] <= 101.0 and pos["received"] > 3 * 40  # at least the 3 s of FLY at 40 Hz
    # the vehicle's own log: GUIDED before it armed
    kinds = [(e["kind"], e["data"].get("new")) for e in _events(tmp) if e.get("type") == "event"]
    assert kinds.index(("mode", "GUIDED")) < [k for k, _ in kinds].index("arm")


@pytest.mark.network
@pytest.mark.parametrize("ardupilot", [("--firmware", "4.0.7")], indirect=True)
def test_old_arducopter_is_named_as_too_old(ardupilot):
    port, tmp = ardupilot
    rc, out, err = _fly(port, *SHORT, "--duration", "2")
    assert rc == 2, err
    assert "firmware ArduPilot 4.0.7" in err
    assert err.strip().splitlines()[-1].endswith(
        "ArduCopter 4.0.7 is too old: it has no GUID_OPTIONS (added in 4.1), so SET_ATTITUDE_TARGET.thrust is "
        "always a climb rate; update the firmware to 4.1 or newer")
    assert "did not answer" not in err


@pytest.mark.network
@pytest.mark.parametrize("ardupilot", [("--firmware", "4.0.7")], indirect=True)
def test_old_arducopter_broadcast_acks_and_attitude_instead_of_the_quaternion(ardupilot):
    """The position output needs no GUID_OPTIONS, so it flies 4.0.7: its COMMAND_ACKs come to
    0/0 (taken as ours), and ATTITUDE (30) stands in for the refused ATTITUDE_QUATERNION (31)."""
    port, tmp = ardupilot
    rc, out, err = _fly(port, *SHORT, "--set", "controller.output=position", "--duration", "3", "--json")
    assert rc == 0, err[-2000:]
    assert "SET_MESSAGE_INTERVAL ATTITUDE_QUATERNION (31) at 100 Hz refused (MAV_RESULT 4): asking for ATTITUDE (30) instead" in err
    assert "no ACK for SET_MESSAGE_INTERVAL" not in err
    fig = json.loads(out)
    tel = fig["loop"]["telemetry"]
    assert set(tel["streams"]) == {"ATTITUDE", "LOCAL_POSITION_NED"} and tel["streams"]["ATTITUDE"]["received"] > 100
    assert tel["broadcast_acks"] >= 5  # intervals, mode, arming, take-off, disarm
    assert fig["exit_reason"] == "landed"


HOVER_PROBE = '''
import os

from offboard.control.cascade import Cascade


class HoverProbe(Cascade):
    """Ours, noting the hover throttle of the config each build is given."""

    @classmethod
    def from_config(cls, cfg):
        with open(os.environ["HOVER_PROBE_FILE"], "a") as f:
            f.write(f"{cfg.vehicle.hover_throttle!r}\\n")
        return super().from_config(cfg)
'''


@pytest.mark.network
def test_the_controller_flies_the_hover_throttle_the_vehicle_reports(ardupilot):
    """``mission.hover_throttle_param``: the controller is built from the config after
    MOT_THST_HOVER was read (its thrust curve is anchored there), not from the preset's value."""
    port, tmp = ardupilot
    reported = _param(port, "MOT_THST_HOVER")
    (tmp / "hover_probe.py").write_text(HOVER_PROBE)
    probe = tmp / "built.txt"
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG,
           *SHORT, "--set", "mission.hover_throttle_param=true", "--set", "vehicle.hover_throttle=0.2",
           "--controller", "hover_probe.py:HoverProbe", "--duration", "2", "--out", str(tmp / "fly")]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=90,
                       env={**os.environ, "HOVER_PROBE_FILE": str(probe)})
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    assert f"hover throttle MOT_THST_HOVER = {reported:g}" in p.stderr, p.stderr[-3000:]
    built = [float(x) for x in probe.read_text().split()]
    assert built[0] == 0.2  # checked before anything is connected: the preset's
    assert abs(built[-1] - reported) < 1e-6 and abs(reported - 0.2) > 0.05  # flown: the vehicle's
