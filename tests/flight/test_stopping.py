"""Ctrl-C as a terminal sends it: SIGINT to the whole process group of the command
(``os.killpg``), never to one PID. ``demo``, ``fleet`` and ``faults`` land the bundled
vehicle before they stop it (its own ``vehicle.jsonl`` says so) and exit 130; ``compare``
stops its workers at once, exits 130 with one line, and a second Ctrl-C neither hangs nor
prints a traceback. Every process started here is in a group of its own and is killed at
the end whatever happened."""

from __future__ import annotations

import glob
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.process import children as procs

from conftest import REPO


class _Cmd:
    """``python -m offboard ARGS`` in a new session, its stderr collected from the raw pipe."""

    def __init__(self, args: list[str], env: dict | None = None) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", "offboard", *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, cwd=REPO, start_new_session=True,
                                  env={**os.environ, **(env or {})})
        self.err = b""
        self.out = b""

    def read_until(self, pred, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred(self.err.decode(errors="replace")):
                return True
            r, _, _ = select.select([self.p.stderr], [], [], 0.2)
            if r:
                chunk = os.read(self.p.stderr.fileno(), 65536)
                if not chunk and self.p.poll() is not None:
                    return False
                self.err += chunk
        return pred(self.err.decode(errors="replace"))

    def ctrl_c(self) -> float:
        os.killpg(self.p.pid, signal.SIGINT)
        return time.monotonic()

    def finish(self, timeout_s: float) -> int | None:
        try:
            out, err = self.p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None
        self.out, self.err = out, self.err + err
        return self.p.returncode

    @property
    def stderr(self) -> str:
        return self.err.decode(errors="replace")

    def kill(self) -> None:
        try:
            os.killpg(self.p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if self.p.poll() is None:
            self.p.wait(timeout=5)
        for f in (self.p.stdout, self.p.stderr):
            f.close()


def _pids_mentioning(text: str) -> list[int]:
    """Processes whose command line contains ``text`` (a test's own folder: what it started)."""
    found = []
    for d in glob.glob("/proc/[0-9]*"):
        try:
            cmd = Path(d, "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd and int(Path(d).name) != os.getpid():
            found.append(int(Path(d).name))
    return found


def _kill_leftovers(text: str) -> list[int]:
    left = _pids_mentioning(text)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left


def _events(jsonl: Path) -> list[dict]:
    return [r for r in map(json.loads, jsonl.read_text().splitlines()) if r["type"] in ("event", "end", "truth")]


def _landed_then_stopped(jsonl: Path) -> dict:
    """From the vehicle's own log: after the controller's LAND it touched down and disarmed,
    and then it ended normally (its "end" record: stopped, not killed)."""
    rows = _events(jsonl)
    ev = [r for r in rows if r["type"] == "event"]
    land = next(r["t"] for r in ev if r["kind"] == "mode" and r["data"]["new"] == "LAND")
    landed = next(r["t"] for r in ev if r["kind"] == "landed" and r["text"] == "landed" and r["t"] >= land)
    disarmed = next(r["t"] for r in ev if r["kind"] == "disarm" and r["t"] >= landed)
    end = [r for r in rows if r["type"] == "end"]
    assert len(end) == 1 and end[0]["t"] >= disarmed, "the vehicle was stopped before it had disarmed"
    last = [r for r in rows if r["type"] == "truth"][-1]
    assert last["armed"] is False and last["on_ground"] is True
    assert min(r["pos"][2] for r in rows if r["type"] == "truth" and r["t"] >= disarmed) > -0.05  # NED z: on the ground
    return {"land_t": land, "landed_t": landed, "disarmed_t": disarmed, "end_t": end[0]["t"]}


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.parametrize("presses", [1, 2])
def test_demo_ctrl_c_lands_the_bundled_vehicle_then_stops_it(presses, tmp_path):
    """One Ctrl-C: LAND, touch-down, disarm, then the vehicle is stopped. A second one (once
    LAND is confirmed) stops waiting for the touch-down: exit 130 all the same, the summary
    written, no traceback, the vehicle stopped cleanly."""
    out = tmp_path / "demo"
    c = _Cmd(["demo", "--duration", "30", "--json", "--out", str(out)])
    try:
        assert c.read_until(lambda e: "phase FLY" in e, 90.0), c.stderr[-2000:]
        time.sleep(1.0)
        t0 = c.ctrl_c()
        if presses == 2:
            assert c.read_until(lambda e: "mode LAND" in e, 20.0), c.stderr[-2000:]
            c.ctrl_c()
        rc = c.finish(90.0)
        wall = time.monotonic() - t0
        assert rc == 130 and "Traceback" not in c.stderr, (rc, c.stderr[-3000:])
        fig = json.loads(c.out)
        assert fig["interrupted"] is True and fig["accepted"] is False
        assert fig["exit_reason"] == "interrupted (SIGINT); vehicle in LAND"
        assert "failsafe switch to LAND not confirmed" not in c.stderr
        if presses == 1:
            assert fig["vehicle_end"]["end"] == "on the ground, disarmed" and fig["vehicle_end"]["armed"] is False
            seen = _landed_then_stopped(out / "vehicle.jsonl")
            assert seen["disarmed_t"] - seen["land_t"] < 15.0 and wall < 80.0
        else:  # the second press came before the touch-down, or (a loaded machine) after it
            assert fig["vehicle_end"]["end"] in ("not waited (interrupted again)", "on the ground, disarmed"), fig
            assert [r for r in _events(out / "vehicle.jsonl") if r["type"] == "end"]  # stopped, not killed
    finally:
        c.kill()
        assert _kill_leftovers(str(tmp_path)) == []


@pytest.mark.network
@pytest.mark.slow
def test_fleet_ctrl_c_lands_every_vehicle_then_stops_them(tmp_path):
    out = tmp_path / "fleet"
    c = _Cmd(["fleet", "--vehicles", "2", "--duration", "30", "--json", "--out", str(out), "--realtime", "off"])
    try:
        assert c.read_until(lambda e: all((out / f"v{i}" / "offboard.log").exists()
                                          and "phase FLY" in (out / f"v{i}" / "offboard.log").read_text()
                                          for i in (1, 2)), 120.0), c.stderr[-2000:]
        time.sleep(1.0)
        c.ctrl_c()
        rc = c.finish(120.0)
        assert rc == 130, (rc, c.stderr[-3000:])
        summary = json.loads(c.out)
        assert summary["interrupted"] is True and not summary["all_ok"]
        for i, row in enumerate(summary["vehicles"], 1):
            assert row["exit_code"] == 130 and row["accepted"] is False, row
            assert row["exit_reason"] == "interrupted (SIGINT); vehicle in LAND", row
            assert row["vehicle_end"] == "on the ground, disarmed", row
            _landed_then_stopped(out / f"v{i}" / "vehicle.jsonl")
    finally:
        c.kill()
        assert _kill_leftovers(str(tmp_path)) == []


@pytest.mark.network
@pytest.mark.slow
def test_faults_ctrl_c_lands_the_scenario_vehicle(tmp_path):
    """The scenario's folder is a temporary one: TMPDIR puts it under this test's."""
    c = _Cmd(["faults", "--only", "loss_30"], env={"TMPDIR": str(tmp_path)})
    try:
        def flying(_err: str) -> bool:
            logs = glob.glob(str(tmp_path / "fault-*" / "vehicle" / "vehicle.jsonl"))
            return bool(logs) and '"text": "airborne"' in Path(logs[0]).read_text()
        assert c.read_until(flying, 90.0), c.stderr[-2000:]
        time.sleep(0.5)
        c.ctrl_c()
        rc = c.finish(90.0)
        assert rc == 130, (rc, c.stderr[-3000:])
        assert "faults: vehicle: on the ground, disarmed" in c.stderr and "Traceback" not in c.stderr
        _landed_then_stopped(Path(glob.glob(str(tmp_path / "fault-*" / "vehicle" / "vehicle.jsonl"))[0]))
    finally:
        c.kill()
        assert _kill_leftovers(str(tmp_path)) == []


def _group(pgid: int) -> list[int]:
    found = []
    for d in glob.glob("/proc/[0-9]*"):
        try:
            stat = Path(d, "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":  # state, ppid, pgrp
            found.append(int(Path(d).name))
    return found


COMPARE = {"compare": ["compare", "--only", "paper,offset_3m", "--jobs", "2"],
           "monte_carlo": ["compare", "--monte-carlo", "8", "--duration", "20", "--jobs", "2"]}


@pytest.mark.parametrize("presses", [1, 2, 3])
@pytest.mark.parametrize("kind", sorted(COMPARE))
def test_compare_ctrl_c_stops_the_workers_at_once(kind, presses, tmp_path):
    c = _Cmd([*COMPARE[kind], "--out", str(tmp_path)])
    try:
        deadline = time.monotonic() + 60.0
        while len(_group(c.p.pid)) < 3 and time.monotonic() < deadline:  # the parent and its 2 workers
            time.sleep(0.1)
        assert len(_group(c.p.pid)) >= 3
        time.sleep(1.0)  # the workers are flying
        t0 = c.ctrl_c()
        for _ in range(presses - 1):
            time.sleep(0.3)
            try:
                c.ctrl_c()
            except ProcessLookupError:  # already gone: what a late press finds
                break
        rc = c.finish(10.0)
        wall = time.monotonic() - t0
        assert rc == 130, (rc, c.stderr[-3000:])
        assert wall < 2.0 + 0.3 * (presses - 1), wall
        assert "Traceback" not in c.stderr and c.stderr.strip().splitlines()[-1] == "offboard: interrupted", c.stderr
        assert c.stderr.count("interrupted") == 1
        assert _group(c.p.pid) == []
        assert not (tmp_path / "compare.json").exists() and not (tmp_path / "monte_carlo.json").exists()
    finally:
        c.kill()


def test_accepted_only_for_a_flight_that_ended_as_planned():
    from offboard.flight.cycle import accepted
    from offboard.flight.params import load_flight_config

    cfg = load_flight_config(REPO / "config" / "default.yaml", []).base
    acc = cfg.acceptance
    good = {"nan": False, "pos_rmse_settled_m": 0.5 * acc.pos_rmse_settled_m_max,
            "att_err_max_settled": 0.5 * acc.att_err_max_settled_max}
    assert accepted(good, cfg, "landed") and accepted(good, cfg, "holding")
    for reason in ("interrupted (SIGINT); vehicle in LAND", "failsafe switch to LAND not confirmed after 5 attempts",
                   "telemetry stale; vehicle in LAND", "loop ended"):
        assert not accepted(good, cfg, reason), reason
    bad = dict(good, pos_rmse_settled_m=2.0 * acc.pos_rmse_settled_m_max)
    assert not accepted(bad, cfg, "landed")


@pytest.mark.network
def test_a_child_in_its_own_session_dies_with_its_killed_parent(tmp_path):
    """A bundled vehicle in a session of its own no longer goes with its parent's group:
    SIGKILL to the parent, and the vehicle still stops (PR_SET_PDEATHSIG), writing its end."""
    parent_code = (
        "import sys, time\n"
        "from offboard.cli.flight_run import start_vehicle, vehicle_command\nfrom offboard.process.children import free_udp_port\n"
        f"p, info = start_vehicle(vehicle_command(free_udp_port(), 'px4', 'config/default.yaml', {str(tmp_path)!r}))\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True, cwd=REPO,
                              start_new_session=True)
    try:
        r, _, _ = select.select([parent.stdout], [], [], 30.0)
        assert r, "the parent did not start its vehicle"
        vpid = int(parent.stdout.readline())
        assert os.getpgid(vpid) == vpid != os.getpgid(parent.pid)  # its own session and group
        os.killpg(parent.pid, signal.SIGKILL)  # the parent's whole group: the vehicle is not in it
        parent.wait(timeout=5)
        deadline = time.monotonic() + 10.0
        while _pids_mentioning(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _pids_mentioning(str(tmp_path)) == []
        assert [r for r in _events(tmp_path / "vehicle.jsonl") if r["type"] == "end"]  # SIGTERM: a clean end
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=5)
        parent.stdout.close()
        _kill_leftovers(str(tmp_path))


def test_wait_vehicle_down_reads_the_last_complete_record(tmp_path):
    log = tmp_path / "vehicle.jsonl"
    rec = {"type": "truth", "t": 1.0, "armed": True, "mode": "OFFBOARD", "on_ground": False}
    log.write_text(json.dumps(rec) + "\n" + json.dumps(dict(rec, t=2.0, mode="HOLD")) + "\n" + '{"type": "tru')
    assert procs.last_truth(log)["t"] == 2.0
    assert procs.vehicle_down(procs.last_truth(log), "px4") == "holding"
    assert procs.vehicle_down(dict(rec, armed=False, on_ground=True), "px4") == "on the ground, disarmed"
    assert procs.vehicle_down(dict(rec, mode="HOLD", on_ground=True), "px4") is None  # armed on the ground: not yet
    assert procs.vehicle_down(dict(rec, mode="LAND"), "px4") is None
    assert procs.vehicle_down(dict(rec, mode="LOITER"), "ardupilot") == "holding"
    t0 = time.monotonic()
    got = procs.wait_vehicle_down(tmp_path / "missing.jsonl", "px4", timeout_s=0.3, poll_s=0.05)
    assert got["end"] == "timed out: no record" and 0.3 <= time.monotonic() - t0 < 2.0
    got = procs.wait_vehicle_down(log, "px4", give_up=lambda: True)
    assert got["end"] == "holding" and got["t_s"] == 2.0  # down already: no give-up needed
    log.write_text(json.dumps(dict(rec, mode="LAND")) + "\n")
    assert procs.wait_vehicle_down(log, "px4", give_up=lambda: True)["end"] == "not waited (interrupted again)"
