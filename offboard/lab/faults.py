"""Fault scenarios over real UDP: the bundled vehicle and ``offboard fly`` as subprocesses,
a lossy relay (``offboard.lab.relay``) between them, one fault each; what the vehicle ends in
and how fast. ``offboard faults [--table] [--only NAME ...]`` runs them and prints the
Markdown table of docs/security.md, "Faults tried"; ``tests/lab/test_faults_net.py`` asserts
on the same :class:`Outcome`.

The vehicle's end state comes from its own ``vehicle.jsonl`` (the last truth record: armed,
mode, on the ground); mode changes as the controller would see them come from a tap on the
relay that decodes the vehicle's HEARTBEATs with their wall-clock arrival time, before any
impairment (so they are seen even while the link is cut).

Allowed end states: a safe end mode of :func:`offboard.mavlink.modes.safe_end_modes` (the bundled
PX4: HOLD, LAND, RTL: the vehicle's own failsafe after an offboard loss is PX4's, AUTO.RTL),
or landed and disarmed (never armed counts as disarmed).

Vehicle and controller run in sessions of their own (``offboard.process.children``): a Ctrl-C reaches
this process only, which passes it on to the controller (it lands the vehicle through the
relay, still running), waits until the vehicle is down, then stops everything.

The link-loss scenarios (:data:`LINK_SCENARIOS`) also run against PX4's own firmware:
``offboard faults --px4-sitl`` (:mod:`offboard.lab.faults_px4`); the vehicle then is a fresh PX4
SITL per scenario and its end state comes from its HEARTBEATs and EXTENDED_SYS_STATE.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from offboard.mavlink import modes
from offboard.process.children import popen_own_group, wait_vehicle_down

REPO = Path(__file__).resolve().parents[2]
CONFIG = str(REPO / "config" / "default.yaml")
# a short flight: 1 m hover above the start point, judged after 1 s
SHORT = ("--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "controller.rate_hz=100", "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "mission.takeoff_time_min_s=2", "--set", "mission.takeoff_settle_s=0.5")
COM_OF_LOSS_T = 1.0
HEARTBEAT_S = 1.0
ALLOWED_END = (*modes.safe_end_modes("px4"), "disarmed")
MISSION_PHASES = ("WAIT_ESTIMATE", "STREAM_WARMUP", "ARM", "SWITCH_MODE", "TAKEOFF", "FLY", "LAND", "DISARM")


@dataclass
class Outcome:
    name: str
    fault: str
    controller_rc: Optional[int] = None
    exit_reason: str = ""
    fig: dict = field(default_factory=dict)
    end_armed: Optional[bool] = None
    end_mode: str = ""
    end_on_ground: Optional[bool] = None
    t_fault: Optional[float] = None  # wall clock
    modes: list = field(default_factory=list)  # [(wall s after the fault, mode)] from the heartbeats
    vehicle_modes: list = field(default_factory=list)  # [(vehicle t, mode, reason)] from its log
    relay: dict = field(default_factory=dict)
    phases_at_fault: str = ""
    vehicle_end: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def end_state(self) -> str:
        if self.end_armed is False:
            return "disarmed"
        return modes.long_name("px4", self.end_mode) if self.end_mode == "RTL" else self.end_mode

    @property
    def allowed(self) -> bool:
        return self.end_armed is False or self.end_mode in ALLOWED_END

    def first_mode_after_fault(self, mode: str) -> Optional[float]:
        return next((t for t, m in self.modes if t >= 0.0 and m == mode), None)


def _free_port() -> int:
    from offboard.process.children import free_udp_port
    return free_udp_port()


def _jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


class _Procs:
    """Every subprocess started, always stopped (SIGCONT first, in case one was stopped)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def add(self, p: subprocess.Popen) -> subprocess.Popen:
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=5)
            for f in (p.stdout, p.stderr):
                if f is not None:
                    try:
                        f.close()
                    except OSError:
                        pass


