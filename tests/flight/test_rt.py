"""offboard.process.rt: SCHED_FIFO for the loop thread only, restored on exit, and a one-line error
(exit 2 from the CLIs) where it is asked for and not permitted."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading

import pytest

from offboard.process import rt

from conftest import REPO

CONFIG = str(REPO / "config" / "default.yaml")
linux_only = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="SCHED_FIFO is Linux-only")


def _as_unprivileged() -> list[str]:
    """A command prefix that drops root (setpriv to nobody), or [] when already unprivileged."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("root without setpriv: cannot drop privileges for this test")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


def _run(cmd: list[str], timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})


def test_priority_zero_changes_nothing():
    before = rt.policy_name()
    with rt.realtime(0) as policy:
        assert policy == before == rt.policy_name()
    assert rt.policy_name() == before


@pytest.mark.parametrize("bad", [-1, 100, 1.5, "20"])
def test_out_of_range_priority_is_refused_with_the_key(bad):
    with pytest.raises(rt.RealtimeError, match=r"controller\.realtime_priority: must be an integer 0\.\.99"):
        with rt.realtime(bad):
            pass


@linux_only
def test_only_the_calling_thread_is_real_time_and_it_is_restored():
    if not rt.permitted(5):
        pytest.skip("SCHED_FIFO not permitted for this user")
    started, release = threading.Event(), threading.Event()
    tid = {}

    def other():
        tid["id"] = threading.get_native_id()
        started.set()
        release.wait(10.0)

    t = threading.Thread(target=other)
    t.start()
    try:
        started.wait(10.0)
        policy0 = os.sched_getscheduler(0)
        with rt.realtime(5) as policy:
            assert policy == "SCHED_FIFO 5"
            assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 5
            assert os.sched_getscheduler(tid["id"]) == policy0  # a thread started before keeps its policy
        assert os.sched_getscheduler(0) == policy0 and rt.policy_name() == "SCHED_OTHER"
    finally:
        release.set()
        t.join(10.0)


@linux_only
def test_not_permitted_fly_and_vehicle_give_one_line_and_exit_2():
    pre = _as_unprivileged()
    probe = _run(pre + [sys.executable, "-c", "from offboard.process.rt import permitted; print(permitted(20))"])
    if probe.stdout.strip() != "False":
        pytest.skip(f"SCHED_FIFO permitted even unprivileged here ({probe.stdout.strip()} {probe.stderr[-200:]})")
    # fails before looking for a vehicle: nothing listens on this port, and no wait for a heartbeat
    p = _run(pre + [sys.executable, "-m", "offboard", "fly", "--realtime", "20", "--url", "udpin://127.0.0.1:9",
                    "--config", CONFIG, "--set", "link.heartbeat_timeout_s=20"], timeout=15)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith("offboard: error: controller.realtime_priority=20: SCHED_FIFO not permitted")
    v = _run(pre + [sys.executable, "-m", "sim_bridge", "--realtime", "20", "--url", "udpout:127.0.0.1:9"])
    vlines = v.stderr.strip().splitlines()
    assert v.returncode == 2 and len(vlines) == 1 and "--realtime=20: SCHED_FIFO not permitted" in vlines[0], v.stderr
    # demo/fleet's default `auto`: a note, then normal scheduling (0, 0) instead of an error
    a = _run(pre + [sys.executable, "-c",
                    "from offboard.cli.flight_run import realtime_priorities; print(realtime_priorities('auto', print))"])
    out = a.stdout.strip().splitlines()
    assert a.returncode == 0 and out[-1] == "(0, 0)" and out[0].startswith("note: real-time scheduling not permitted")


def test_demo_realtime_flag_is_validated():
    p = _run([sys.executable, "-m", "offboard", "demo", "--realtime", "fast", "--duration", "1"])
    lines = [x for x in p.stderr.strip().splitlines() if not x.startswith("offboard: note:")]
    assert p.returncode == 2 and len(lines) == 1 and "--realtime 'fast': expected auto, off or a priority" in lines[0]


def test_set_process_fifo_sets_every_thread_of_another_process():
    import time

    from offboard.process.rt import permitted, set_process_fifo

    if not permitted(10):
        pytest.skip("SCHED_FIFO not permitted here")
    p = subprocess.Popen([sys.executable, "-c", "import threading, time; threading.Thread(target=time.sleep, "
                          "args=(20,), daemon=True).start(); time.sleep(20)"])
    try:
        time.sleep(0.3)
        assert set_process_fifo(p.pid, 10) is True
        tids = [int(t) for t in os.listdir(f"/proc/{p.pid}/task")]
        assert len(tids) >= 2
        assert all(os.sched_getscheduler(t) == os.SCHED_FIFO and os.sched_getparam(t).sched_priority == 10
                   for t in tids)
    finally:
        p.kill()
        p.wait(5)
    assert set_process_fifo(p.pid, 10) is False  # gone: nothing to change, no exception


def test_auto_realtime_only_when_each_loop_has_a_cpu():
    """More SCHED_FIFO loops than CPUs: the kernel's RT throttling would stall them all at
    once, so ``auto`` falls back to normal scheduling and says why."""
    import os

    from offboard.cli.flight_run import realtime_priorities

    said = []
    cpus = len(os.sched_getaffinity(0))
    assert realtime_priorities("auto", said.append, processes=cpus + 1) == (0, 0)
    assert len(said) == 1 and f"{cpus + 1} real-time loops would share {cpus} CPUs" in said[0]
    assert realtime_priorities("off", said.append, processes=1) == (0, 0) and len(said) == 1
