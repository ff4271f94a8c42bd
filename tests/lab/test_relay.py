"""The lossy relay (offboard.lab.relay): the sans-I/O channel against its configured rates, and
the UDP relay over loopback (bidirectional, cut window honoured)."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from offboard.lab.relay import Channel, Impairment, Relay, RelayError

N = 20000


def _bound(p: float, n: int = N) -> float:
    """5 standard deviations of a binomial proportion: a false alarm once in ~3.5 million runs."""
    return 5.0 * math.sqrt(p * (1.0 - p) / n) + 1e-9


def _run(imp: Impairment, seed: int = 1, n: int = N) -> tuple[Channel, list[bytes]]:
    ch = Channel(imp, np.random.default_rng(seed))
    out: list[bytes] = []
    for i in range(n):
        ch.push(i * 1e-3, i.to_bytes(4, "big"))
        out += ch.due(i * 1e-3)
    out += ch.due(1e9)
    return ch, out


@pytest.mark.parametrize("p", [0.0, 0.1, 0.3, 0.9])
def test_drop_rate_within_statistical_bounds(p):
    ch, out = _run(Impairment(drop=p))
    c = ch.counters
    assert c.received == N and c.dropped + c.sent == N and len(out) == c.sent
    assert abs(c.dropped / N - p) <= _bound(p)
    assert [int.from_bytes(x, "big") for x in out] == sorted(int.from_bytes(x, "big") for x in out)  # order kept


def test_duplicates_and_reordering_within_bounds_and_nothing_invented():
    ch, out = _run(Impairment(drop=0.3, dup=0.2, reorder=0.1))
    c = ch.counters
    kept = N - c.dropped
    assert abs(c.dropped / N - 0.3) <= _bound(0.3)
    assert abs(c.duplicated / kept - 0.2) <= _bound(0.2, kept)
    # a datagram is held only when none is held already: the rate is p / (1 + p) of the kept ones
    assert abs(c.reordered / kept - 0.1 / 1.1) <= _bound(0.1, kept) + 0.01
    assert len(out) == kept + c.duplicated == c.sent
    ids = [int.from_bytes(x, "big") for x in out]
    assert set(ids) <= set(range(N)) and len(set(ids)) == kept
    inversions = sum(1 for a, b in zip(ids, ids[1:]) if b < a)
    assert 0.8 * c.reordered <= inversions <= c.reordered  # each swap is one inversion (a dup may hide one)


def test_same_seed_same_outcome_other_seed_other_outcome():
    imp = Impairment(drop=0.3, dup=0.1, reorder=0.1, jitter_s=0.002)
    a, b, c = _run(imp, 7, 2000)[1], _run(imp, 7, 2000)[1], _run(imp, 8, 2000)[1]
    assert a == b and a != c


def test_delay_and_jitter():
    ch = Channel(Impairment(delay_s=0.05, jitter_s=0.01), np.random.default_rng(3))
    ch.push(0.0, b"x")
    assert ch.due(0.0499) == []
    assert ch.due(0.0601) == [b"x"]


def test_cut_window_drops_everything_inside_and_nothing_outside():
    ch = Channel(Impairment(cut_at_s=1.0, cut_for_s=0.5), np.random.default_rng(0), t0=10.0)
    sent = []
    for i in range(300):
        t = 10.0 + i * 0.01
        ch.push(t, bytes([i % 256]))
        sent += [(t, d) for d in ch.due(t)]
    assert ch.counters.cut == 50
    assert all(not 11.0 <= t < 11.5 for t, _ in sent) and len(sent) == 250


@pytest.mark.parametrize("kw", [dict(drop=-0.1), dict(dup=1.5), dict(reorder=math.nan), dict(delay_s=-1.0),
                                dict(cut_for_s=1.0), dict(cut_at_s=-1.0, cut_for_s=1.0)])
def test_bad_impairments_are_one_line_errors(kw):
    with pytest.raises(RelayError) as e:
        Impairment(**kw)
    assert "\n" not in str(e.value)


@pytest.mark.network
def test_udp_relay_both_ways_and_cut():
    dst = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dst.bind(("127.0.0.1", 0))
    dst.settimeout(1.0)
    relay = Relay(("127.0.0.1", 0), dst.getsockname(), Impairment(), seed=0).start()
    src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    src.settimeout(1.0)
    try:
        assert relay.listen_addr[0] == "127.0.0.1"  # loopback by default
        src.sendto(b"ping", relay.listen_addr)
        data, addr = dst.recvfrom(100)
        assert data == b"ping" and addr == relay.send_addr
        dst.sendto(b"pong", addr)
        assert src.recvfrom(100)[0] == b"pong"
        relay.cut(0.3)
        src.sendto(b"lost", relay.listen_addr)
        with pytest.raises(socket.timeout):
            dst.settimeout(0.2)
            dst.recvfrom(100)
        time.sleep(0.15)
        src.sendto(b"back", relay.listen_addr)
        dst.settimeout(1.0)
        assert dst.recvfrom(100)[0] == b"back"
        c = relay.counters()
        assert c["up"]["cut"] == 1 and c["up"]["sent"] == 2 and c["down"]["sent"] == 1
    finally:
        relay.stop()
        src.close()
        dst.close()


@pytest.mark.parametrize("argv", [
    ["-m", "offboard", "relay", "--listen", "nohost", "--to", "127.0.0.1:5"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:5", "--drop", "1.5"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:5", "--dup", "x"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:5", "--cut-for", "1"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:5", "--cut-at", "1"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "0.0.0.0:5"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:5", "--delay-ms", "-3"],
    ["-m", "offboard", "relay", "--listen", "127.0.0.1:0"],
    ["-m", "offboard", "relay", "--listen", "203.0.113.7:9", "--to", "127.0.0.1:5"],  # not our address
    ["-m", "sim_bridge", "--fault", "reboot"],
    ["-m", "sim_bridge", "--fault", "motor=7:0.5@3"],
    ["-m", "sim_bridge", "--fault", "motor=0:1.5@3"],
    ["-m", "sim_bridge", "--fault", "explode@3"],
])
def test_cli_errors_are_one_line_exit_2(argv):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "error" in p.stderr, p.stderr