def _start_vehicle(procs: _Procs, url_port: int, log_dir: Path, extra: tuple = ()) -> tuple[subprocess.Popen, dict]:
    from offboard.process.children import DEMO_VEHICLE_SETS
    cmd = [sys.executable, "-m", "sim_bridge", "--autopilot", "px4", "--url", f"udpout:127.0.0.1:{url_port}",
           "--config", CONFIG, "--log-dir", str(log_dir)]
    for s in DEMO_VEHICLE_SETS:
        cmd += ["--set", s]
    cmd += list(extra)
    p = procs.add(popen_own_group(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO))
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        if p.poll() is not None:
            raise RuntimeError(f"vehicle exited: {p.stderr.read()[-500:]}")
        r, _, _ = select.select([p.stdout], [], [], 0.1)
        if r:
            line = p.stdout.readline()
            if line.startswith("READY "):
                return p, json.loads(line[6:])
    raise RuntimeError("vehicle not READY")


def _start_controller(procs: _Procs, port: int, out: Path, sets: tuple = (), duration: float = 3.0,
                      config: str = CONFIG) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", config,
           *SHORT, *sets, "--duration", str(duration), "--json", "--out", str(out)]
    return procs.add(popen_own_group(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO))


class _StderrWatch:
    """The controller's stderr, line by line, read from the raw descriptor (a buffered
    readline after select() would leave lines in the buffer that select() never reports)."""

    def __init__(self, p: subprocess.Popen) -> None:
        self.p = p
        self.fd = p.stderr.fileno()
        self.lines: list[str] = []
        self._partial = b""

    def _read(self, timeout_s: float) -> bool:
        r, _, _ = select.select([self.fd], [], [], timeout_s)
        if not r:
            return True
        chunk = os.read(self.fd, 65536)
        if not chunk:
            return False
        data = self._partial + chunk
        *full, self._partial = data.split(b"\n")
        self.lines += [x.decode(errors="replace") + "\n" for x in full]
        return True

    def wait_for(self, part: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            if any(part in x for x in self.lines[seen:]):
                return True
            seen = len(self.lines)
            if time.monotonic() >= deadline:
                return False
            if not self._read(min(0.05, max(deadline - time.monotonic(), 0.0))) and self.p.poll() is not None:
                return any(part in x for x in self.lines)

    def finish(self, timeout_s: float) -> tuple[Optional[int], str]:
        deadline = time.monotonic() + timeout_s
        while self.p.poll() is None and time.monotonic() < deadline:
            self._read(0.05)  # keep the pipe drained while it lands
        if self.p.poll() is None:
            self.p.kill()
        out, err = self.p.communicate(timeout=5)
        rest = self._partial + (err.encode() if isinstance(err, str) else (err or b""))
        self.lines += [x + "\n" for x in rest.decode(errors="replace").splitlines()]
        return self.p.returncode, out


class _HeartbeatTap:
    """Decodes the vehicle's HEARTBEATs (and EXTENDED_SYS_STATE) off the relay's up direction,
    before impairments: mode changes with their wall-clock arrival, the latest armed state,
    mode and landed state."""

    def __init__(self) -> None:
        from offboard.mavlink import link as L
        self.codec = L.Codec(254, 191)
        self.seen: list[tuple[float, str]] = []
        self.armed: Optional[bool] = None
        self.mode = ""
        self.landed_state: Optional[int] = None

    def __call__(self, direction: str, data: bytes) -> None:
        if direction != "up":
            return
        for m in self.codec.parse(data):
            if m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                mode = modes.mode_name("px4", int(m.custom_mode))
                self.armed, self.mode = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED), mode
                if not self.seen or self.seen[-1][1] != mode:
                    self.seen.append((time.monotonic(), mode))
            elif m.get_type() == "EXTENDED_SYS_STATE":
                self.landed_state = int(m.landed_state)


