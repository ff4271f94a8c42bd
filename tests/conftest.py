"""Shared fixtures: the bundled vehicle as a subprocess on a free loopback port, and a small
pymavlink client with bounded waits (werkzeug-style server fixture: free port, start with
``sys.executable``, wait for readiness with a deadline, always terminate)."""

from __future__ import annotations

import json
import math
import os
import selectors
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import pytest

from offboard.core.trajectory import PaperTrajectory
from offboard.flight.mission import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, Ack, Mission, Observation, Setpoint
from offboard.flight.params import MissionParams
from offboard.mavlink import modes
from offboard.process.children import free_udp_port  # noqa: F401 (tests import it from conftest)

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported anywhere

REPO = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 20.0


@dataclass
class VehicleProc:
    proc: subprocess.Popen
    port: int  # the client listens here (the vehicle sends to it, udpout)
    ready: dict
    log_dir: Path
    stderr_path: Path

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode

    def jsonl(self) -> list[dict]:
        path = self.log_dir / "vehicle.jsonl"
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture
def sim_vehicle(tmp_path) -> Callable[..., VehicleProc]:
    """``start(*args, autopilot='px4', speed=1.0)`` -> a running vehicle; stopped at teardown
    (and the exit status of a SIGTERM is checked to be 0)."""
    started: list[VehicleProc] = []

    def start(*args: str, autopilot: str = "px4", speed: float = 1.0) -> VehicleProc:
        port = free_udp_port()
        log_dir = tmp_path / f"vehicle{len(started)}"
        err = tmp_path / f"vehicle{len(started)}.stderr"
        cmd = [sys.executable, "-m", "sim_bridge", "--url", f"udpout:127.0.0.1:{port}", "--autopilot", autopilot,
               "--speed", str(speed), "--log-dir", str(log_dir), "--set", "sim.initial.rpy_deg=[0,0,0]", *args]
        with open(err, "wb") as ferr:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=ferr, cwd=REPO, text=True)
        vp = VehicleProc(proc, port, {}, log_dir, err)
        started.append(vp)
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + READY_TIMEOUT_S
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    continue
                line = proc.stdout.readline()
                if not line:
                    raise RuntimeError(f"vehicle exited ({proc.wait(5)}): {err.read_text()[-500:]}")
                if line.startswith("READY "):
                    vp.ready = json.loads(line[6:])
                    return vp
            raise RuntimeError("vehicle not READY in time")
        finally:
            sel.close()

    yield start
    codes = [vp.stop() for vp in started]
    assert all(c == 0 for c in codes), f"vehicle exit codes {codes}"
    for vp in started:
        err = vp.stderr_path.read_text()
        assert "Traceback" not in err, err[-2000:]


