"""`offboard fly` against ArduPilot's own firmware (../shared/sitl/arducopter), from a ground
start to a landing, with another ground station on the link: one SITL for the module, the
flights one after another. Without the binary these tests skip (one reason line); with
CI=true they fail instead (tests/conftest.py, ``require_sitl_binary``)."""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from conftest import REPO  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.network]

CONFIG = str(REPO / "config" / "ardupilot-sitl.yaml")
COPTER_LAND, COPTER_GUIDED = 9, 4


class GroundStation(threading.Thread):
    """Another ground station between the vehicle and the controller, as MAVProxy sits: it
    forwards both ways and sends REQUEST_DATA_STREAM(all, 4 Hz) every ``period_s`` (MAVProxy
    does so every 15 s), which resets the rates of ArduCopter's stream groups on that link."""

    def __init__(self, vehicle_port: int, period_s: float = 3.0) -> None:
        super().__init__(daemon=True)
        from pymavlink.dialects.v20 import common as mavlink

        class _Sink:
            def write(self, b):
                pass

        self.mav = mavlink.MAVLink(_Sink(), srcSystem=254, srcComponent=190)
        self.sv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sv.bind(("127.0.0.1", vehicle_port))  # where the SITL sends
        self.sc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sc.bind(("127.0.0.1", 0))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.controller_port = s.getsockname()[1]
        self.period_s, self.requests = period_s, 0
        self.stop_at: float | None = None
        self._halt = threading.Event()

    def run(self) -> None:
        veh, nxt = None, time.monotonic() + self.period_s
        while not self._halt.is_set():
            r, _, _ = select.select([self.sv, self.sc], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.sv:
                    veh = addr
                    self.sc.sendto(data, ("127.0.0.1", self.controller_port))
                elif veh is not None:
                    self.sv.sendto(data, veh)
            if veh is not None and time.monotonic() >= nxt and (self.stop_at is None or time.monotonic() < self.stop_at):
                self.sv.sendto(self.mav.request_data_stream_encode(1, 1, 0, 4, 1).pack(self.mav), veh)
                self.requests += 1
                nxt += self.period_s

    def close(self) -> None:
        self._halt.set()
        self.join(5.0)
        self.sv.close()
        self.sc.close()


@pytest.fixture(scope="module")
def gcs(ardupilot_sitl_module):
    g = GroundStation(ardupilot_sitl_module.port)
    g.start()
    try:
        yield g
    finally:
        g.close()


def _client(port: int):
    from pymavlink import mavutil

    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, source_component=190)
    assert c.wait_heartbeat(timeout=10) is not None
    return c


def _param(c, name: str) -> float:
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline:
        c.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None and m.param_id == name:
            return m.param_value
    raise AssertionError(f"no PARAM_VALUE for {name}")


def _set_mode(c, custom_mode: int) -> None:
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline:
        c.mav.command_long_send(1, 1, 176, 0, 1, custom_mode, 0, 0, 0, 0, 0)
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcComponent() == 1 and hb.custom_mode == custom_mode:
            return
    raise AssertionError(f"mode {custom_mode} not reached")


def _fly(port: int, tmp: Path, *args: str, timeout: float = 240.0):
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG,
           "--duration", "20", "--json", "--out", str(tmp), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def test_rates_from_the_ground_out_of_land_with_another_ground_station(gcs, tmp_path):
    c = _client(gcs.controller_port)
    try:
        _set_mode(c, COPTER_LAND)  # ArduCopter does not arm in LAND: the controller must switch first
        before = {n: _param(c, n) for n in ("GUID_OPTIONS", "ATC_ANGLE_BOOST")}
    finally:
        c.close()
    requests0 = gcs.requests
    rc, out, err = _fly(gcs.controller_port, tmp_path / "rates")
    assert rc == 0, err[-3000:]
    fig = json.loads(out)
    assert fig["accepted"] and fig["exit_reason"] == "landed", fig
    phases = [p["phase"] for p in fig["phases"]]
    assert phases.index("SWITCH_MODE") < phases.index("ARM") < phases.index("TAKEOFF")
    # the other ground station slowed LOCAL_POSITION_NED to 4 Hz again and again; each time it
    # was asked for again, and the flight is judged on a position stream that stayed at its rate
    pos = fig["loop"]["telemetry"]["streams"]["LOCAL_POSITION_NED"]
    assert gcs.requests - requests0 >= 8
    assert pos["re_requests"] >= 4 and pos["requested_hz"] == 100.0
    assert pos["max_age_s"] < 0.3  # never older than the stale limit
    assert fig["loop"]["telemetry"]["streams"]["ATTITUDE_QUATERNION"]["re_requests"] <= 2
    assert fig["pos_rmse_settled_m"] < 0.05
    # everything the flight changed is back as it was
    assert "restored on the vehicle: GUID_OPTIONS 8 -> 0, ATC_ANGLE_BOOST 0 -> 1" in err
    c = _client(gcs.controller_port)
    try:
        after = {n: _param(c, n) for n in ("GUID_OPTIONS", "ATC_ANGLE_BOOST")}
    finally:
        c.close()
    assert after == before == {"GUID_OPTIONS": 0.0, "ATC_ANGLE_BOOST": 1.0}


def test_attitude_output_from_the_ground(gcs, tmp_path):
    gcs.stop_at = time.monotonic()  # this one without the other ground station's requests
    rc, out, err = _fly(gcs.controller_port, tmp_path / "attitude", "--set", "controller.output=attitude")
    assert rc == 0, err[-3000:]
    fig = json.loads(out)
    assert fig["accepted"] and fig["exit_reason"] == "landed", fig
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "attitude" / "flight.tlog"))
    masks = set()
    try:
        while (m := log.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
            masks.add(m.type_mask)
    finally:
        log.close()
    assert masks == {0}  # attitude, thrust and all three body rates: what ArduCopter takes