class BundledVehicle:
    """The bundled PX4 flavour as a subprocess sending to the relay; its end state from its
    own ``vehicle.jsonl``."""

    config = CONFIG
    controller_sets: tuple = ()
    label = "bundled PX4"

    def __init__(self, extra: tuple = ()) -> None:
        self.extra = tuple(extra)

    def prepare(self, work: Path, procs: "_Procs") -> int:
        """Before the relay exists: the port the relay should listen on (0: any)."""
        return 0

    def start(self, relay_port: int, work: Path, procs: "_Procs") -> None:
        _start_vehicle(procs, relay_port, work / "vehicle", self.extra)

    def stop(self) -> None:
        pass

    def truth_log(self, work: Path) -> Optional[Path]:
        """Its ``vehicle.jsonl`` (what :func:`offboard.process.children.wait_vehicle_down` reads)."""
        return work / "vehicle" / "vehicle.jsonl"

    def end(self, oc: "Outcome", work: Path, tap: _HeartbeatTap) -> None:
        rows = _jsonl(work / "vehicle" / "vehicle.jsonl")
        truth = [r for r in rows if r["type"] == "truth"]
        if truth:
            oc.end_armed, oc.end_mode, oc.end_on_ground = truth[-1]["armed"], truth[-1]["mode"], truth[-1]["on_ground"]
        oc.vehicle_modes = [(r["t"], r["data"]["new"], r["data"].get("reason", "")) for r in rows
                            if r["type"] == "event" and r["kind"] == "mode"]
        oc.vehicle_end = next((r for r in rows if r["type"] == "end"), {})
        oc.extra["vehicle_fault_t"] = [r["t"] for r in rows if r["type"] == "event" and r["kind"] in ("fault", "reboot")]


def run(name: str, fault: str, *, inject: Callable[["_Ctx"], None], sets: tuple = (), duration: float = 3.0,
        vehicle_extra: tuple = (), settle_after_s: float = 1.5, imp=None, mutate=None, workdir: Optional[Path] = None,
        timeout_s: float = 45.0, vehicle=None) -> Outcome:
    """One scenario. ``inject(ctx)`` runs in this thread while the controller flies.
    ``vehicle``: a :class:`BundledVehicle` (the default, with ``vehicle_extra``) or an
    ``offboard.lab.faults_px4.Px4SitlVehicle``."""
    from offboard.lab.relay import Impairment, Relay

    t_start = time.monotonic()
    backend = vehicle if vehicle is not None else BundledVehicle(vehicle_extra)
    work = Path(workdir or tempfile.mkdtemp(prefix=f"fault-{name}-"))
    work.mkdir(parents=True, exist_ok=True)
    procs = _Procs()
    ctrl_port = _free_port()
    tap = _HeartbeatTap()
    oc = Outcome(name, fault)
    oc.extra["work"] = str(work)
    oc.extra["vehicle"] = backend.label
    relay = None
    cproc = None
    try:
        listen = backend.prepare(work, procs)
        relay = Relay(("127.0.0.1", listen), ("127.0.0.1", ctrl_port), imp or Impairment(), seed=1, mutate=mutate)
        relay.taps.append(tap)
        relay.start()
        backend.start(relay.listen_addr[1], work, procs)
        cproc = _start_controller(procs, ctrl_port, work / "fly", backend.controller_sets + tuple(sets), duration,
                                  backend.config)
        ctx = _Ctx(relay, _StderrWatch(cproc), cproc, None, procs, work, ctrl_port, oc)
        inject(ctx)
        rc, out = ctx.watch.finish(timeout_s)
        oc.controller_rc = rc
        try:
            oc.fig = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        except ValueError:
            oc.fig = {}
        oc.exit_reason = oc.fig.get("exit_reason", "".join(ctx.watch.lines[-1:]).strip())
        time.sleep(settle_after_s)  # what the vehicle does once the controller is gone
    except KeyboardInterrupt:
        _land_on_interrupt(cproc, getattr(backend, "truth_log", lambda w: None)(work))
        raise
    finally:
        if relay is not None:
            relay.stop()
        procs.stop_all()
        backend.end(oc, work, tap)
        backend.stop()
    t0 = oc.t_fault if oc.t_fault is not None else t_start
    oc.modes = [(round(t - t0, 3), m) for t, m in tap.seen]
    oc.relay = relay.counters() if relay is not None else {}
    oc.wall_s = time.monotonic() - t_start
    return oc


LAND_ON_INTERRUPT_S = 40.0  # how long the controller gets to land after a Ctrl-C


