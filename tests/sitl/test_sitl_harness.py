"""offboard/lab/sitl.py and offboard/lab/sitl_ready.py without the real firmware: where the binary is
looked for, instance locks and ports, start/stop of a stand-in process, the readiness
criterion on made-up messages."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from offboard.lab import sitl as S
from offboard.lab.sitl_ready import (EKF_CONST_POS_MODE, EKF_NEEDED, ESTIMATOR_NEEDED, MAV_SYS_STATUS_PREARM_CHECK,
                                     _Px4Watch, _Watch)


def _exe(path: Path, text: str = "#!/bin/sh\nexit 0\n") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(0o755)
    return path


# --- locating the binary ---------------------------------------------------------------------

def test_explicit_path_is_the_only_one_tried(tmp_path):
    with pytest.raises(S.SitlNotFound) as ei:
        S.find_binary("ardupilot", str(tmp_path / "nope"), env={}, repo_root=tmp_path / "r", cwd=tmp_path)
    msg = str(ei.value)
    assert "\n" not in msg and str(tmp_path / "nope") in msg and "--sitl-binary" in msg
    b = _exe(tmp_path / "arducopter")
    assert S.find_binary("ardupilot", str(b), env={S.ENV_BINARY["ardupilot"]: "/elsewhere"}).path == b


def test_environment_then_beside_the_repository_then_beside_the_working_directory(tmp_path):
    root = tmp_path / "X"
    repo, elsewhere = root / "main", tmp_path / "Y" / "work"
    repo.mkdir(parents=True)
    elsewhere.mkdir(parents=True)
    env_bin = _exe(tmp_path / "env" / "arducopter")
    var = S.ENV_BINARY["ardupilot"]
    assert S.find_binary("ardupilot", env={var: str(env_bin)}, repo_root=repo, cwd=elsewhere).source == f"${var}"
    with pytest.raises(S.SitlNotFound) as ei:  # the environment's path alone, no silent fallback
        S.find_binary("ardupilot", env={var: str(tmp_path / "gone")}, repo_root=repo, cwd=elsewhere)
    assert str(tmp_path / "gone") in str(ei.value)
    with pytest.raises(S.SitlNotFound) as ei:
        S.find_binary("ardupilot", env={}, repo_root=repo, cwd=elsewhere)
    msg = str(ei.value)
    assert str(root / "shared/sitl/arducopter") in msg and str(tmp_path / "Y/shared/sitl/arducopter") in msg
    assert var in msg and "\n" not in msg
    cwd_bin = _exe(tmp_path / "Y" / "shared/sitl/arducopter")
    assert S.find_binary("ardupilot", env={}, repo_root=repo, cwd=elsewhere).path == cwd_bin
    repo_bin = _exe(root / "shared/sitl/arducopter")
    found = S.find_binary("ardupilot", env={}, repo_root=repo, cwd=elsewhere)
    assert found.path == repo_bin and found.source == "beside the repository"


def test_a_file_that_is_not_executable_is_not_taken(tmp_path):
    f = tmp_path / "arducopter"
    f.write_text("")
    with pytest.raises(S.SitlNotFound, match="not executable"):
        S.find_binary("ardupilot", str(f))


def test_px4_needs_its_run_script(tmp_path):
    px4 = _exe(tmp_path / "px4" / "bin" / "px4")
    with pytest.raises(S.SitlNotFound, match="run.sh"):
        S.find_binary("px4", str(px4))
    _exe(tmp_path / "px4" / "run.sh")
    assert S.find_binary("px4", str(px4)).path == px4
    assert S.binary_candidates("px4", env={}, repo_root=tmp_path / "main", cwd=tmp_path / "main")[0][1] == \
        (tmp_path / "shared/sitl/px4/bin/px4").resolve()


# --- instances ---------------------------------------------------------------------------------

def test_instances_are_locked_one_run_each(tmp_path):
    cand = (61, 62)
    a = S.claim_instance("ardupilot", cand, lock_dir=tmp_path)
    b = S.claim_instance("ardupilot", cand, lock_dir=tmp_path)
    try:
        assert {a.instance, b.instance} == {61, 62}
        with pytest.raises(S.SitlError, match="no free ArduPilot SITL instance among 61, 62"):
            S.claim_instance("ardupilot", cand, lock_dir=tmp_path)
        a.release()
        c = S.claim_instance("ardupilot", cand, lock_dir=tmp_path)
        assert c.instance == a.instance
        c.release()
    finally:
        a.release()
        b.release()


def test_an_instance_whose_port_is_taken_is_skipped(tmp_path):
    n = 67
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        srv.bind(("127.0.0.1", 5762 + 10 * n))
        srv.listen(1)
    except OSError:
        srv.close()
        pytest.skip(f"TCP {5762 + 10 * n} already in use here")
    try:
        with pytest.raises(S.SitlError, match=f"tcp {5762 + 10 * n} in use"):
            S.claim_instance("ardupilot", (n,), lock_dir=tmp_path)
    finally:
        srv.close()


def test_instances_from_the_environment():
    assert S.instances_from_env({}) == S.DEFAULT_INSTANCES
    assert S.instances_from_env({S.ENV_INSTANCES: "6, 7"}) == (6, 7)
    with pytest.raises(S.SitlError):
        S.instances_from_env({S.ENV_INSTANCES: "six"})


# --- a stand-in for the firmware -------------------------------------------------------------

FAKE = """#!{python}
import socket, sys, time
args = sys.argv[1:]
print("fake arducopter", " ".join(args), flush=True)
mode = {mode!r}
if mode == "exit":
    print("cannot start: bad model", flush=True)
    sys.exit(3)
