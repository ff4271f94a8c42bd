"""The subprocesses the CLI starts (bundled vehicles, fleet controllers, fault scenarios) and
how they end.

Ctrl-C in a terminal sends SIGINT to the whole foreground process group. A bundled vehicle
in that group would stop at once (its SIGINT ends it), while its controller still tries to
land it. So every child is started in a session of its own (:func:`popen_own_group`): only
the parent gets the Ctrl-C, and it decides the order: the controller lands the vehicle first
(its own SIGINT handling, ``offboard.cli.flight_run``), the parent waits until the vehicle is down
(:func:`wait_vehicle_down`, from the vehicle's ``vehicle.jsonl``), then stops it.

A child out of the terminal's group no longer dies with its parent's group either: it asks
the kernel for SIGTERM when its parent dies (:func:`exit_with_parent`, Linux
``PR_SET_PDEATHSIG``), so a parent that is killed (SIGKILL included) leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

PARENT_ENV = "OFFBOARD_PARENT_PID"
PR_SET_PDEATHSIG = 1  # linux/prctl.h
DOWN_TIMEOUT_S = 30.0  # wall seconds a vehicle gets to land and disarm after its controller ended
_TAIL_BYTES = 16384


def popen_own_group(cmd: list[str], **kw) -> subprocess.Popen:
    """``subprocess.Popen`` in a new session (so a new process group, out of the terminal's
    foreground group), unbuffered, marked as this process's child for :func:`exit_with_parent`.
    The kernel ties that to the *thread* that starts it: a child started from a thread gets
    its SIGTERM when that thread ends, so start it from one that outlives it."""
    env = {**(kw.pop("env", None) or os.environ), PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(cmd, start_new_session=True, env=env, **kw)


def exit_with_parent() -> None:
    """In a child started by :func:`popen_own_group`: SIGTERM when the parent dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``; the variable is removed so that it is not passed on).
    SIGTERM now if the parent has already gone. Elsewhere, or not such a child: nothing."""
    want = os.environ.pop(PARENT_ENV, None)
    if not want or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != want:  # the parent died before the request was in place
        os.kill(os.getpid(), signal.SIGTERM)


def last_truth(jsonl: Path) -> Optional[dict]:
    """The last complete ``truth`` record of a bundled vehicle's ``vehicle.jsonl`` (None if
    there is none yet)."""
    try:
        with open(jsonl, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(size - _TAIL_BYTES, 0))
            lines = f.read().split(b"\n")
    except OSError:
        return None
    for line in reversed(lines[:-1]):  # the last piece may be a line still being written
        if b'"truth"' not in line:
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("type") == "truth":
            return rec
    return None


def vehicle_down(rec: Optional[dict], flavour: str) -> Optional[str]:
    """The vehicle's end as its own record says: "on the ground, disarmed", "disarmed in the
    air" (it falls), "holding" (in the air, in the hold mode), or None (still flying in
    another mode, or armed on the ground: its auto-disarm comes)."""
    from offboard.mavlink import modes

    if rec is None:
        return None
    if rec.get("armed") is False:
        return "on the ground, disarmed" if rec.get("on_ground") else "disarmed in the air"
    if not rec.get("on_ground") and modes.canonical_or_none(flavour, rec.get("mode")) == modes.hold_mode(flavour):
        return "holding"
    return None


def wait_vehicle_down(jsonl: Path, flavour: str, timeout_s: float = DOWN_TIMEOUT_S,
                      give_up: Callable[[], bool] = lambda: False, poll_s: float = 0.1) -> dict:
    """Wait until :func:`vehicle_down` says the vehicle is down (or holding), ``timeout_s``
    passed, or ``give_up()`` (a second Ctrl-C). Returns {"end": str, "mode", "armed",
    "on_ground", "t_s", "waited_s"}; "end" is "timed out: MODE, armed" or "not waited"
    when it did not get there."""
    t0 = time.monotonic()
    while True:
        rec = last_truth(jsonl)
        end = vehicle_down(rec, flavour)
        waited = time.monotonic() - t0
        if end is None and give_up():
            end = "not waited (interrupted again)"
        elif end is None and waited >= timeout_s:
            end = ("timed out: " + (f"{rec.get('mode')}, {'armed' if rec.get('armed') else 'disarmed'}"
                                    if rec else "no record"))
        if end is not None:
            rec = rec or {}
            return {"end": end, "mode": rec.get("mode"), "armed": rec.get("armed"), "on_ground": rec.get("on_ground"),
                    "t_s": rec.get("t"), "waited_s": round(waited, 2)}
        time.sleep(poll_s)


def stop(proc: subprocess.Popen, first: int = signal.SIGTERM, timeout_s: float = 3.0) -> None:
    """``first`` (SIGTERM), SIGKILL after ``timeout_s``; its pipes closed. Bounded."""
    if proc.poll() is None:
        try:
            proc.send_signal(first)
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    for f in (proc.stdin, proc.stdout, proc.stderr):
        if f is not None:
            try:
                f.close()
            except OSError:
                pass


# The demo's vehicle starts level and at rest on the ground (the preset's initial roll is the
# paper's in-air initialisation error, meaningless for a take-off).
DEMO_VEHICLE_SETS = ("sim.initial.rpy_deg=[0,0,0]", "sim.initial.pos_ned_m=[0,0,0]")


def run_to_end(cmd: list[str], timeout_s: float, grace_s: float = 60.0, **kw) -> tuple[subprocess.CompletedProcess, bool]:
    """Run a command of ours (stdout and stderr as text) to its end: past ``timeout_s`` it
    gets SIGINT (a flight then lands and stops what it started, as on a Ctrl-C), then SIGKILL
    after ``grace_s``. (the completed process, whether it timed out)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
        return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            stdout, stderr = proc.communicate(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), True


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds now (the kernel's choice)."""
    return _free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing holds now (a Zenoh endpoint, a TCP link)."""
    return _free_port(socket.SOCK_STREAM)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
