"""A lossy UDP link for tests and experiments: ``offboard relay``.

    offboard relay --listen HOST:PORT --to HOST:PORT [--drop P] [--dup P] [--reorder P]
                   [--delay-ms D] [--jitter-ms J] [--cut-at S --cut-for S] [--seed N]
                   [--duration S] [--json]

Datagrams that arrive on ``--listen`` go to ``--to``; what ``--to`` answers (to the relay's
own sending port) goes back to the last address heard on ``--listen``. Both directions get
the same impairments, each direction from its own seeded random stream
(``numpy.random.default_rng([seed, direction])``), so a run is reproducible for a given
sequence of datagrams:

- ``--drop P``: each datagram is lost with probability P;
- ``--dup P``: a datagram that is not lost is sent twice with probability P;
- ``--reorder P``: a datagram is held back with probability P and sent right after the next
  one (an adjacent swap);
- ``--delay-ms D --jitter-ms J``: each datagram is sent D + U(0, J) ms after it arrived;
- ``--cut-at S --cut-for S``: nothing passes, either way, from S to S + cut-for seconds after
  the relay started.

Binds to loopback unless told otherwise (``--listen 0.0.0.0:PORT``). Prints
``READY {json}`` once listening and, at the end (SIGINT/SIGTERM or ``--duration``), one line
of counters (JSON with ``--json``). :class:`Channel` is the sans-I/O core (one direction;
time comes in as ``now``), :class:`Relay` the sockets around two of them.
"""

from __future__ import annotations

import heapq
import math
import select
import socket
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable, Optional

import numpy as np

Mutate = Callable[[bytes, str], Optional[bytes]]  # (datagram, "up" | "down") -> datagram or None (drop)


class RelayError(ValueError):
    """A bad relay argument or an address that cannot be bound (one line)."""


@dataclass(frozen=True)
class Impairment:
    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    cut_at_s: Optional[float] = None  # since the relay started
    cut_for_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "dup", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise RelayError(f"--{name} {v}: a probability in 0..1")
        for name, flag in (("delay_s", "--delay-ms"), ("jitter_s", "--jitter-ms"), ("cut_for_s", "--cut-for")):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 3600.0):
                raise RelayError(f"{flag}: must be finite and >= 0")
        if self.cut_at_s is not None and not (math.isfinite(self.cut_at_s) and self.cut_at_s >= 0.0):
            raise RelayError("--cut-at: must be finite and >= 0")
        if self.cut_for_s > 0.0 and self.cut_at_s is None:
            raise RelayError("--cut-for needs --cut-at")


@dataclass
class ChannelCounters:
    received: int = 0
    dropped: int = 0  # by --drop
    cut: int = 0  # lost in a cut window
    mutated_away: int = 0  # dropped by a mutate hook (tests)
    duplicated: int = 0
    reordered: int = 0  # held back behind the next datagram
    sent: int = 0


class Channel:
    """One direction of the relay (sans-I/O): ``push(now, data)`` what arrived, ``due(now)``
    what must be sent by now. ``t0`` is the relay's start (for the cut window)."""

    def __init__(self, imp: Impairment, rng: np.random.Generator, t0: float = 0.0,
                 mutate: Optional[Mutate] = None, direction: str = "up") -> None:
        self.imp = imp
        self.rng = rng
        self.t0 = t0
        self.mutate = mutate
        self.direction = direction
        self.counters = ChannelCounters()
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._held: Optional[bytes] = None
        self._cuts: list[tuple[float, float]] = []
        if imp.cut_at_s is not None and imp.cut_for_s > 0.0:
            self._cuts.append((t0 + imp.cut_at_s, t0 + imp.cut_at_s + imp.cut_for_s))

    def cut(self, start: float, duration_s: float) -> None:
        """Cut this direction from ``start`` for ``duration_s`` (tests cut at a chosen moment)."""
        self._cuts.append((start, start + duration_s))

    def is_cut(self, now: float) -> bool:
        return any(a <= now < b for a, b in self._cuts)

    def _schedule(self, now: float, data: bytes) -> None:
        imp = self.imp
        t = now + imp.delay_s + (float(self.rng.uniform(0.0, imp.jitter_s)) if imp.jitter_s > 0.0 else 0.0)
        heapq.heappush(self._heap, (t, self._seq, data))
        self._seq += 1

    def push(self, now: float, data: bytes) -> None:
        c = self.counters
        c.received += 1
        imp = self.imp
        # the random draws happen for every datagram, in the same order, whatever the outcome
        u_drop, u_dup, u_reorder = (float(x) for x in self.rng.random(3))
        if self.is_cut(now):
            c.cut += 1
            return
        if u_drop < imp.drop:
            c.dropped += 1
            return
        if self.mutate is not None:
            m = self.mutate(data, self.direction)
            if m is None:
                c.mutated_away += 1
                return
            data = m
        copies = 2 if u_dup < imp.dup else 1
        c.duplicated += copies - 1
        if self._held is None and u_reorder < imp.reorder:
            c.reordered += 1
            self._held = data
            if copies == 2:
                self._schedule(now, data)
            return
        for _ in range(copies):
            self._schedule(now, data)
        if self._held is not None:
            self._schedule(now, self._held)
            self._held = None

    def due(self, now: float) -> list[bytes]:
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        if self._held is not None and self.is_cut(now):
            self._held = None  # a datagram held back is lost in a cut, like the rest
            self.counters.cut += 1
        self.counters.sent += len(out)
        return out

    def next_due(self) -> Optional[float]:
        return self._heap[0][0] if self._heap else None


