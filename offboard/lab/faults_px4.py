"""The link-loss fault scenarios against PX4's own firmware: ``offboard faults --px4-sitl``.

Each scenario of :data:`offboard.lab.faults.LINK_SCENARIOS` runs as with the bundled vehicle
(``offboard fly`` as a subprocess, the lossy relay in between, one fault), but the vehicle is
a fresh PX4 SITL (``../shared/sitl/px4``, SIH physics; :class:`offboard.lab.sitl.Px4Sitl`, an
instance of ``$OFFBOARD_SITL_INSTANCES``), started per scenario and always stopped:

1. PX4 starts and sends its offboard link to UDP 127.0.0.1:14540+N.
2. Over a direct link (sysid 253) the parameters are set: ``EKF2_GYR_NOISE`` 0.1 and
   ``EKF2_ACC_NOISE`` 1.0 (SIH's IMU noise, tools/px4_sih/README.md) and any of ``--px4-param
   NAME=VALUE`` (e.g. ``COM_OBL_RC_ACT=4``); then PX4 is waited for until its SYS_STATUS says
   the pre-arm checks pass (``MAV_SYS_STATUS_PREARM_CHECK`` healthy, for 1 s).
3. The relay takes over 14540+N; the controller flies ``config/px4-sih.yaml`` with the
   scenario's short hover (1 m above the start) and ``--realtime 20`` (two shared cores).
4. The vehicle's end state is its last HEARTBEAT (armed, mode) and EXTENDED_SYS_STATE (on
   the ground), tapped off the relay before impairments; PX4's console log is kept in the
   scenario's folder (``sitl/px4.log``).

What PX4 does on these faults, with its defaults on this SITL (COM_OF_LOSS_T 1 s,
COM_OBL_RC_ACT 0 and no manual control, so its fallback chain ends in RTL): see
the fault table of docs/security.md; the bundled PX4 flavour follows the same chain (sim_bridge.autopilots.px4).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Mapping, Optional

from offboard.lab.faults import REPO, Outcome, _HeartbeatTap, _Procs
from offboard.lab.sitl_ready import PX4_RIG_PARAMS

RIG_PARAMS: dict[str, float] = dict(PX4_RIG_PARAMS)
PX4_CONFIG = str(REPO / "config" / "px4-sih.yaml")


class Px4NotReady(RuntimeError):
    """PX4 never passed its pre-arm checks (one line)."""


def parse_params(items) -> dict[str, float]:
    """``NAME=VALUE`` strings -> {name: value}; ValueError for a bad one."""
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--px4-param {item!r}: expected NAME=VALUE")
        out[name.strip().upper()] = float(value)
    return out


def prepare_px4(url: str, params: Mapping[str, float], timeout_s: float = 60.0) -> dict:
    """Set ``params`` over a direct link, then wait until PX4 can arm (the readiness wait of
    the demos, ``offboard.lab.sitl_ready.wait_px4_ready``); {"params": {name: echoed value},
    "ready_s": seconds}. :class:`Px4NotReady` otherwise."""
    from offboard.lab.sitl_ready import NotReady, wait_px4_ready

    try:
        r = wait_px4_ready(url, timeout_s, params=dict(params))
    except NotReady as exc:
        raise Px4NotReady(str(exc)) from None
    return {"params": r.params, "ready_s": r.ready_s}


class Px4SitlVehicle:
    """A fresh PX4 SITL per scenario (the module docstring), for ``offboard.lab.faults.run``."""

    label = "PX4 SITL"
    config = PX4_CONFIG
    controller_sets: tuple = ("--realtime", "20")

    def __init__(self, binary: Optional[str] = None, params: Optional[Mapping[str, float]] = None,
                 instances: Optional[tuple[int, ...]] = None, ready_timeout_s: float = 60.0) -> None:
        self.binary = binary
        self.params = {**RIG_PARAMS, **(params or {})}
        self.instances = instances
        self.ready_timeout_s = ready_timeout_s
        self.sitl = None
        self.process = None
        self.prepared: dict = {}
        self.t_ready: Optional[float] = None
        self._work: Optional[Path] = None

    def prepare(self, work: Path, procs: _Procs) -> int:
        from offboard.lab.sitl import Px4Sitl, Px4SitlConfig, find_binary

        self._work = work
        found = find_binary("px4", self.binary)
        self.sitl = Px4Sitl(Px4SitlConfig(found.path, instances=self.instances))
        self.process = self.sitl.start()
        self.prepared = prepare_px4(self.process.url, self.params, self.ready_timeout_s)
        self.t_ready = time.monotonic()
        return self.process.mavlink_port

    def start(self, relay_port: int, work: Path, procs: _Procs) -> None:
        pass  # PX4 already sends to the relay's port

    def stop(self) -> None:
        if self.sitl is None:
            return
        try:
            self.sitl.stop()
        finally:
            p = self.process
            if p is not None:
                self._keep_log(p)
                p.remove_folder()

    def _keep_log(self, p) -> None:
        dst = self._work
        if dst is not None and p.console_log.is_file():
            (dst / "sitl").mkdir(parents=True, exist_ok=True)
            shutil.copy(p.console_log, dst / "sitl" / "px4.log")

    def end(self, oc: Outcome, work: Path, tap: _HeartbeatTap) -> None:
        oc.end_armed, oc.end_mode = tap.armed, tap.mode
        oc.end_on_ground = None if tap.landed_state is None else tap.landed_state == 1
        t0 = self.t_ready or 0.0
        oc.vehicle_modes = [(round(t - t0, 3), m, "HEARTBEAT") for t, m in tap.seen]
        oc.vehicle_end = {"source": "heartbeats", "pid": None if self.process is None else self.process.pid,
                          "instance": None if self.process is None else self.process.instance, **self.prepared}


def run_px4(names, binary: Optional[str] = None, params: Optional[Mapping[str, float]] = None,
            workdir: Optional[Path] = None) -> list[Outcome]:
    """The named link scenarios against a fresh PX4 SITL each (one at a time)."""
    from offboard.lab.faults import LINK_SCENARIOS

    out = []
    for n in names:
        kw = {"vehicle": Px4SitlVehicle(binary, params), "timeout_s": 90.0}
        if workdir is not None:
            kw["workdir"] = Path(workdir) / n
        out.append(LINK_SCENARIOS[n](**kw))
    return out


__all__ = ["Px4SitlVehicle", "Px4NotReady", "prepare_px4", "parse_params", "run_px4", "RIG_PARAMS"]
