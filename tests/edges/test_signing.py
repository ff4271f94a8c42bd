"""MAVLink 2 signing end to end: key files, the codec's signatures and replay window, and
over real UDP: with ``--require-signing`` an unsigned client, a client with the wrong key
and a client replaying the signed controller's captured frames all fail to arm or move
the vehicle (counted); the signed controller flies (``fly`` and ``demo``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.mavlink import link as L
from offboard.mavlink.signing import SigningError, SigningKey, load_key, parse_key, signing_timestamp, write_key

from conftest import REPO

CONFIG = str(REPO / "config" / "default.yaml")
SHORT = ["--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "controller.rate_hz=100", "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "acceptance.pos_rmse_settled_m_max=0.2", "--set", "acceptance.att_err_max_settled_max=0.05",
         "--set", "mission.takeoff_time_min_s=2", "--set", "mission.takeoff_settle_s=0.5"]
SECRET = bytes(range(32))


@pytest.fixture
def key_file(tmp_path) -> Path:
    p = tmp_path / "mavlink.key"
    write_key(p, SECRET)
    return p


# --- key files -------------------------------------------------------------------------------

def test_key_file_hex_and_raw(tmp_path, key_file):
    assert load_key(key_file).secret == SECRET
    raw = tmp_path / "raw.key"
    raw.write_bytes(SECRET)
    os.chmod(raw, 0o600)
    assert load_key(raw).secret == SECRET
    assert parse_key(b"  " + SECRET.hex().upper().encode() + b"\r\n") == SECRET
    k = SigningKey(SECRET, "x")
    assert SECRET.hex() not in repr(k) and len(k.fingerprint) == 8


@pytest.mark.parametrize("content", [b"", b"abcd", b"00" * 31, b"00" * 33, b"\xff" * 31, b"\xff" * 33, b"zz" * 32])
def test_bad_key_content_is_one_line_without_key_material(tmp_path, content):
    p = tmp_path / "bad.key"
    p.write_bytes(content)
    os.chmod(p, 0o600)
    with pytest.raises(SigningError) as e:
        load_key(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and (not content or content.hex() not in msg)


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660])
def test_group_or_world_readable_key_is_refused(key_file, mode):
    os.chmod(key_file, mode)
    with pytest.raises(SigningError, match="chmod 600"):
        load_key(key_file)


def test_missing_key_file(tmp_path):
    with pytest.raises(SigningError, match="No such file"):
        load_key(tmp_path / "nope")


def test_signing_timestamp_units():
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.5) == 150000  # 10 us units


# --- the codec (sans-I/O) --------------------------------------------------------------------

def _pair(accept_unsigned=False):
    tx, rx = L.Codec(255, 190), L.Codec(1, 1)
    ts = signing_timestamp(time.time())
    tx.enable_signing(SECRET, 3, ts)
    rx.enable_signing(SECRET, 0, ts, accept_unsigned)
    return tx, rx


def test_signed_frames_pass_and_replays_unsigned_and_wrong_key_do_not():
    tx, rx = _pair()
    f1, f2 = tx.heartbeat(), tx.command_long(1, 1, 400, (1.0,))
    assert len(rx.parse(f1)) == 1 and len(rx.parse(f2)) == 1
    assert rx.parse(f1) == [] and rx.parse(f2) == []  # replays
    assert rx.parse(L.Codec(255, 190).command_long(1, 1, 400, (1.0,))) == []  # unsigned
    other = L.Codec(255, 191)
    other.enable_signing(bytes(32), 0, signing_timestamp(time.time()))
    assert rx.parse(other.command_long(1, 1, 400, (1.0,))) == []  # wrong key
    c = rx.signing_counters()
    assert c == {"enabled": True, "good": 2, "bad_signature": 3, "unsigned_rejected": 1, "unsigned_accepted": 0}


def test_a_forged_far_future_timestamp_does_not_lock_the_real_sender_out():
    tx, rx = _pair()
    assert len(rx.parse(tx.heartbeat())) == 1
    forger = L.Codec(255, 190)
    forger.enable_signing(bytes(32), 3, signing_timestamp(time.time()) + 10**12)  # same stream, wrong key
    assert rx.parse(forger.heartbeat()) == []
    assert len(rx.parse(tx.heartbeat())) == 1  # pymavlink alone would reject it as "old timestamp"


def test_accept_unsigned_counts_them():
    tx, rx = _pair(accept_unsigned=True)
    assert len(rx.parse(L.Codec(255, 190).heartbeat())) == 1
    assert rx.signing_counters()["unsigned_accepted"] == 1


def test_outgoing_timestamps_follow_the_wall_clock_and_never_go_back():
    tx, _ = _pair()
    t0 = tx.mavlink.signing.timestamp
    tx.advance_signing_clock(t0 + 10**6)
    assert tx.mavlink.signing.timestamp == t0 + 10**6
    tx.advance_signing_clock(t0)
    assert tx.mavlink.signing.timestamp == t0 + 10**6


# --- over UDP --------------------------------------------------------------------------------

def _vehicle_log(vp) -> tuple[list[dict], dict]:
    rows = vp.jsonl()
    return rows, next(r for r in rows if r["type"] == "end")


def _counter(client, name: str, at_least: int, timeout: float = 4.0) -> int:
    m = client.wait("NAMED_VALUE_INT", lambda m: m.name == name and m.value >= at_least, timeout)
    return int(m.value)


@pytest.mark.network
def test_unsigned_and_wrong_key_clients_cannot_arm_or_move_the_vehicle(sim_vehicle, mav_client, key_file):
    vp = sim_vehicle("--key-file", str(key_file), "--require-signing")
    assert vp.ready["signing"] == {"key": SigningKey(SECRET).fingerprint, "required": True}
    c = mav_client(vp.port)
    c.discover()
    M = c.mavutil.mavlink
    assert c.latest["HEARTBEAT"].get_msgbuf()[2] & 0x01  # incompat_flags SIGNED: the vehicle signs its output
    for _ in range(3):
        with pytest.raises(TimeoutError):  # no ACK: the command never reached the autopilot
            c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, timeout=0.5)
    for _ in range(50):  # setpoints and a mode switch, unsigned
        c.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.9)
        time.sleep(0.01)
    c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    # now the same with a key that is not the vehicle's
    c.conn.setup_signing(bytes(32), sign_outgoing=True, link_id=0)
    with pytest.raises(TimeoutError):
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, timeout=0.5)
    c.mav.signing.secret_key = None  # read the counters without checking the vehicle's signatures
    time.sleep(1.2)
    assert _counter(c, "REJ_NOSIG", 50 + 3 + 1) >= 54  # 3 ARM, 50 setpoints, 1 DO_SET_MODE
    assert _counter(c, "REJ_BADSIG", 1) >= 1
    hb = c.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    vp.stop()
    rows, end = _vehicle_log(vp)
    truth = [r for r in rows if r["type"] == "truth"]
    assert truth and not any(r["armed"] for r in truth)
    assert all(r["pos"] == truth[0]["pos"] for r in truth)  # never moved
    assert not any(r["type"] == "event" and r["kind"] in ("arm", "mode") for r in rows)
    assert end["accepted"] == 0 and end["signing"]["unsigned_rejected"] >= 54
    assert end["signing"]["bad_signature"] >= 1 and end["received"] == 0  # nothing reached a handler


@pytest.mark.network
def test_replayed_frames_of_the_signed_controller_are_dropped(sim_vehicle, key_file, tmp_path):
    """A relay between the two captures every frame the signed controller sends; once the
    flight is over (landed, disarmed) the capture is replayed at the vehicle: nothing of it
    is handled, the vehicle stays disarmed on the ground."""
    from offboard.process.children import free_udp_port
    from offboard.lab.relay import Impairment, Relay

    ctrl_port = free_udp_port()
    relay = Relay(("127.0.0.1", 0), ("127.0.0.1", ctrl_port), Impairment()).start()
    captured: list[bytes] = []
    relay.taps.append(lambda direction, data: captured.append(data) if direction == "down" else None)
    try:
        # the vehicle sends to the relay; the relay forwards to the controller and back
        import socket
        vport = relay.listen_addr[1]
        vp = sim_vehicle("--key-file", str(key_file), "--require-signing", "--url", f"udpout:127.0.0.1:{vport}")
        p = subprocess.run([sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{ctrl_port}",
                            "--config", CONFIG, *SHORT, "--duration", "2", "--key-file", str(key_file), "--json"],
                           capture_output=True, text=True, cwd=REPO, timeout=60)
        assert p.returncode == 0, p.stderr[-2000:]
        fig = json.loads(p.stdout)
        assert fig["exit_reason"] == "landed" and fig["loop"]["signing"]["good"] > 500
        assert fig["loop"]["signing"]["bad_signature"] == 0 and fig["loop"]["signing"]["unsigned_rejected"] == 0
        assert len(captured) > 500
        n_arm_before = sum(1 for r in vp.jsonl() if r["type"] == "event" and r["kind"] == "arm")
        assert n_arm_before == 1
        # replay everything, from the controller's own address, twice over
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        vaddr = tuple(vp.ready["local"].rsplit(":", 1))
        vaddr = (vaddr[0], int(vaddr[1]))
        for _ in range(2):
            for d in captured:
                s.sendto(d, vaddr)
                time.sleep(0.0002)
        s.close()
        time.sleep(1.0)
    finally:
        relay.stop()
    vp.stop()
    rows, end = _vehicle_log(vp)
    arms = [r for r in rows if r["type"] == "event" and r["kind"] == "arm"]
    assert len(arms) == 1  # only the controller's own arming, during its flight
    last = [r for r in rows if r["type"] == "truth"][-1]
    assert not last["armed"] and last["on_ground"]
    assert end["signing"]["bad_signature"] >= 2 * len(captured) * 0.95  # replays (a few may be lost on UDP)
    assert end["signing"]["unsigned_rejected"] == 0


@pytest.mark.network
def test_signed_demo_against_a_vehicle_that_requires_signing(key_file, tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--key-file", str(key_file), "--duration", "8",
                        "--out", str(out), "--json"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    fig = json.loads(p.stdout)
    assert fig["vehicle"]["signing"]["required"] and fig["loop"]["signing"]["good"] > 1000
    end = [json.loads(x) for x in (out / "vehicle.jsonl").read_text().splitlines() if '"end"' in x][-1]
    assert end["signing"]["good"] > 500 and end["signing"]["unsigned_rejected"] == 0
    assert SECRET.hex() not in p.stderr + p.stdout + (out / "vehicle.jsonl").read_text()


@pytest.mark.parametrize("argv", [
    ["fly", "--url", "udpin://127.0.0.1:14999", "--key-file", "/nonexistent/key"],
    ["demo", "--key-file", "/nonexistent/key"],
])
def test_missing_key_file_is_one_line_exit_2(argv):
    p = subprocess.run([sys.executable, "-m", "offboard", *argv], capture_output=True, text=True, cwd=REPO, timeout=30)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "key file" in p.stderr


def test_bad_key_length_and_open_permissions_exit_2(tmp_path):
    short = tmp_path / "short.key"
    short.write_text("00" * 16)
    os.chmod(short, 0o600)
    wide = tmp_path / "wide.key"
    write_key(wide, SECRET)
    os.chmod(wide, 0o644)
    for path, part in ((short, "64 hex digits"), (wide, "chmod 600")):
        for argv in (["-m", "offboard", "fly", "--url", "udpin://127.0.0.1:14999", "--key-file", str(path)],
                     ["-m", "sim_bridge", "--key-file", str(path)]):
            p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=REPO, timeout=30)
            assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and part in p.stderr, p.stderr
    p = subprocess.run([sys.executable, "-m", "sim_bridge", "--require-signing"], capture_output=True, text=True,
                       cwd=REPO, timeout=30)
    assert p.returncode == 2 and "--require-signing needs --key-file" in p.stderr
