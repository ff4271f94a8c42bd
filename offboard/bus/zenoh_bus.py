"""The Zenoh bus (eclipse-zenoh 1.x): the only module that imports ``zenoh``.

A controller started with ``bus.enabled: true`` (or ``--zenoh ENDPOINT``) publishes its state
and internals and accepts commands under its namespace ``<ns>`` (``bus.namespace``, default
``fleet/v<vehicle sysid>``). Every payload is a JSON object (encoding ``application/json``)
with ``"schema": 1``; vectors are lists in NED / FRD, SI units, quaternions ``[w, x, y, z]``.
``t`` is seconds since the controller's flight began (its local clock, the ``wall`` column
of flight.csv), ``tick`` the loop cycle (the ``tick`` column).

Published
    ``<ns>/state``    at ``bus.state_rate_hz``: tick, t, t_vehicle, pos_ned_m, vel_ned_m_s,
                      q_wxyz, rate_frd_rad_s, armed, mode
    ``<ns>/control``  at ``bus.control_rate_hz``, cycles that ran the cascade: tick, t, phase,
                      valid, ref_pos_ned_m, e_pos, e_vel, e_att, s, K_hat, n_hat, d_hat,
                      q_d_wxyz, thrust_n, thrust_norm, torque_frd_nm, rate_cmd_frd_rad_s,
                      limits {tilt,thrust,n_hat,K_hat,bias,torque}_clamped, saturated
                      (equal, number for number, to the row of flight.csv with that tick)
    ``<ns>/status``   at ``bus.status_rate_hz`` (1 Hz) and once at the end: tick, t, phase,
                      mode, armed, loop {cycles, missed_deadlines, overruns, stale_cycles,
                      commands_sent}, failsafe {active, reason}, ground_station
                      (none|alive|lost), bus {published, dropped, commands}, done, exit_reason
    ``<ns>/cmd/ack``  one per trajectory command: ok, text (what was done or why not), tick
    liveliness token ``<ns>/alive`` while the controller runs
    with ``bus.ros2.enabled`` (``offboard.bus.ros2``): ``nav_msgs/msg/Odometry`` in CDR at the
                      state rate on rmw_zenoh's key ``<domain>/<ros ns>/<topic>/
                      nav_msgs::msg::dds_::Odometry_/<type hash>`` with rmw_zenoh's attachment,
                      and the liveliness tokens ``@ros2_lv/...`` of a node and its publisher

Accepted
    ``<ns>/cmd/trajectory`` (put): ``{"type": "goto", "pos_ned_m": [n, e, d], "yaw_deg": y}``
        or any YAML ``trajectory`` section (``waypoints``, ``circle``, ``hover``, ...), plus
        optional ``blend_s`` / ``speed_m_s``; flown in FLY from the current reference by a
        minimum-jerk blend (``offboard.bus.protocol``)
    ``<ns>/gains/**`` (get): no payload reads (``<ns>/gains`` all gains, ``<ns>/gains/attitude/gamma1``
        one); a JSON value as payload sets it, validated like the YAML loader; the reply is
        ``{"key", "value", "tick"}`` or an error reply with the one-line reason
    ``<ns>/hold``, ``<ns>/land`` (get): through the mission (TAKEOFF/FLY -> HOLD/LAND); the
        reply says what was done or, as an error, why not
    ``<ns>/arm`` (get): refused unless ``bus.allow_arm``
    liveliness ``<ns>/gcs/<name>``: a ground station declares one; when every one that was
        seen is gone, ``bus.on_ground_station_lost`` (continue|hold|land) applies

Threads: Zenoh delivers into bounded channels (ring for commands, FIFO for queries) that the
loop polls without blocking once per cycle; the loop hands messages to an :class:`Outbox`
whose worker thread serialises and publishes them (oldest dropped, and counted, when full),
so a slow subscriber or network never delays a control cycle. Sessions and declarations are
always undeclared and closed (``close`` in ``finally``), else the process can hang at exit.
"""

from __future__ import annotations

import collections
import json
import re
import threading
import time
from typing import Any, Callable, Iterable, Optional

import zenoh

from offboard.bus import protocol as P
from offboard.bus import ros2 as R
from offboard.controllers import OURS

JSON = zenoh.Encoding.APPLICATION_JSON
DROP = zenoh.CongestionControl.DROP


class BusError(Exception):
    """The bus could not be opened (bad endpoint, nothing listening, bad key); one line."""