def _land_on_interrupt(cproc: Optional[subprocess.Popen], truth_log: Optional[Path]) -> None:
    """Ctrl-C during a scenario (it reaches this process only: the vehicle, the controller and
    the relay go on): SIGINT to the controller, which lands the vehicle through the relay
    (still running), then wait until the vehicle is down; a second Ctrl-C: stop at once."""
    if cproc is None:
        return
    print("faults: interrupted: the controller lands the vehicle (Ctrl-C again: stop now)", file=sys.stderr, flush=True)
    try:
        if cproc.poll() is None:
            cproc.send_signal(signal.SIGINT)
            cproc.communicate(timeout=LAND_ON_INTERRUPT_S)  # keeps its pipes drained
        if truth_log is not None:
            end = wait_vehicle_down(truth_log, "px4")
            print(f"faults: vehicle: {end['end']}", file=sys.stderr, flush=True)
    except (KeyboardInterrupt, subprocess.TimeoutExpired):
        pass  # what is left is stopped by the caller


@dataclass
class _Ctx:
    relay: object
    watch: _StderrWatch
    cproc: subprocess.Popen
    vproc: Optional[subprocess.Popen]
    procs: _Procs
    work: Path
    ctrl_port: int
    oc: Outcome

    def at_phase(self, phase: str, delay_s: float = 0.0, timeout_s: float = 30.0) -> bool:
        ok = self.watch.wait_for(f"phase {phase}", timeout_s)
        if ok and delay_s:
            time.sleep(delay_s)
        return ok

    def mark(self) -> None:
        self.oc.t_fault = time.monotonic()


# --- the scenarios ---------------------------------------------------------------------------

def cut(seconds: float, stale_after_s: Optional[float] = None, **kw) -> Outcome:
    def inject(ctx: _Ctx) -> None:
        ctx.at_phase("FLY", 0.5)
        ctx.mark()
        ctx.relay.cut(seconds)
    sets = ("--set", f"safety.stale_after_s={stale_after_s}") if stale_after_s else ()
    return run(f"cut_{seconds:g}s", f"link cut for {seconds:g} s in FLY" +
               (f" (safety.stale_after_s={stale_after_s:g})" if stale_after_s else ""),
               inject=inject, sets=sets, duration=3.0, settle_after_s=max(1.5, seconds - 2.0), **kw)


def setpoint_cut(seconds: float = 5.0, **kw) -> Outcome:
    """Only the controller's direction cut (setpoints and commands lost, telemetry flows):
    the vehicle's own offboard-loss failsafe runs while the controller watches."""
    def inject(ctx: _Ctx) -> None:
        ctx.at_phase("FLY", 0.5)
        ctx.mark()
        ctx.relay.down.cut(ctx.relay.clock(), seconds)
    return run(f"setpoints_cut_{seconds:g}s", f"controller -> vehicle cut for {seconds:g} s in FLY (telemetry flows)",
               inject=inject, duration=6.0, settle_after_s=max(1.5, seconds - 2.0), **kw)


def lossy(drop: float = 0.3, dup: float = 0.1, reorder: float = 0.1, **kw) -> Outcome:
    from offboard.lab.relay import Impairment

    def inject(ctx: _Ctx) -> None:
        ctx.mark()
    return run("loss_30", f"{drop:.0%} loss, {dup:.0%} duplicates, {reorder:.0%} reordering, both ways, whole flight",
               inject=inject, imp=Impairment(drop=drop, dup=dup, reorder=reorder), duration=4.0, **kw)