@dataclass
class MavClient:
    """A pymavlink client on udpin:127.0.0.1:PORT with deadline-bounded waits."""

    port: int
    conn: object = None
    target: tuple[int, int] = (1, 1)
    seen: list = field(default_factory=list)
    on_message: Optional[Callable] = None

    def __post_init__(self) -> None:
        from pymavlink import mavutil
        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=255,
                                               source_component=190)
        self.mav = self.conn.mav
        self.latest: dict[str, object] = {}
        self.texts: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout: float = 0.05):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() != "BAD_DATA":
            self.latest[m.get_type()] = m
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if self.on_message is not None:
                self.on_message(m)
            return m
        return None

    def wait(self, mtype: str, cond: Callable = lambda m: True, timeout: float = 5.0, idle: Optional[Callable] = None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv(0.02)
            if idle is not None:
                idle()
            if m is not None and m.get_type() == mtype and cond(m):
                return m
        raise TimeoutError(f"no {mtype} matching within {timeout} s")

    def wait_text(self, part: str, timeout: float = 5.0, idle: Optional[Callable] = None) -> str:
        """A STATUSTEXT containing ``part``, seen before or within the timeout."""
        deadline = time.monotonic() + timeout
        while True:
            for t in self.texts:
                if part in t:
                    return t
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no STATUSTEXT with {part!r} within {timeout} s (saw {self.texts})")
            self.recv(0.02)
            if idle is not None:
                idle()

    def discover(self, timeout: float = 10.0):
        hb = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout)
        self.target = (hb.get_srcSystem(), hb.get_srcComponent())
        return hb

    def command(self, cmd: int, *params: float, timeout: float = 3.0, idle: Optional[Callable] = None) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target[0], self.target[1], cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd and m.target_system == 255 and m.target_component == 190,
                        timeout, idle)
        return ack.result

    def set_interval(self, name: str, rate_hz: float) -> int:
        mid = getattr(self.mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
        us = -1 if rate_hz < 0 else (0 if rate_hz == 0 else 1e6 / rate_hz)
        return self.command(self.mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, us)


@pytest.fixture
def mav_client():
    clients: list[MavClient] = []

    def make(port: int) -> MavClient:
        c = MavClient(port)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()


def vehicle_state(pos=(0.0, 0.0, -5.0), q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                  t: float = 0.0):
    """A VehicleState from plain tuples (NED position and velocity, FRD rates, q w, x, y, z)."""
    import numpy as np

    from offboard.core.types import VehicleState

    return VehicleState(t, np.array(pos, float), np.array(vel, float), np.array(q, float), np.array(w, float))


class FakeClock:
    """A clock for code that takes one: it reads ``t`` and advances ``tick_s`` at every reading
    (a link's time-outs then follow it, not the wall clock); ``sleep(s)`` advances ``s`` plus
    ``overshoot()`` (a scheduler's sleep that wakes late) and counts the sleeps."""

    def __init__(self, t0: float = 1000.0, tick_s: float = 0.0, overshoot=None) -> None:
        self.t = t0
        self.tick_s = tick_s
        self.overshoot = overshoot or (lambda: 0.0)
        self.sleeps = 0

    def __call__(self) -> float:
        self.t += self.tick_s
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps += 1
        self.t += s + self.overshoot()


def finish(p: subprocess.Popen, timeout: float) -> tuple[int, str, str]:
    """(returncode, stdout, stderr) of a started process, killed if it outlives ``timeout``."""
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, out, err


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


# --- Zenoh over loopback (tests/edges/test_bus.py, tests/edges/test_ros2.py) ------------------------------

def free_tcp_endpoint() -> str:
    """A Zenoh endpoint on a free loopback TCP port."""
    from offboard.process.children import free_tcp_port

    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def router():
    """A Zenoh router session listening on a free loopback port (its endpoint), always closed."""
    from offboard.bus.zenoh_bus import open_router

    ep = free_tcp_endpoint()
    r = open_router([ep])
    try:
        yield ep
    finally:
        r.close()


# --- real autopilot firmware (tests marked sitl) ------------------------------------------------

SITL_READY_TIMEOUT_S = 90.0  # a fresh ArduCopter SITL is ready after about 42 s


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require_sitl_binary(autopilot: str = "ardupilot"):
    """The SITL binary (offboard.lab.sitl.find_binary); missing: a failure in CI (CI=true), where
    ../shared/sitl is part of the checkout, a skip with one reason line elsewhere."""
    from offboard.lab.sitl import SitlNotFound, find_binary

    try:
        return find_binary(autopilot)
    except SitlNotFound as exc:
        if in_ci():
            pytest.fail(f"{exc} (CI=true: the sitl tests must run)", pytrace=False)
        pytest.skip(str(exc))


@pytest.fixture
def ardupilot_sitl_binary():
    return require_sitl_binary("ardupilot")


@dataclass
class SitlVehicle:
    """A started SITL (ArduCopter, PX4) that can arm; listen on ``url`` (it sends there)."""

    url: str
    port: int
    instance: int
    folder: Path
    pid: int
    readiness: object  # offboard.lab.sitl_ready.Readiness or Px4Readiness
    process: object  # offboard.lab.sitl.SitlProcess


def _ready(sitl, wait, keep_dir: Path):
    """``sitl`` (offboard.lab.sitl.ArduPilotSitl or Px4Sitl) started in a fresh folder with a
    free instance, ``wait(url)`` (offboard.lab.sitl_ready) until ready to arm, always stopped;
    its folder (console log, logs/) is kept under ``keep_dir``."""
    from offboard.lab.sitl import SitlError
    from offboard.lab.sitl_ready import NotReady

    try:
        proc = sitl.start()  # stopped again by start() itself when it fails
    except SitlError as exc:
        pytest.fail(str(exc), pytrace=False)
    try:
        try:
            ready = wait(proc.url)
        except NotReady as exc:
            pytest.fail(str(exc), pytrace=False)
        yield SitlVehicle(proc.url, proc.mavlink_port, proc.instance, proc.folder, proc.pid, ready, proc)
    finally:
        sitl.stop()
        try:
            proc.copy_to(keep_dir)
        finally:
            proc.remove_folder()


def _ardupilot_sitl(binary, keep_dir: Path):
    """ArduCopter SITL (offboard.lab.sitl.ArduPilotSitl), ready to arm in GUIDED (``_ready``)."""
    from offboard.lab.sitl import ArduPilotSitl, ArduPilotSitlConfig
    from offboard.lab.sitl_ready import wait_ardupilot_ready

    sitl = ArduPilotSitl(ArduPilotSitlConfig(binary.path))
    yield from _ready(sitl, lambda url: wait_ardupilot_ready(url, SITL_READY_TIMEOUT_S), keep_dir)


@pytest.fixture
def ardupilot_sitl(ardupilot_sitl_binary, tmp_path):
    """A ready ArduCopter SITL for one test (see ``_ardupilot_sitl``)."""
    yield from _ardupilot_sitl(ardupilot_sitl_binary, tmp_path / "sitl")


@pytest.fixture(scope="module")
def ardupilot_sitl_module(tmp_path_factory):
    """One ready ArduCopter SITL shared by the tests of a module, flown one after another
    (start-up and EKF convergence take about 42 s)."""
    binary = require_sitl_binary("ardupilot")
    yield from _ardupilot_sitl(binary, tmp_path_factory.mktemp("sitl"))


@pytest.fixture
def px4_sitl_binary():
    return require_sitl_binary("px4")


PX4_READY_TIMEOUT_S = 40.0  # a fresh PX4 SIH can arm about 6 s after start


@pytest.fixture
def px4_sitl(px4_sitl_binary, tmp_path):
    """PX4 SITL (offboard.lab.sitl.Px4Sitl, SIH) started in a fresh folder with a free instance,
    given the rig's estimator tuning (offboard.lab.sitl_ready.PX4_RIG_PARAMS) and waited for until it
    can arm (offboard.lab.sitl_ready.wait_px4_ready), always stopped; its folder (px4.log, log/
    with the ulog) is kept under the test's tmp_path/sitl."""
    from offboard.lab.sitl import Px4Sitl, Px4SitlConfig
    from offboard.lab.sitl_ready import PX4_RIG_PARAMS, wait_px4_ready

    sitl = Px4Sitl(Px4SitlConfig(px4_sitl_binary.path))
    yield from _ready(sitl, lambda url: wait_px4_ready(url, PX4_READY_TIMEOUT_S, params=PX4_RIG_PARAMS),
                      tmp_path / "sitl")


# --- the mission's scripted vehicle (tests/flight/test_loop.py, tests/edges/test_bus.py) -----------



class ScriptedVehicle:
    """A scripted vehicle for the mission state machine (no sockets): answers commands like PX4
    would, flies perfectly (tests/flight/test_loop.py, tests/edges/test_bus.py)."""

    def __init__(self, flavour="px4", armed=False, airborne=False, reject_offboard=0, ignore_modes=(),
                 ignore_arm=False):
        self.flavour = flavour
        self.armed = armed
        self.mode = modes.hold_mode(flavour)
        self.z = -3.0 if airborne else 0.0
        self.landed = 2 if airborne else 1
        self.t = 0.0
        self.acks: dict[int, Ack] = {}
        self.reject_offboard = reject_offboard
        self.ignore_modes = ignore_modes
        self.ignore_arm = ignore_arm
        self.commands: list[tuple[float, int, tuple]] = []
        self.setpoints: list[tuple[float, str]] = []

    def obs(self, now, **kw) -> Observation:
        st = vehicle_state((0.0, 0.0, self.z), t=self.t)
        base = dict(now_s=now, state=st, fresh=True, armed=self.armed, mode=self.mode, landed_state=self.landed,
                    acks=dict(self.acks))
        base.update(kw)
        return Observation(**base)

    def apply(self, now, act):
        self.setpoints.append((now, act.setpoint.value))
        if act.reference is not None and act.setpoint == Setpoint.TRACK and self.armed:
            self.z = float(act.reference.pos_ned_m[2])  # a perfect follower
            self.landed = 2 if self.z < -0.05 else self.landed
        if self.mode == "LAND" and self.armed:
            self.z = min(self.z + 0.02, 0.0)
            if self.z >= 0.0:
                self.landed = 1
        if act.command is None:
            return
        cmd, params = act.command
        self.commands.append((now, cmd, params))
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            if not self.ignore_arm:
                self.armed = params[0] == 1.0
                self.acks[cmd] = Ack(now, 0)
        elif cmd == MAV_CMD_DO_SET_MODE:
            name = modes.mode_from_do_set_mode(self.flavour, *params[:3])
            if name in self.ignore_modes:
                return
            if name == modes.offboard_mode(self.flavour) and self.reject_offboard > 0:
                self.reject_offboard -= 1
                self.acks[cmd] = Ack(now, 1)  # TEMPORARILY_REJECTED
                return
            self.mode = name
            self.acks[cmd] = Ack(now, 0)


def run_mission(veh, p=None, duration=3.0, dt=0.01, steps=20000, inject=None, failsafe="land"):
    """The mission flown against ``veh`` for ``duration`` s of trajectory: (mission, its acts)."""
    m = Mission(MissionParams() if p is None else p, veh.flavour, PaperTrajectory(), duration, failsafe)
    acts = []
    for i in range(steps):
        now = i * dt
        veh.t = now * 1.0
        kw = inject(now, m) if inject else {}
        act = m.step(veh.obs(now, **(kw or {})))
        acts.append(act)
        if act.finished:
            break
        veh.apply(now, act)
    return m, acts