_, host, port = args[args.index("--serial0") + 1].split(":")
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
while True:
    if mode == "send":
        s.sendto(bytes([0xFD, 9]) + bytes(20), (host, int(port)))
    time.sleep(0.1)
"""


def _fake(tmp_path, mode: str) -> Path:
    return _exe(tmp_path / f"fake-{mode}" / "arducopter", FAKE.format(python=sys.executable, mode=mode))


@pytest.mark.network
def test_start_waits_for_mavlink_and_stop_leaves_the_folder(tmp_path):
    sitl = S.ArduPilotSitl(S.ArduPilotSitlConfig(_fake(tmp_path, "send"), folder=tmp_path / "run"))
    with sitl as p:
        assert p.alive() and p.first_datagram_s is not None
        assert p.url == f"udpin://127.0.0.1:{p.mavlink_port}"
        assert f"udpclient:127.0.0.1:{p.mavlink_port}" in p.command and "-I" in p.command
        assert "--defaults" not in p.command  # no copter.parm beside the stand-in
    assert not S.pid_alive(p.pid) and p.exit_code == -15
    assert "fake arducopter --model quad --speedup 1" in p.console_log.read_text()
    dst = p.copy_to(tmp_path / "out" / "sitl")
    assert (dst / "arducopter.log").is_file()
    assert sitl.stop() == -15  # again: nothing to do


@pytest.mark.network
def test_a_binary_that_exits_at_once_is_one_line_with_its_last_words(tmp_path):
    sitl = S.ArduPilotSitl(S.ArduPilotSitlConfig(_fake(tmp_path, "exit"), folder=tmp_path / "run"))
    with pytest.raises(S.SitlError) as ei:
        sitl.start()
    msg = str(ei.value)
    assert "exited (3) before sending MAVLink" in msg and "cannot start: bad model" in msg and "\n" not in msg
    assert not S.pid_alive(sitl.process.pid)


@pytest.mark.network
def test_a_silent_binary_is_stopped_after_the_start_timeout(tmp_path):
    sitl = S.ArduPilotSitl(S.ArduPilotSitlConfig(_fake(tmp_path, "silent"), start_timeout_s=1.0,
                                                 stop_timeout_s=1.0, folder=tmp_path / "run"))
    with pytest.raises(S.SitlError, match="sent no MAVLink"):
        sitl.start()
    assert not S.pid_alive(sitl.process.pid)


@pytest.mark.network
def test_demo_when_the_sitl_does_not_start_exits_1_and_keeps_its_console_log(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--autopilot", "ardupilot-sitl", "--sitl-binary",
                        str(_fake(tmp_path, "exit")), "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert "exited (3) before sending MAVLink" in p.stderr
    assert "cannot start: bad model" in (out / "sitl" / "arducopter.log").read_text()


def test_demo_options_the_sitl_does_not_offer_are_one_line_exit_2(tmp_path):
    b = str(_fake(tmp_path, "send"))
    for extra, part in ((["--output", "torque"], "--output torque"), (["--backend", "mavsdk"], "--backend"),
                        (["--key-file", "/k"], "--key-file")):
        p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--autopilot", "ardupilot-sitl", "--sitl-binary",
                            b, *extra], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and part in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--sitl-binary", b], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "only with --autopilot ardupilot-sitl" in p.stderr


# --- the readiness criterion -------------------------------------------------------------------

class _Msg:
    def __init__(self, mtype: str, src=(1, 1), **fields):
        self._t, self._src = mtype, src
        self.__dict__.update(fields)

    def get_type(self):
        return self._t

    def get_srcSystem(self):
        return self._src[0]

    def get_srcComponent(self):
        return self._src[1]


def test_ready_only_when_gps_ekf_prearm_and_position_all_hold():
    now = [0.0]
    w = _Watch(0.0, lambda: now[0], (1, 1), lambda s: None)
    pre = MAV_SYS_STATUS_PREARM_CHECK

    def feed(t, m):
        now[0] = t
        w.feed(m)

    feed(1, _Msg("HEARTBEAT"))
    feed(10, _Msg("GPS_RAW_INT", fix_type=6, satellites_visible=10))
    feed(20, _Msg("STATUSTEXT", text="EKF3 IMU0 origin set"))
    feed(21, _Msg("STATUSTEXT", text="PreArm: Need Position Estimate"))
    feed(24, _Msg("SYS_STATUS", onboard_control_sensors_present=pre, onboard_control_sensors_health=pre))
    feed(25, _Msg("EKF_STATUS_REPORT", flags=EKF_NEEDED | EKF_CONST_POS_MODE))  # constant-position mode: not yet
    assert not w.done()
    r = w.r
    assert r.missing() == [f"EKF absolute position (flags {EKF_NEEDED | EKF_CONST_POS_MODE:#x})", "LOCAL_POSITION_NED"]
    assert r.last_prearm_text() == "PreArm: Need Position Estimate"
    feed(41, _Msg("STATUSTEXT", text="EKF3 IMU0 is using GPS"))
    feed(41.5, _Msg("LOCAL_POSITION_NED"))
    feed(42, _Msg("EKF_STATUS_REPORT", flags=EKF_NEEDED))
    feed(42.2, _Msg("HEARTBEAT", src=(2, 1)))  # another system: ignored
    assert w.done()
    assert (r.gps_fix_s, r.ekf_origin_text_s, r.using_gps_text_s, r.prearm_s, r.ekf_position_s) == (10, 20, 41, 24, 42)
    feed(43, _Msg("SYS_STATUS", onboard_control_sensors_present=pre, onboard_control_sensors_health=0))
    assert not w.done() and r.missing() == ["pre-arm checks"]


def test_px4_ready_only_when_estimator_prearm_and_standby_hold_together():
    # the order a fresh PX4 SIH gives them (offboard/lab/sitl_ready.py's docstring)
    now = [0.0]
    w = _Px4Watch(0.0, lambda: now[0], (4, 1), lambda s: None)
    pre = MAV_SYS_STATUS_PREARM_CHECK

    def feed(t, m):
        now[0] = t
        w.feed(m)

    feed(1.0, _Msg("HEARTBEAT", src=(4, 1), system_status=0))
    feed(1.0, _Msg("LOCAL_POSITION_NED", src=(4, 1)))  # flows before the estimate is usable
    feed(1.0, _Msg("ESTIMATOR_STATUS", src=(4, 1), flags=0xE5))  # no horizontal position yet
    feed(1.5, _Msg("GPS_RAW_INT", src=(4, 1), fix_type=3, satellites_visible=10))
    feed(2.0, _Msg("STATUSTEXT", src=(4, 1), text="Preflight Fail: heading estimate not stable"))
    feed(2.5, _Msg("ESTIMATOR_STATUS", src=(4, 1), flags=0x3FF))
    feed(3.0, _Msg("SYS_STATUS", src=(4, 1), onboard_control_sensors_present=0, onboard_control_sensors_health=pre))
    assert not w.done()
    r = w.r
    assert r.missing() == ["system_status STANDBY (is 0)"]
    assert r.last_failure_text() == "Preflight Fail: heading estimate not stable"
    feed(3.5, _Msg("HEARTBEAT", src=(1, 1), system_status=3))  # another system: ignored
    assert not w.done()
    feed(4.0, _Msg("HEARTBEAT", src=(4, 1), system_status=3))
    assert w.done() and (r.estimator_s, r.prearm_s, r.standby_s) == (2.5, 3.0, 4.0)
    feed(4.5, _Msg("ESTIMATOR_STATUS", src=(4, 1), flags=0x3FF & ~ESTIMATOR_NEEDED | 1))  # lost again
    assert not w.done() and r.missing()[0].startswith("estimator position")


def test_copy_to_leaves_out_links_to_elsewhere(tmp_path):
    folder = tmp_path / "run"
    (folder / "log" / "2026-01-01").mkdir(parents=True)
    (folder / "log" / "2026-01-01" / "a.ulg").write_bytes(b"ulog")
    (folder / "px4.log").write_text("console")
    (folder / ".px4" / "bin").mkdir(parents=True)
    os.symlink(tmp_path / "elsewhere", folder / "etc")
    p = S.SitlProcess("px4", 1, 3, folder, 14543, folder / "px4.log", (), Path("px4"), 0.0)
    dst = p.copy_to(tmp_path / "out")
    assert sorted(x.name for x in dst.iterdir()) == ["log", "px4.log"]
    assert (dst / "log" / "2026-01-01" / "a.ulg").read_bytes() == b"ulog" and p.logs == folder / "log"


def test_px4_tree_links_stub_commands_to_px4(tmp_path):
    real = tmp_path / "px4"
    px4 = _exe(real / "bin" / "px4")
    (real / "bin" / "px4-param").write_text("px4")  # a link copied as a file
    _exe(real / "bin" / "px4-alias.sh", "#!/bin/sh\n# generated aliases\n")
    _exe(real / "run.sh")
    (real / "etc").mkdir()
    run_sh = S.px4_tree(px4, tmp_path / "work")
    shadow = tmp_path / "work" / ".px4"
    assert run_sh == shadow / "run.sh" and run_sh.resolve() == (real / "run.sh").resolve()
    assert os.readlink(shadow / "bin" / "px4-param") == "px4"
    assert (shadow / "bin" / "px4").resolve() == px4.resolve()
    assert (shadow / "bin" / "px4-alias.sh").resolve() == (real / "bin" / "px4-alias.sh").resolve()
    assert (shadow / "etc").resolve() == (real / "etc").resolve()
    os.unlink(real / "bin" / "px4-param")
    os.symlink("px4", real / "bin" / "px4-param")  # a proper tree is used as it is
    assert S.px4_tree(px4, tmp_path / "work2") == real / "run.sh"