def zenoh_config(mode: str = "client", connect: Iterable[str] = (), listen: Iterable[str] = (),
                 multicast: bool = False, gossip: bool = False) -> "zenoh.Config":
    """Explicit endpoints; multicast scouting and gossip off unless asked for."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    c.insert_json5("scouting/gossip/enabled", json.dumps(bool(gossip)))
    return c


def open_session(mode: str = "client", connect: Iterable[str] = (), listen: Iterable[str] = (),
                 multicast: bool = False, gossip: bool = False) -> "zenoh.Session":
    connect, listen = list(connect), list(listen)
    try:
        return zenoh.open(zenoh_config(mode, connect, listen, multicast, gossip))
    except (zenoh.ZError, ValueError) as exc:
        where = ", ".join(connect + listen) or "no endpoint"
        raise BusError(f"zenoh: cannot open a {mode} session ({where}): {_one_line(exc)}") from None


def _one_line(exc: BaseException) -> str:
    """Zenoh's message on one line, without its Rust source locations."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", " ".join(str(exc).split()))
    return text if len(text) <= 300 else text[:297] + "..."


def dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"))


def loads(sample_or_reply) -> Any:
    return json.loads(sample_or_reply.payload.to_string())


# =========================================================================================
# Outbox: the publishing thread
# =========================================================================================

class Outbox:
    """A bounded queue drained by one worker thread. ``offer(key, obj)`` never blocks: when
    the queue is full the oldest message is dropped and counted in :attr:`dropped`.
    ``call(fn)`` runs ``fn`` on the worker (query replies), in its own small queue."""

    def __init__(self, publishers: dict, size: int = 256, name: str = "bus-outbox") -> None:
        self._pubs = publishers
        self._msgs: collections.deque = collections.deque()
        self._calls: collections.deque = collections.deque()
        self._size = int(size)
        self._cv = threading.Condition()
        self._stop = False
        self.published = 0
        self.dropped = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def offer(self, key: str, obj: dict) -> None:
        with self._cv:
            if len(self._msgs) >= self._size:
                self._msgs.popleft()
                self.dropped += 1
            self._msgs.append((key, obj))
            self._cv.notify()

    def call(self, fn: Callable[[], None]) -> None:
        with self._cv:
            if len(self._calls) >= self._size:
                self._calls.popleft()
                self.dropped += 1
            self._calls.append(fn)
            self._cv.notify()

    def _work(self) -> None:
        while True:
            with self._cv:
                while not (self._msgs or self._calls or self._stop):
                    self._cv.wait()
                if not (self._msgs or self._calls):
                    return  # stopped and drained
                calls = list(self._calls)
                self._calls.clear()
                msgs = list(self._msgs)
                self._msgs.clear()
            for fn in calls:
                try:
                    fn()
                except Exception:  # noqa: BLE001 - a failed reply must not kill the publisher
                    self.errors += 1
            for key, obj in msgs:
                try:
                    pub = self._pubs[key]
                    if isinstance(pub, Ros2Odometry):
                        pub.publish(obj)  # serialised here, on this thread
                    else:
                        pub.put(dumps(obj), encoding=JSON)
                    self.published += 1
                except Exception:  # noqa: BLE001 - e.g. a session closing under us
                    self.errors += 1

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued (within ``timeout_s``), then stop the worker."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout_s)


class Ros2Odometry:
    """The vehicle state as rmw_zenoh publishes a ``nav_msgs/msg/Odometry``: a publisher on
    the topic's key (reliable, congestion DROP: rmw_zenoh's RELIABLE / KEEP_LAST mapping), the
    liveliness tokens of a node and of its publisher, and each sample's attachment (sequence
    number from 1, wall-clock source timestamp, GID). :meth:`publish` runs on the Outbox's
    worker: conversion to ENU/FLU and CDR happen there, never in the control loop."""

    NODE_ID, ENTITY_ID = 0, 1

    def __init__(self, session, rp, ros_namespace: str) -> None:
        self.encode = R.OdometryEncoder(rp.frame_id, rp.child_frame_id)
        hash_ = rp.type_hash or R.ODOMETRY_TYPE_HASH
        self.topic = R.fully_qualified(ros_namespace, rp.topic)
        self.key = R.topic_keyexpr(rp.domain_id, self.topic, R.ODOMETRY, hash_)
        zid = str(session.zid())
        self.node_token = R.node_token(rp.domain_id, zid, self.NODE_ID, ros_namespace, rp.node_name)
        self.pub_token = R.publisher_token(rp.domain_id, zid, self.NODE_ID, self.ENTITY_ID, ros_namespace,
                                           rp.node_name, self.topic, R.ODOMETRY, hash_, R.qos_keyexpr(depth=rp.depth))
        self.gid = R.gid(self.pub_token)
        self.seq = 0
        self.declarations: list = []
        try:
            self._pub = session.declare_publisher(self.key, congestion_control=DROP,
                                                  reliability=zenoh.Reliability.RELIABLE)
            self.declarations.append(self._pub)
            for tok in (self.node_token, self.pub_token):
                self.declarations.append(session.liveliness().declare_token(tok))
        except Exception:
            _undeclare(reversed(self.declarations))
            raise

    def publish(self, state) -> None:
        payload = self.encode(state)
        self.seq += 1
        self._pub.put(payload, attachment=R.attachment(self.seq, time.time_ns(), self.gid))


