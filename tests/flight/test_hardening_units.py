"""Unit tests of the hardening pieces without sockets: SaturationWatch, the vehicle's fault
injection (reboot, weak rotor), and the aggregator across a reboot."""

from __future__ import annotations


import numpy as np
import pytest

from offboard.flight.watches import SaturationWatch
from conftest import REPO


def test_saturation_watch_trips_only_when_sustained():
    w = SaturationWatch(window_s=2.0, fraction_max=0.8)
    # saturated from the start, but not judged before the window is full
    assert all(w.observe(k * 0.01, True) is None for k in range(199))
    assert w.observe(2.0, True) is not None and w.fraction == pytest.approx(1.0)
    w.reset()
    # bursts of 1 s saturated, 0.5 s free: 67 % < 80 %, never trips
    reasons = [w.observe(k * 0.01, (k % 150) < 100) for k in range(1000)]
    assert not any(reasons)
    w.reset()
    got = [w.observe(k * 0.01, k >= 300) for k in range(700)]  # becomes saturated at 3 s
    first = next(i for i, r in enumerate(got) if r)
    assert 300 + 160 <= first <= 300 + 170  # 80 % of a 2 s window: ~1.6 s later
    assert "sustained saturation" in got[first]


@pytest.fixture
def vehicle():
    from offboard.config import load_config
    from sim_bridge.autopilots.vehicle import SimVehicle

    cfg = load_config(REPO / "config" / "default.yaml", ["sim.initial.rpy_deg=[0,0,0]"])
    return SimVehicle(cfg, "px4")


def test_reboot_fault_resets_the_boot_clock_and_mode_keeps_the_process_clock(vehicle):
    from sim_bridge.autopilots.vehicle import Fault

    v = vehicle
    v.faults = [Fault("reboot", 0.5)]
    v.ap.mode = "OFFBOARD"
    v.ap.armed = True
    while v.t < 0.7:
        v.step()
    assert v.t_boot == pytest.approx(v.t - 0.5, abs=2 * v.dt) and v.t_boot < 0.25
    assert v.ap.mode == "HOLD" and v.ap.armed and v.ap.attitude_sp is None
    kinds = [e.kind for e in v.drain_events()]
    assert "reboot" in kinds and "mode" in kinds


def test_motor_fault_caps_one_rotor(vehicle):
    from sim_bridge.autopilots.vehicle import Fault

    v = vehicle
    v.faults = [Fault("motor", 0.0, 2, 0.5)]
    v.ap.armed = True
    v.ap.landed = False
    v.ap.mode = "POSCTL"
    for _ in range(50):
        v.step()
    wmax = v.cfg.vehicle.rotor_speed_max_rad_s
    assert v.rotor_scale.tolist() == [1.0, 1.0, 0.5, 1.0]
    assert v.plant.u[2] <= 0.5 * wmax + 1e-9


def test_aggregator_keeps_the_heartbeat_across_a_reboot():
    from offboard.mavlink import link as L

    tx = L.Codec(1, 1)
    rx = L.Codec()
    agg = L.TelemetryAggregator((1, 1))
    mav = tx.mavlink

    def feed(msg, t):
        for m in rx.parse(tx.pack(msg)):
            agg.update(m, t)

    feed(mav.heartbeat_encode(2, 12, 128 | 1, 6 << 16, 4), 0.0)
    feed(mav.attitude_quaternion_encode(10_000, 1, 0, 0, 0, 0, 0, 0, [0] * 4), 0.1)
    feed(mav.attitude_quaternion_encode(100, 1, 0, 0, 0, 0, 0, 0, [0] * 4), 0.2)  # 9.9 s back
    assert agg.counters.reboots == 1 and agg.armed is True and agg.position is None
    assert np.allclose(agg.attitude.q_wxyz, [1, 0, 0, 0])


@pytest.mark.network
@pytest.mark.parametrize("signed", [False, True])
def test_link_pins_the_autopilot_address_and_counts_a_second_source(signed):
    import socket
    import time

    from offboard.mavlink import link as L
    from offboard.process.children import free_udp_port
    from offboard.mavlink.signing import signing_timestamp

    key = bytes(range(32))
    port = free_udp_port()
    link = L.MavlinkLink(time.monotonic, signing_key=key if signed else None)
    link.open(f"udpin://127.0.0.1:{port}")
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    try:
        real, twin, signed_twin = (L.Codec(1, 1) for _ in range(3))
        if signed:
            real.enable_signing(key, 0, signing_timestamp(time.time()))
            signed_twin.enable_signing(key, 0, signing_timestamp(time.time()))

        def hb(c):
            return c.pack(c.mavlink.heartbeat_encode(2, 12, 1, 0, 3))

        socks[0].sendto(hb(real), ("127.0.0.1", port))
        link.wait_heartbeat(2.0)
        assert link.peer == socks[0].getsockname()
        socks[1].sendto(hb(twin), ("127.0.0.1", port))  # same ids, other address, unsigned
        time.sleep(0.05)
        link.poll()
        assert link.second_source == (0 if signed else 1)
        if signed:
            socks[2].sendto(hb(signed_twin), ("127.0.0.1", port))  # knows the key: a real second vehicle
            time.sleep(0.05)
            link.poll()
            assert link.second_source == 1
        assert link._conn.clients == {socks[0].getsockname()}  # noqa: SLF001 - replies go to the pinned peer only
    finally:
        link.close()
        for s in socks:
            s.close()