def parse_hostport(text: str, flag: str) -> tuple[str, int]:
    host, colon, port_text = str(text).rpartition(":")
    if not colon or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise RelayError(f"{flag} {text!r}: expected HOST:PORT (IPv4 or hostname, port 0..65535)")
    if host == "localhost":
        host = "127.0.0.1"
    return host, int(port_text)


class Relay:
    """Two UDP sockets and two :class:`Channel`: ``up`` (listen side -> ``to``) and ``down``.

    ``start()`` runs it in a thread (tests), ``serve(stop)`` in the caller's thread.
    """

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], imp: Impairment = Impairment(),
                 seed: int = 0, clock: Callable[[], float] = time.monotonic,
                 mutate: Optional[Mutate] = None, imp_down: Optional[Impairment] = None) -> None:
        self.clock = clock
        self.to = to
        self.t0 = clock()
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.a.bind(listen)
            self.b.bind((listen[0] if listen[0] != "0.0.0.0" else "0.0.0.0", 0))
        except OSError as exc:
            self.close()
            raise RelayError(f"cannot listen on {listen[0]}:{listen[1]}: {exc.strerror or exc}") from None
        for s in (self.a, self.b):
            s.setblocking(False)
        self.listen_addr = self.a.getsockname()
        self.send_addr = self.b.getsockname()
        self.up = Channel(imp, np.random.default_rng([int(seed), 0]), self.t0, mutate, "up")
        self.down = Channel(imp_down or imp, np.random.default_rng([int(seed), 1]), self.t0, mutate, "down")
        self.peer_a: Optional[tuple[str, int]] = None
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.taps: list[Callable[[str, bytes], None]] = []  # see every datagram that arrives

    def close(self) -> None:
        for s in (self.a, self.b):
            try:
                s.close()
            except OSError:
                pass

    def cut(self, duration_s: float) -> None:
        """Cut both directions from now on for ``duration_s``."""
        now = self.clock()
        self.up.cut(now, duration_s)
        self.down.cut(now, duration_s)

    def _drain(self, sock: socket.socket, chan: Channel, side: str, now: float) -> None:
        for _ in range(1024):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from an earlier send
                return
            if side == "a":
                self.peer_a = addr
            for tap in self.taps:
                tap(chan.direction, data)
            chan.push(now, data)

    def _flush(self, now: float) -> None:
        for data in self.up.due(now):
            try:
                self.b.sendto(data, self.to)
            except OSError:
                pass
        if self.peer_a is not None:
            for data in self.down.due(now):
                try:
                    self.a.sendto(data, self.peer_a)
                except OSError:
                    pass

    def step(self, timeout_s: float) -> None:
        now = self.clock()
        nd = [t for t in (self.up.next_due(), self.down.next_due()) if t is not None]
        wait = min([timeout_s] + [max(t - now, 0.0) for t in nd])
        try:
            r, _, _ = select.select([self.a, self.b], [], [], wait)
        except (InterruptedError, ValueError):
            r = []
        now = self.clock()
        if self.a in r:
            self._drain(self.a, self.up, "a", now)
        if self.b in r:
            self._drain(self.b, self.down, "b", now)
        self._flush(self.clock())

    def serve(self, stop: Callable[[], bool], duration_s: Optional[float] = None) -> None:
        while not stop() and not self._stop.is_set():
            if duration_s is not None and self.clock() - self.t0 >= duration_s:
                return
            self.step(0.02)

    def start(self) -> "Relay":
        self._thread = threading.Thread(target=self.serve, args=(lambda: False,), daemon=True, name="relay")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.close()

    def counters(self) -> dict:
        return {"up": asdict(self.up.counters), "down": asdict(self.down.counters)}


# --- CLI -------------------------------------------------------------------------------------