def _declare_publishers(session, ns: str, names: Iterable[str]) -> dict:
    return {n: session.declare_publisher(f"{ns}/{n}", encoding=JSON, congestion_control=DROP) for n in names}


def _undeclare(objs: Iterable) -> None:
    for o in objs:
        try:
            o.undeclare()
        except Exception:  # noqa: BLE001 - closing: keep going
            pass


def _close(session) -> None:
    try:
        session.close()
    except Exception:  # noqa: BLE001
        pass


# =========================================================================================
# The controller's bus
# =========================================================================================

class FlightBus:
    """What ``offboard.flight.mavlink_flight`` calls once per cycle (all non-blocking):

    - :meth:`wrap` the mission's trajectory (so commands can switch it);
    - :meth:`poll` before the mission step: applies trajectory commands and gain changes
      (a new controller, returned; abc_aftsmc's gains only) and returns an operator request for the Observation;
    - :meth:`acted` after the mission step: replies to hold/land/arm with what happened;
    - :meth:`cycle` after the cycle is logged: state/control/status, decimated by tick.
    """

    OPS = ("hold", "land", "arm")

    def __init__(self, params, namespace: str, rate_hz: float, log: Callable[[str], None] = lambda s: None) -> None:
        self.p = params
        self.ns = namespace.strip("/")
        self.log = log
        self._div_state = max(1, round(rate_hz / params.state_rate_hz))
        self._div_ctrl = max(1, round(rate_hz / params.control_rate_hz))
        self._status_every_s = 1.0 / params.status_rate_hz
        self._buckets = {"state": -1, "control": -1}
        self._last_status = -1e9
        self._decl: list = []
        self._pending_ops: list[tuple[str, Any]] = []
        self._gcs_alive: set[str] = set()
        self._gcs_seen = False
        self.gcs_lost = False
        self._gcs_action_sent = False
        self.commands = 0
        self.traj: Optional[P.SwitchableTrajectory] = None
        self.outbox: Optional[Outbox] = None
        self.ros2: Optional[Ros2Odometry] = None
        ros_ns = ros2_namespace(params.ros2, self.ns) if params.ros2.enabled else None  # before opening
        self.session = open_session(params.mode, params.endpoints.connect, params.endpoints.listen,
                                    params.multicast_scouting, params.gossip)
        try:
            s, ns = self.session, self.ns
            pubs = _declare_publishers(s, ns, ("state", "control", "status", "cmd/ack"))
            self._decl += list(pubs.values())
            self._traj_sub = s.declare_subscriber(f"{ns}/cmd/trajectory", zenoh.handlers.RingChannel(8))
            self._gains_q = s.declare_queryable(f"{ns}/gains/**", zenoh.handlers.FifoChannel(16))
            self._op_q = {op: s.declare_queryable(f"{ns}/{op}", zenoh.handlers.FifoChannel(4)) for op in self.OPS}
            self._gcs_sub = s.liveliness().declare_subscriber(f"{ns}/gcs/**", zenoh.handlers.FifoChannel(64),
                                                              history=True)
            self._token = s.liveliness().declare_token(f"{ns}/alive")
            self._decl += [self._traj_sub, self._gains_q, *self._op_q.values(), self._gcs_sub, self._token]
            if params.ros2.enabled:
                self.ros2 = Ros2Odometry(s, params.ros2, ros_ns)
                self._decl += self.ros2.declarations
                pubs["ros2/odom"] = self.ros2
            self.outbox = Outbox(pubs, params.queue_size)
        except (zenoh.ZError, ValueError) as exc:
            self.close()
            raise BusError(f"zenoh: namespace {namespace!r}: {_one_line(exc)}") from None
        log(f"bus: {params.mode} on {', '.join(params.endpoints.connect + params.endpoints.listen)}, "
            f"namespace {self.ns}")
        if self.ros2 is not None:
            log(f"bus: ROS 2 (rmw_zenoh) {R.ODOMETRY} {self.ros2.topic} on {self.ros2.key} "
                f"({self.ros2.encode.backend} CDR)")

    # --- hooks ----------------------------------------------------------------------------------

    def wrap(self, trajectory):
        self.traj = P.SwitchableTrajectory(trajectory)
        return self.traj

    def poll(self, k: int, mission, controller, state) -> tuple[Any, Optional[str]]:
        """(controller, operator request) for this cycle; never blocks."""
        from offboard.core.mission_types import Phase

        while (sample := self._traj_sub.try_recv()) is not None:
            self.commands += 1
            self._trajectory_command(k, sample, mission, state, Phase)
        while (query := self._gains_q.try_recv()) is not None:
            self.commands += 1
            controller = self._gains(k, query, controller)
        operator = None
        for op, q in self._op_q.items():
            while (query := q.try_recv()) is not None:
                self.commands += 1
                if op == "arm" and not self.p.allow_arm:
                    self._reply_err(query, "arm: refused, arming over the bus is off (bus.allow_arm is false)")
                    continue
                self._pending_ops.append((op, query))
                operator = operator or op
        while (sample := self._gcs_sub.try_recv()) is not None:
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                self._gcs_alive.add(key)
                self._gcs_seen = True
                self.gcs_lost = False
                self._gcs_action_sent = False
            else:
                self._gcs_alive.discard(key)
                if self._gcs_seen and not self._gcs_alive:
                    self.gcs_lost = True
                    self.log(f"bus: ground station lost ({key}); on_ground_station_lost: "
                             f"{self.p.on_ground_station_lost}")
        if self.gcs_lost and not self._gcs_action_sent and self.p.on_ground_station_lost != "continue":
            if mission.phase in (Phase.TAKEOFF, Phase.FLY):
                operator = operator or self.p.on_ground_station_lost
                self._gcs_action_sent = True
        self._phase_before = mission.phase
        return controller, operator

    def acted(self, k: int, act) -> None:
        if not self._pending_ops:
            return
        before, after = self._phase_before.value, act.phase.value
        for op, query in self._pending_ops:
            if op == "arm":
                self._reply(query, {"request": op, "accepted": True, "phase": after, "tick": k,
                                    "text": "arming allowed: the mission arms the vehicle in ARM"})
            elif after != before and after in ("HOLD", "LAND", "DISARM", "DONE"):
                self._reply(query, {"request": op, "accepted": True, "phase_before": before, "phase": after,
                                    "tick": k, "text": f"{op}: {before} -> {after}"})
                self.log(f"bus: {op} requested: {before} -> {after}")
            else:
                self._reply_err(query, f"{op}: refused in phase {before} (only in TAKEOFF or FLY)")
        self._pending_ops = []

    def cycle(self, k: int, t_s: float, state, armed, mode, act, out, mission, stats, missed: int) -> None:
        ob = self.outbox
        if state is not None and k // self._div_state != self._buckets["state"]:
            self._buckets["state"] = k // self._div_state
            ob.offer("state", P.state_message(k, t_s, state, armed, mode))
            if self.ros2 is not None:
                ob.offer("ros2/odom", state)  # converted and serialised on the worker
        if out is not None and k // self._div_ctrl != self._buckets["control"]:
            self._buckets["control"] = k // self._div_ctrl
            ob.offer("control", P.control_message(k, t_s, act.phase.value, out, act.reference))
        if t_s - self._last_status >= self._status_every_s:
            self._last_status = t_s
            ob.offer("status", self._status(k, t_s, act.phase.value, armed, mode, mission, stats, missed))

    def finish(self, k: int, t_s: float, phase: str, armed, mode, mission, stats, missed: int, code: int,
               reason: str) -> None:
        st = self._status(k, t_s, phase, armed, mode, mission, stats, missed)
        st.update(done=True, exit_code=code, exit_reason=reason)
        self.outbox.offer("status", st)

    def _status(self, k, t_s, phase, armed, mode, mission, stats, missed) -> dict:
        fs = phase == "FAILSAFE"
        gcs = "lost" if self.gcs_lost else ("alive" if self._gcs_alive else "none")
        ob = self.outbox
        return {"schema": P.SCHEMA, "tick": k, "t": t_s, "phase": phase, "mode": mode, "armed": armed,
                "loop": {"cycles": stats.cycles, "missed_deadlines": missed, "overruns": stats.overruns,
                         "stale_cycles": stats.stale_cycles, "commands_sent": stats.sent},
                "failsafe": {"active": fs, "reason": mission.reason if fs else None},
                "ground_station": gcs,
                "bus": {"published": ob.published, "dropped": ob.dropped, "commands": self.commands},
                "done": False}

    # --- commands -------------------------------------------------------------------------------

    def _ack(self, k: int, ok: bool, text: str) -> None:
        self.outbox.offer("cmd/ack", {"schema": P.SCHEMA, "cmd": "trajectory", "ok": ok, "text": text, "tick": k})
        self.log(f"bus: trajectory command {'applied' if ok else 'refused'}: {text}")

    def _trajectory_command(self, k, sample, mission, state, Phase) -> None:
        try:
            payload = loads(sample)
        except (ValueError, UnicodeDecodeError):
            return self._ack(k, False, "cmd/trajectory: not a JSON object")
        try:
            cmd = P.parse_trajectory_command(payload)
        except P.CommandError as exc:
            return self._ack(k, False, str(exc))
        if mission.phase != Phase.FLY or state is None or mission.fly_epoch_vehicle_s is None or self.traj is None:
            return self._ack(k, False, f"{cmd.description}: refused in phase {mission.phase.value} (only in FLY)")
        t_now = max(state.t_s - mission.fly_epoch_vehicle_s, 0.0)
        blend = self.traj.switch(t_now, cmd)
        self._ack(k, True, f"{cmd.description}: blending over {blend:.2f} s from t = {t_now:.2f} s")

    def _gains(self, k, query, controller):
        key = str(query.key_expr)
        prefix = f"{self.ns}/gains"
        suffix = key[len(prefix):].strip("/") if key.startswith(prefix) else ""
        payload = query.payload
        if controller.name != OURS:
            self._reply_err(query, f"{key}: the gains over the bus are abc_aftsmc's; this flight flies "
                                   f"{controller.name} (controller.law)")
            return controller
        if "*" in suffix and suffix != "**":
            self._reply_err(query, f"{key}: ask for one gain ({prefix}/attitude/gamma1) or all ({prefix})")
            return controller
        if not suffix or suffix == "**":
            if payload is not None:
                self._reply_err(query, f"{key}: set one gain at a time (e.g. {prefix}/attitude/gamma1)")
                return controller
            gains = P.gains_of(controller)
            value = {s: P.get_gain(gains, s) for s in P.GAIN_SECTIONS}
            self._reply(query, {"key": "", "value": value, "tick": k}, key=prefix)
            return controller
        try:
            dotted = P.gain_path(suffix)
            if payload is None:
                self._reply(query, {"key": dotted, "value": P.get_gain(P.gains_of(controller), dotted), "tick": k}, key=key)
                return controller
            try:
                value = json.loads(payload.to_string())
            except (ValueError, UnicodeDecodeError):
                raise P.CommandError(f"{dotted}: the value is not JSON") from None
            new_gains = P.set_gain(P.gains_of(controller), dotted, value)
        except P.CommandError as exc:
            self._reply_err(query, str(exc))
            return controller
        controller = P.rebuild_cascade(controller, new_gains)
        applied = P.get_gain(new_gains, dotted)
        self.log(f"bus: gain {dotted} = {applied}")
        self._reply(query, {"key": dotted, "value": applied, "tick": k}, key=key)
        return controller

    def _reply(self, query, obj: dict, key: Optional[str] = None) -> None:
        k = key or str(query.key_expr)
        obj = {"schema": P.SCHEMA, **obj}

        def send():
            try:
                query.reply(k, dumps(obj), encoding=JSON)
            finally:
                query.drop()
        self.outbox.call(send)

    def _reply_err(self, query, text: str) -> None:
        def send():
            try:
                query.reply_err(text)
            finally:
                query.drop()
        self.outbox.call(send)

    # --- closing ------------------------------------------------------------------------------

    def close(self) -> None:
        """Flush, undeclare, close; never raises, safe to call twice."""
        for _, q in self._pending_ops:
            try:
                q.drop()
            except Exception:  # noqa: BLE001
                pass
        self._pending_ops = []
        if self.outbox is not None:
            self.outbox.close()
            self.outbox = None
        _undeclare(reversed(self._decl))
        self._decl = []
        if self.session is not None:
            _close(self.session)
            self.session = None