def corrupt_telemetry(rate: float = 0.08, **kw) -> Outcome:
    """A mutating relay: some ATTITUDE_QUATERNION / LOCAL_POSITION_NED frames get a NaN, a
    non-unit quaternion (|q| = 1.1) or a timestamp 0.3 s in the past (re-encoded, so the
    CRC is valid: what a buggy or hostile sender would produce)."""
    from offboard.mavlink import link as L

    enc = L.Codec(1, 1)
    rng = np.random.default_rng(5)
    state = {"on": False, "k": 0, "n": {"nan": 0, "qnorm": 0, "backwards": 0}}
    parser = L.Codec(254, 192)

    def mutate(data: bytes, direction: str) -> Optional[bytes]:
        if direction != "up" or not state["on"]:
            return data
        msgs = parser.parse(data)
        if len(msgs) != 1 or msgs[0].get_type() not in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"):
            return data
        m = msgs[0]
        u = float(rng.random())
        if u >= rate:
            return data
        kinds = ("nan", "qnorm", "backwards") if m.get_type() == "ATTITUDE_QUATERNION" else ("nan", "backwards")
        state["k"] += 1
        kind = kinds[state["k"] % len(kinds)]  # in turn, so that every kind occurs
        mav = enc.mavlink
        ms = int(m.time_boot_ms)
        if m.get_type() == "ATTITUDE_QUATERNION":
            q = [m.q1, m.q2, m.q3, m.q4]
            w = [m.rollspeed, m.pitchspeed, m.yawspeed]
            if kind == "nan":
                w[0] = float("nan")
            elif kind == "qnorm":
                q = [1.1 * c for c in q]
            else:
                ms = max(ms - 300, 0)
            new = mav.attitude_quaternion_encode(ms, *q, *w, [0.0] * 4)
        else:
            p = [m.x, m.y, m.z, m.vx, m.vy, m.vz]
            if kind == "nan":
                p[2] = float("nan")
            else:
                ms = max(ms - 300, 0)
            new = mav.local_position_ned_encode(ms, *p)
        state["n"][kind] += 1
        return enc.pack(new)

    def inject(ctx: _Ctx) -> None:
        ctx.at_phase("TAKEOFF")
        ctx.mark()
        state["on"] = True
        ctx.at_phase("LAND", timeout_s=30.0)  # only while the controller listens: every one counts
        state["on"] = False

    oc = run("telemetry_corrupt", f"{rate:.0%} of state frames corrupted from TAKEOFF to LAND (NaN, norm(q) = 1.1, "
             f"timestamp 0.3 s back)", inject=inject, mutate=mutate, duration=3.0, **kw)
    oc.extra["injected"] = dict(state["n"])
    return oc


def second_vehicle(**kw) -> Outcome:
    def inject(ctx: _Ctx) -> None:
        ctx.at_phase("FLY", 0.3)
        ctx.mark()
        p, _ = _start_vehicle(ctx.procs, ctx.ctrl_port, ctx.work / "vehicle2", ("--sysid", "1"))
        ctx.oc.extra["second_pid"] = p.pid

    oc = run("second_vehicle", "a second vehicle with the same sysid/compid starts sending to the controller in FLY",
             inject=inject, duration=6.0, **kw)
    rows2 = _jsonl(Path(oc.extra.get("work", "")) / "vehicle2" / "vehicle.jsonl") if oc.extra.get("work") else []
    oc.extra["second_armed"] = any(r.get("armed") for r in rows2 if r.get("type") == "truth")
    return oc


def reboot(at_s: float = 10.0, **kw) -> Outcome:
    def inject(ctx: _Ctx) -> None:
        # (not waiting for FLY first: on a loaded machine the controller may still be in TAKEOFF at
        # vehicle t = 7 s, and the FAILSAFE line would then be read only after FLY's wait timed out)
        ctx.watch.wait_for("phase FAILSAFE", 40.0)
        ctx.mark()  # t = 0: the controller fails safe; the reboot's HOLD heartbeat came just before

    oc = run("reboot", f"vehicle reboots in FLY (boot clock back to 0, mode HOLD) at vehicle t = {at_s:g} s",
             inject=inject, vehicle_extra=("--fault", f"reboot@{at_s:g}"), duration=9.0, **kw)
    i_off = next((i for i, (_, m) in enumerate(oc.modes) if m == "OFFBOARD"), None)
    hold = next((t for t, m in oc.modes[i_off + 1:] if m == "HOLD"), None) if i_off is not None else None
    oc.extra["detect_s"] = None if hold is None else -hold
    return oc


def motor(at_s: float = 7.0, scale: float = 0.55, **kw) -> Outcome:
    def inject(ctx: _Ctx) -> None:
        ctx.at_phase("FLY")
        ctx.mark()
    oc = run("motor", f"rotor 0 limited to {scale:.0%} of its max speed in FLY (vehicle t = {at_s:g} s)",
             inject=inject, vehicle_extra=("--fault", f"motor=0:{scale:g}@{at_s:g}"), duration=8.0,
             settle_after_s=3.0, timeout_s=60.0, **kw)
    tf = oc.extra["vehicle_fault_t"]
    land = [t for t, m, _ in oc.vehicle_modes if m == "LAND" and tf and t > tf[0]]
    oc.extra["land_after_fault_s"] = (land[0] - tf[0]) if land else None
    return oc


