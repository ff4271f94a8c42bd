"""The Zenoh bus: the pure protocol (no network), then over loopback TCP with a router in the
test process, ``offboard demo --zenoh`` / ``fly`` / ``fleet`` / ``watch`` and ``sim-vehicle
--zenoh`` as subprocesses. Explicit tcp/127.0.0.1 endpoints, multicast scouting off, every
session closed, every subprocess stopped, bounded waits."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from offboard.bus import protocol as P
from offboard.config import load_config
from offboard.control.cascade import Cascade
from offboard.flight.mission import Phase
from offboard.core.trajectory import CircleTrajectory, HoverTrajectory
from offboard.core.types import Reference

from conftest import REPO, ScriptedVehicle, finish, run_mission, vehicle_state

CONFIG = str(REPO / "config" / "default.yaml")
SHORT = ["--set", "trajectory.type=hover", "--set", "trajectory.center_ned_m=[0,0,-1]",
         "--set", "sim.settle_time_s=1", "--set", "sim.att_settle_time_s=1",
         "--set", "acceptance.pos_rmse_settled_m_max=0.2", "--set", "acceptance.att_err_max_settled_max=0.05",
         "--set", "mission.takeoff_time_min_s=2", "--set", "mission.takeoff_settle_s=0.5"]


# =========================================================================================
# Pure protocol
# =========================================================================================

def test_goto_command_parsed_and_validated_like_the_yaml_loader():
    cmd = P.parse_trajectory_command({"type": "goto", "pos_ned_m": [1, 2, -3], "yaw_deg": 90})
    r = cmd.trajectory.sample(0.0)
    np.testing.assert_array_equal(r.pos_ned_m, [1.0, 2.0, -3.0])
    assert r.yaw_rad == pytest.approx(math.pi / 2)
    for bad, text in [({"type": "goto", "pos_ned_m": [1, 2]}, "cmd/trajectory.pos_ned_m: must be a list of 3, got 2"),
                      ({"type": "goto"}, "cmd/trajectory.pos_ned_m: goto needs a point"),
                      ({"type": "goto", "pos_ned_m": [0, 0, -1], "speed": 3}, "cmd/trajectory.speed: unknown key"),
                      ({"type": "circle", "radius_m": -1}, "cmd/trajectory.radius_m: must be > 0.0, got -1.0"),
                      ({"type": "spiral"}, "cmd/trajectory.type: must be one of paper, hover"),
                      ({"type": "waypoints"}, "waypoints_ned_m: needs at least one waypoint"),
                      ({"type": "hover", "blend_s": 0}, "cmd/trajectory.blend_s: must be a number > 0"),
                      ([1, 2], "cmd/trajectory: must be a JSON object")]:
        with pytest.raises(P.CommandError) as e:
            P.parse_trajectory_command(bad)
        assert text in str(e.value) and "\n" not in str(e.value)
    wp = P.parse_trajectory_command({"type": "waypoints", "waypoints_ned_m": [[0, 0, -1], [2, 0, -1]],
                                     "cruise_speed_m_s": 0.5})
    assert wp.trajectory.duration_s == pytest.approx(2 / 0.5 * 1.875)


def _close_refs(a: Reference, b: Reference, tol=1e-9):
    for f in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=tol)
    assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=tol)


def test_switch_blends_from_the_current_reference_continuously_and_arrives():
    circle = CircleTrajectory((0.0, 0.0, -2.0), 1.5, 10.0, 0.0, 0.0)
    sw = P.SwitchableTrajectory(circle)
    _close_refs(sw.sample(3.0), circle.sample(3.0))
    cmd = P.parse_trajectory_command({"type": "goto", "pos_ned_m": [3, 1, -1], "yaw_deg": 350})
    T = sw.switch(4.0, cmd)
    assert T >= P.BLEND_TIME_MIN_S
    # position, velocity, acceleration continuous at the switch (the old reference's values)
    _close_refs(sw.sample(4.0), circle.sample(4.0))
    _close_refs(sw.sample(4.0 + 1e-6), circle.sample(4.0), tol=1e-5)
    # and at the end of the blend: the new trajectory, at rest; yaw took the short way (-10 deg)
    end = sw.sample(4.0 + T)
    np.testing.assert_allclose(end.pos_ned_m, [3.0, 1.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(end.vel_ned_m_s, 0.0, atol=1e-9)
    assert math.remainder(end.yaw_rad - math.radians(350), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    yaws = [sw.sample(4.0 + T * u).yaw_rad for u in np.linspace(0, 0.999, 50)]
    assert min(yaws) >= math.radians(-10) - 1e-9 and max(yaws) <= 1e-9
    _close_refs(sw.sample(4.0 + T + 5.0), HoverTrajectory((3, 1, -1), math.radians(350)).sample(0.0))
    # the peak speed of the blend stays near the requested speed
    v = [np.linalg.norm(sw.sample(4.0 + T * u).vel_ned_m_s) for u in np.linspace(0, 1, 200)]
    assert max(v) < 1.6 * P.BLEND_SPEED_M_S


def test_gain_get_set_validated_and_refused_with_reason():
    cfg = load_config(CONFIG)
    assert P.gain_path("attitude/gamma1") == "attitude.gamma1"
    assert P.get_gain(cfg, "attitude.gamma1") == 2.0
    new = P.set_gain(cfg, "attitude.gamma1", 3)
    assert new.attitude.gamma1 == 3.0 and cfg.attitude.gamma1 == 2.0
    for path, value, text in [("attitude.gamma1", -1, "attitude.gamma1: must be > 0.0, got -1.0"),
                              ("attitude.gamma1", "x", "attitude.gamma1: must be a number"),
                              ("attitude.nope", 1, "attitude.nope: unknown key"),
                              ("position.m", [1, 2], "position.m: must be a list of 3")]:
        with pytest.raises(P.CommandError) as e:
            P.set_gain(cfg, path, value)
        assert text in str(e.value)
    with pytest.raises(P.CommandError, match="only position, attitude gains"):
        P.gain_path("vehicle/mass_kg")


def _state(t=0.0):  # slightly off the hover, moving
    q = np.array([0.999, 0.02, -0.03, 0.01])
    return vehicle_state((0.1, -0.2, -1.9), q / np.linalg.norm(q), (0.1, -0.05, 0.02), (0.05, 0.0, 0.1), t)


def test_rebuilt_cascade_keeps_its_adaptive_state_and_uses_the_new_gain():
    cfg = load_config(CONFIG)
    ref = HoverTrajectory((0.0, 0.0, -2.0)).sample(0.0)
    a = Cascade.from_config(cfg)
    for i in range(200):
        a.update(_state(i * 0.01), ref, 0.01)
    assert a.attitude.K_hat != list(cfg.attitude.K_hat0)  # it adapted
    same = P.rebuild_cascade(a, cfg)
    changed = P.rebuild_cascade(a, P.set_gain(cfg, "attitude.gamma1", 4.0))
    assert changed.attitude.K_hat == a.attitude.K_hat and changed.position.n_hat == a.position.n_hat
    o_a, o_same, o_changed = (c.update(_state(2.0), ref, 0.01) for c in (a, same, changed))
    # the same gains: the very same output as continuing the old controller (state carried over)
    np.testing.assert_array_equal(o_same.torque_frd_nm, o_a.torque_frd_nm)
    np.testing.assert_array_equal(o_same.K_hat, o_a.K_hat)
    # a new gamma1: a different torque from the same state
    assert not np.allclose(o_changed.torque_frd_nm, o_a.torque_frd_nm)


class _SlowPublisher:
    def __init__(self, delay_s):
        self.delay_s = delay_s
        self.got = []

    def put(self, payload, encoding=None):
        time.sleep(self.delay_s)
        self.got.append(json.loads(payload))


def test_outbox_never_blocks_the_caller_and_drops_oldest_when_full():
    from offboard.bus.zenoh_bus import Outbox

    pub = _SlowPublisher(0.02)
    ob = Outbox({"state": pub}, size=8)
    try:
        t0 = time.perf_counter()
        worst = 0.0
        for i in range(200):
            t = time.perf_counter()
            ob.offer("state", {"i": i})
            worst = max(worst, time.perf_counter() - t)
        elapsed = time.perf_counter() - t0
    finally:
        ob.close(timeout_s=2.0)
    assert elapsed < 0.1 and worst < 0.01  # 200 offers against a 20 ms sink: no waiting
    assert ob.dropped > 150 and ob.published + ob.dropped == 200
    got = [g["i"] for g in pub.got]
    assert got == sorted(got) and got[-1] == 199  # the newest survive, in order


def test_mission_operator_hold_and_land_in_flight_only():

    veh = ScriptedVehicle()
    m, acts = run_mission(veh, duration=30.0,
                          inject=lambda now, m: {"operator": "hold"} if m.phase == Phase.FLY and now > 9.0 else {})
    assert acts[-1].exit_code == 0 and acts[-1].reason == "holding" and veh.mode == "HOLD"
    hold = [a for a in acts if a.phase == Phase.HOLD]
    assert hold and all(np.allclose(a.reference.vel_ned_m_s, 0.0) for a in hold)  # a point, not the moving reference
    veh = ScriptedVehicle()
    m, acts = run_mission(veh, duration=3.0, inject=lambda now, m: {"operator": "land"} if now < 0.5 else {})
    assert Phase.FLY in [p for _, p in m.history]  # pre-flight: ignored (the bus replies "refused")
    veh = ScriptedVehicle()
    m, acts = run_mission(veh, duration=30.0,
                          inject=lambda now, m: {"operator": "land"} if m.phase == Phase.TAKEOFF and now > 8.0 else {})
    assert Phase.FLY not in [p for _, p in m.history] and acts[-1].reason == "landed" and veh.mode == "LAND"


# =========================================================================================
# Over loopback
# =========================================================================================

@pytest.fixture
def client(router):
    from offboard.bus.zenoh_bus import BusClient

    c = BusClient(connect=[router])
    try:
        yield c
    finally:
        c.close()


def _popen(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, **kw)


class _Collector:
    """Drains subscribers into lists (the test's own loop, no callbacks)."""

    def __init__(self, client, *keys):
        from offboard.bus.zenoh_bus import loads

        self.loads = loads
        self.subs = [client.subscribe(k, 65536) for k in keys]
        self.msgs: dict[str, list] = {}

    def drain(self):
        for s in self.subs:
            while (x := s.try_recv()) is not None:
                self.msgs.setdefault(str(x.key_expr), []).append(self.loads(x))

    def wait(self, pred, timeout_s, proc=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.drain()
            if pred():
                return True
            if proc is not None and proc.poll() is not None:
                return False
            time.sleep(0.01)
        return False

    def last(self, key):
        return (self.msgs.get(key) or [None])[-1]


@pytest.mark.network
def test_flight_on_the_bus_state_control_goto_gains_land(router, client, tmp_path):
    from offboard.flight.logio import read_csv

    col = _Collector(client, "fleet/v1/**", "sim/1/truth")
    out = tmp_path / "demo"
    p = _popen("offboard", "demo", "--zenoh", router, "--duration", "40", "--json", "--out", str(out), *SHORT,
               "--set", "bus.state_rate_hz=25", "--set", "bus.control_rate_hz=50",
               # the 20 deg yaw of the go-to takes the attitude error beyond SHORT's 0.05 for a moment
               "--set", "acceptance.att_err_max_settled_max=0.2")
    try:
        assert col.wait(lambda: (col.last("fleet/v1/control") or {}).get("phase") == "FLY", 40, p), p.poll()
        # gains: read, set, refuse a bad one with its reason, read back
        (ok, key, v), = client.get("fleet/v1/gains/attitude/gamma1")
        assert ok and key == "fleet/v1/gains/attitude/gamma1" and v["value"] == 2.0
        (ok, _, v), = client.get("fleet/v1/gains/attitude/gamma1", 3.0)
        assert ok and v["key"] == "attitude.gamma1" and v["value"] == 3.0
        tick_set = v["tick"]
        (ok, _, err), = client.get("fleet/v1/gains/attitude/gamma1", -1)
        assert not ok and err == "attitude.gamma1: must be > 0.0, got -1.0"
        (ok, _, err), = client.get("fleet/v1/gains/vehicle/mass_kg", 2)
        assert not ok and "only position, attitude gains" in err
        (ok, _, v), = client.get("fleet/v1/gains")
        assert ok and v["value"]["attitude"]["gamma1"] == 3.0 and "m" in v["value"]["position"]
        (ok, _, err), = client.get("fleet/v1/arm")
        assert not ok and "bus.allow_arm is false" in err
        # go-to: the vehicle's ground truth gets there
        target = np.array([1.0, 0.5, -1.5])
        client.put("fleet/v1/cmd/trajectory", {"type": "goto", "pos_ned_m": target.tolist(), "yaw_deg": 20})
        client.put("fleet/v1/cmd/trajectory", {"type": "goto", "pos_ned_m": [1, 2]})
        assert col.wait(lambda: len(col.msgs.get("fleet/v1/cmd/ack", [])) >= 2, 5, p)
        acks = col.msgs["fleet/v1/cmd/ack"]
        assert acks[0]["ok"] and "goto [1.0, 0.5, -1.5]" in acks[0]["text"]
        assert not acks[1]["ok"] and "pos_ned_m: must be a list of 3, got 2" in acks[1]["text"]

        def there():
            tr = col.last("sim/1/truth")
            return tr is not None and np.linalg.norm(np.array(tr["pos_ned_m"]) - target) < 0.2 \
                and np.linalg.norm(tr["vel_ned_m_s"]) < 0.1
        assert col.wait(there, 20, p), col.last("sim/1/truth")
        t_there = time.monotonic()
        col.wait(lambda: time.monotonic() - t_there > 1.0, 2)
        errs = [np.linalg.norm(np.array(m["pos_ned_m"]) - target) for m in col.msgs["sim/1/truth"][-40:]]
        assert max(errs) < 0.2  # and stays there
        # land through the mission: the reply says what was done
        (ok, _, v), = client.get("fleet/v1/land")
        assert ok and v["accepted"] and v["phase_before"] == "FLY" and v["phase"] == "LAND"
        rc, stdout, err = finish(p, 40)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    fig = json.loads(stdout)
    assert rc == 0, (err[-2000:], {k: fig.get(k) for k in ("accepted", "pos_rmse_settled_m", "att_err_max_settled")})
    assert fig["exit_reason"] == "landed"
    col.drain()
    assert col.last("fleet/v1/status")["done"] and col.last("fleet/v1/status")["exit_reason"] == "landed"
    assert col.last("fleet/v1/status")["bus"]["dropped"] == 0
    # state at the configured rate (25 Hz of a 100 Hz loop), on the controller's clock
    st = [m for m in col.msgs["fleet/v1/state"]]
    t = np.array([m["t"] for m in st])
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert abs(rate - 25.0) < 0.2 * 25.0, rate
    assert st[0]["schema"] == 1 and len(st[0]["q_wxyz"]) == 4 and "armed" in st[0] and "mode" in st[0]
    # control internals: number for number those of flight.csv for the same ticks
    csv = read_csv(out / "flight.csv")
    row = {int(k): i for i, k in enumerate(csv["tick"])}
    ctrl = col.msgs["fleet/v1/control"]
    assert len(ctrl) > 200
    for m in ctrl:
        i = row[m["tick"]]
        for key, col_name in [("e_pos", "e_pos"), ("e_att", "e_att"), ("s", "s"), ("K_hat", "K_hat"),
                              ("n_hat", "n_hat"), ("d_hat", "d_hat"), ("torque_frd_nm", "torque")]:
            assert m[key] == csv[col_name][i].tolist(), (key, m["tick"])
        assert m["thrust_n"] == csv["thrust_n"][i]
        assert m["saturated"] == bool(csv["saturated"][i])
    # the gain change kept the adaptive state: no jump of K_hat back to K_hat0 at the change
    before = [m for m in ctrl if m["tick"] < tick_set][-1]
    after = [m for m in ctrl if m["tick"] > tick_set][0]
    assert np.allclose(before["K_hat"], after["K_hat"], atol=0.05)


def _fly_cmd(port, *extra):
    return ("offboard", "fly", "--url", f"udpin://127.0.0.1:{port}", "--config", CONFIG, *SHORT, "--json",
            "--set", "controller.rate_hz=100", *extra)


@pytest.mark.network
def test_slow_subscriber_does_not_stall_the_loop_and_lost_ground_station_lands(router, tmp_path):
    """Two flights on two vehicles: without the bus, and with the bus at the loop rate while a
    subscriber in another session sleeps 20 ms in its handler; the ground station's token then
    goes away and the controller lands (bus.on_ground_station_lost=land)."""
    from offboard.bus.zenoh_bus import BusClient
    from offboard.cli.flight_run import start_vehicle, stop_vehicle, vehicle_command
    from offboard.process.children import free_udp_port

    results = {}
    for name in ("without", "with"):
        port = free_udp_port()
        proc, _ = start_vehicle(vehicle_command(port, "px4", CONFIG, tmp_path / name))
        slow = gcs = None
        handled = []
        try:
            if name == "without":
                p = _popen(*_fly_cmd(port, "--duration", "4"))
            else:
                slow = BusClient(connect=[router])
                slow.subscribe_callback("fleet/v7/**", lambda s: (handled.append(1), time.sleep(0.02)))
                gcs = BusClient(connect=[router])
                tok = gcs.token("fleet/v7/gcs/test-station")
                watch = gcs.subscribe("fleet/v7/status", 64)
                p = _popen(*_fly_cmd(port, "--duration", "60", "--zenoh", router, "--set", "bus.namespace=fleet/v7",
                                     "--set", "bus.state_rate_hz=100", "--set", "bus.control_rate_hz=100",
                                     "--set", "bus.on_ground_station_lost=land"))
                from offboard.bus.zenoh_bus import loads
                deadline = time.monotonic() + 40
                seen_fly = None
                while time.monotonic() < deadline and p.poll() is None:
                    s = watch.try_recv()
                    if s is None:
                        time.sleep(0.02)
                    elif loads(s)["phase"] == "FLY":
                        assert loads(s)["ground_station"] == "alive"
                        seen_fly = seen_fly or time.monotonic()
                    if seen_fly and time.monotonic() - seen_fly > 4.0:
                        break
                assert seen_fly, p.poll()
                tok.undeclare()  # the ground station goes away
            rc, out, err = finish(p, 60)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
            for c in (slow, gcs):
                if c is not None:
                    c.close()
            stop_vehicle(proc)
        assert rc == 0, err[-2000:]
        results[name] = json.loads(out)
        if name == "with":
            assert "ground station lost" in err and results[name]["exit_reason"] == "landed"
            assert len(handled) > 20
    lw, lo = results["with"]["loop"], results["without"]["loop"]
    # loosely (timing floors are benchmarked, not asserted; other work shares the two cores): the
    # loop kept its rate; a loop waiting on the 20 ms handler would miss most of its deadlines
    assert lw["missed_deadlines"] <= 0.05 * lw["cycles"], (lw, lo)
    assert lw["overruns"] <= 0.05 * lw["cycles"]
    assert lw["cycles"] > 1000
    print(f"\nmissed/cycles/jitter p99 ms: without bus {lo['missed_deadlines']}/{lo['cycles']}/{lo['jitter_p99_ms']:.2f}, "
          f"with bus and a slow subscriber {lw['missed_deadlines']}/{lw['cycles']}/{lw['jitter_p99_ms']:.2f}")


@pytest.mark.network
def test_sim_vehicle_ground_truth_and_clean_exit_even_after_the_router_went_away():
    import socket

    from conftest import free_tcp_endpoint
    from offboard.bus.zenoh_bus import BusClient, open_router

    ep = free_tcp_endpoint()
    r = open_router([ep])
    client = BusClient(connect=[ep])
    col = _Collector(client, "sim/4/**")
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where its MAVLink goes (unread)
    sink.bind(("127.0.0.1", 0))
    p = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--sysid", "4", "--url",
                          f"udpout:127.0.0.1:{sink.getsockname()[1]}", "--set", "sim.initial.rpy_deg=[0,0,0]",
                          "--set", "sim.initial.pos_ned_m=[1,2,0]", "--zenoh", ep],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert col.wait(lambda: len(col.msgs.get("sim/4/truth", [])) >= 60, 20, p)
        client.close()
        r.close()  # the router goes away under the vehicle: it keeps flying and still exits cleanly
        time.sleep(1.0)
        assert p.poll() is None
        p.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        rc, _, err = finish(p, 10)
        assert time.monotonic() - t0 < 5.0
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
        sink.close()
        client.close()
        r.close()
    assert rc == 0, err
    tr = col.msgs["sim/4/truth"]
    t = np.array([m["t"] for m in tr])
    assert np.allclose(np.diff(t), 0.02)  # every truth record, 50 Hz of simulated time
    assert tr[0]["on_ground"] and np.allclose(tr[0]["pos_ned_m"], [1, 2, 0], atol=1e-3) and len(tr[0]["rotor_rad_s"]) == 4
    info = col.msgs["sim/4/info"]
    assert info[0]["type"] == "start" and info[0]["sysid"] == 4
    # the plant's true parameters (the paper's variations act on the plant only) and disturbances
    m = np.array([x["mass_kg"] for x in tr])
    assert np.all(np.isfinite(m)) and len(tr[0]["inertia_kg_m2"]) == 3 and len(tr[0]["force_disturbance_ned_n"]) == 3
    assert info[0]["config"]["vehicle"]["mass_kg"] > 0


@pytest.mark.network
def test_watch_prints_rates_and_latest_values(router, client):
    stop = threading.Event()

    def talk():
        i = 0
        while not stop.is_set():
            client.put("fleet/v9/state", {"schema": 1, "i": i})
            i += 1
            time.sleep(0.05)
    tok = client.token("fleet/v9/alive")
    th = threading.Thread(target=talk)
    th.start()
    try:
        rc, out, err = finish(_popen("offboard", "watch", "fleet/**", "--zenoh", router, "--duration", "3",
                                      "--json"), 20)
    finally:
        stop.set()
        th.join()
    assert rc == 0, err
    res = json.loads(out)
    k = res["keys"]["fleet/v9/state"]
    assert k["count"] > 20 and 10 < k["rate_hz"] < 30 and k["last"]["schema"] == 1
    assert res["alive"] == ["fleet/v9/alive"]
    del tok


@pytest.mark.network
def test_nothing_listening_is_one_line_exit_2():
    from offboard.process.children import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    rc, out, err = finish(_popen("offboard", "watch", "--zenoh", ep, "--duration", "1"), 20)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert err.startswith(f"offboard: error: zenoh: cannot open a client session ({ep}): Unable to connect")
    assert ".rs:" not in err


@pytest.mark.network
def test_fleet_of_three(tmp_path):
    rc, out, err = finish(_popen("offboard", "fleet", "--vehicles", "3", "--duration", "15", "--json",
                                  "--out", str(tmp_path)), 150)
    assert rc == 0, (err[-3000:], out[-3000:])
    res = json.loads(out)
    rows = res["vehicles"]
    assert [r["vehicle"] for r in rows] == [1, 2, 3] and res["all_ok"]
    for r in rows:
        assert r["exit_code"] == 0 and r["exit_reason"] == "landed" and r["accepted"]
        assert r["pos_rmse_settled_m"] < 0.05 and r["cycles"] > 1500
    print("\n" + "\n".join(f"v{r['vehicle']}: rmse {r['pos_rmse_settled_m']:.4f} m, missed {r['missed_deadlines']}"
                           f"/{r['cycles']}, p99 {r['jitter_p99_ms']:.2f} ms" for r in rows))


def test_mission_operator_arm_only_when_asked():

    from offboard.flight.params import MissionParams

    p = MissionParams(arm=False, command_retries=1, command_timeout_s=0.5)
    veh = ScriptedVehicle()
    m, acts = run_mission(veh, p, inject=lambda now, m: {"operator": "arm"} if 1.2 < now < 1.3 else {})
    assert acts[-1].exit_code == 0 and acts[-1].reason == "landed"
    arm = [c for c in veh.commands if c[1] == 400]
    assert arm[0][0] >= 1.2 and arm[0][2][0] == 1.0  # armed on the operator's request, not before