def ros2_namespace(rp, bus_namespace: str) -> str:
    """``bus.ros2.namespace``, or ``/`` + the bus namespace (BusError if that is no ROS name)."""
    ns = rp.namespace if rp.namespace is not None else "/" + bus_namespace.strip("/")
    err = R.namespace_error(ns)
    if err:
        raise BusError(f"bus.ros2.namespace: unset, and the bus namespace {bus_namespace!r} {err.split(', got')[0]}"
                       " (set bus.ros2.namespace)")
    return ns


def open_flight_bus(fcfg, vehicle_sysid: int, log: Callable[[str], None]) -> Optional[FlightBus]:
    """The controller's bus if ``bus.enabled``, else None (BusError if it cannot open)."""
    bp = fcfg.bus
    if not bp.enabled:
        return None
    if not (bp.endpoints.connect or bp.endpoints.listen or bp.multicast_scouting):
        raise BusError("bus.enabled: no endpoint (set bus.endpoints.connect, or use --zenoh ENDPOINT)")
    ns = bp.namespace or f"fleet/v{vehicle_sysid}"
    return FlightBus(bp, ns, fcfg.base.controller.rate_hz, log)


# =========================================================================================
# Tools: a small client (watch, fleet, tests, ground stations) and the router
# =========================================================================================