def sigint_at(phase: str, **kw) -> Outcome:
    def inject(ctx: _Ctx) -> None:
        # WAIT_ESTIMATE is the first phase: interrupt as soon as the loop runs
        ctx.at_phase(phase, 0.0 if phase in ("ARM", "SWITCH_MODE") else 0.2)
        ctx.mark()
        ctx.cproc.send_signal(signal.SIGINT)
    oc = run(f"sigint_{phase}", f"Ctrl-C (SIGINT) to the controller in {phase}", inject=inject, duration=2.0, **kw)
    ph = [p["phase"] for p in oc.fig.get("phases", [])]
    oc.phases_at_fault = ph[-2] if len(ph) >= 2 and ph[-1] == "FAILSAFE" else (ph[-1] if ph else "")
    return oc


# the link-loss scenarios: those that also run against the real PX4 (offboard.lab.faults_px4)
LINK_SCENARIOS: dict[str, Callable[..., Outcome]] = {
    "cut_0.5s": lambda **kw: cut(0.5, stale_after_s=0.8, **kw),
    "cut_0.5s_default": lambda **kw: cut(0.5, **kw),
    "cut_5s": lambda **kw: cut(5.0, **kw),
    "setpoints_cut_5s": lambda **kw: setpoint_cut(5.0, **kw),
    "loss_30": lambda **kw: lossy(**kw),
}
SCENARIOS: dict[str, Callable[[], Outcome]] = {
    **{k: (lambda f=f: f()) for k, f in LINK_SCENARIOS.items()},
    "telemetry_corrupt": corrupt_telemetry,
    "second_vehicle": second_vehicle,
    "reboot": reboot,
    "motor": motor,
    **{f"sigint_{p}": (lambda p=p: sigint_at(p)) for p in MISSION_PHASES},
}


def row(oc: Outcome) -> str:
    fig = oc.fig
    rmse = fig.get("pos_rmse_settled_m")
    what = oc.exit_reason or "-"
    notes = []
    after = [(t, m) for t, m in oc.modes if t >= 0.0]
    if oc.t_fault is not None and after:
        notes.append("modes after the fault: " + ", ".join(f"{m} +{t:.2f} s" for t, m in after[:3]))
    if oc.extra.get("detect_s") is not None:
        notes.append(f"reboot detected {oc.extra['detect_s']:.2f} s after the vehicle's HOLD heartbeat")
    if oc.extra.get("land_after_fault_s") is not None:
        notes.append(f"LAND {oc.extra['land_after_fault_s']:.2f} s (vehicle time) after the rotor weakened")
    if oc.extra.get("injected"):
        notes.append("injected " + ", ".join(f"{k} {v}" for k, v in oc.extra["injected"].items()))
    if rmse is not None:
        notes.append(f"settled RMSE {rmse * 1000:.1f} mm")
    tel = fig.get("loop", {}).get("telemetry", {})
    rej = {k: tel.get(k, 0) for k in ("non_finite", "bad_quaternion", "out_of_order", "reboots") if tel.get(k)}
    if rej:
        notes.append("rejected " + ", ".join(f"{k} {v}" for k, v in rej.items()))
    if oc.phases_at_fault:
        notes.append(f"interrupted in {oc.phases_at_fault}")
    if oc.relay and (oc.relay["up"]["dropped"] or oc.relay["up"]["cut"]):
        u, d = oc.relay["up"], oc.relay["down"]
        notes.append(f"relay dropped {u['dropped'] + d['dropped']}, cut {u['cut'] + d['cut']}, "
                     f"duplicated {u['duplicated'] + d['duplicated']}, reordered {u['reordered'] + d['reordered']}")
    return (f"| {oc.fault.replace('|', '/')} | {oc.controller_rc} | {what.replace('|', '/')} | {oc.end_state}"
            f"{' (on ground)' if oc.end_on_ground else ''} | {'; '.join(notes)} |")


TABLE_HEAD = ("| fault | controller exit | controller's reason | vehicle end state | measured |\n"
              "| --- | --- | --- | --- | --- |")