class BusClient:
    """A session for tools: ``get``/``put`` JSON, subscribers on bounded channels, liveliness
    tokens; every declaration is undeclared and the session closed by :meth:`close` (use it
    as a context manager)."""

    def __init__(self, connect: Iterable[str] = (), listen: Iterable[str] = (), mode: str = "client",
                 multicast: bool = False) -> None:
        self.session = open_session(mode, connect, listen, multicast)
        self._decl: list = []

    def __enter__(self) -> "BusClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def put(self, key: str, obj: Any) -> None:
        self.session.put(key, dumps(obj), encoding=JSON)

    def get(self, key: str, payload: Any = None, timeout_s: float = 3.0) -> list[tuple[bool, str, Any]]:
        """[(ok, key, value-or-error-text)] of the replies."""
        kw = {} if payload is None else {"payload": dumps(payload), "encoding": JSON}
        out = []
        for rep in self.session.get(key, timeout=timeout_s, **kw):
            if rep.ok is not None:
                out.append((True, str(rep.ok.key_expr), loads(rep.ok)))
            else:
                out.append((False, key, rep.err.payload.to_string()))
        return out

    def subscribe(self, key: str, size: int = 1024, ring: bool = False):
        """A subscriber whose ``try_recv()`` / ``recv()`` give samples (``loads(s)``: JSON)."""
        h = zenoh.handlers.RingChannel(size) if ring else zenoh.handlers.FifoChannel(size)
        sub = self.session.declare_subscriber(key, h)
        self._decl.append(sub)
        return sub

    def subscribe_callback(self, key: str, fn: Callable[[Any], None]):
        """A callback subscriber (for tests that need one; undeclared by :meth:`close`)."""
        sub = self.session.declare_subscriber(key, fn)
        self._decl.append(sub)
        return sub

    def liveliness_subscribe(self, key: str, size: int = 64):
        sub = self.session.liveliness().declare_subscriber(key, zenoh.handlers.FifoChannel(size), history=True)
        self._decl.append(sub)
        return sub

    def token(self, key: str):
        tok = self.session.liveliness().declare_token(key)
        self._decl.append(tok)
        return tok

    def close(self) -> None:
        _undeclare(reversed(self._decl))
        self._decl = []
        if self.session is not None:
            _close(self.session)
            self.session = None


def is_put(sample) -> bool:
    return sample.kind == zenoh.SampleKind.PUT


def open_router(listen: Iterable[str]) -> "zenoh.Session":
    """A session in router mode listening on ``listen`` (close it with ``.close()``)."""
    return open_session("router", (), listen)


def wait_until(pred: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return pred()
