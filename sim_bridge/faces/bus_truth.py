"""The bundled vehicle's ground truth on the Zenoh bus (``sim-vehicle --zenoh ENDPOINT``).

Under its own namespace ``<ns>`` (``--zenoh-namespace``, default ``sim/<sysid>``), JSON with
``"schema": 1`` (the same conventions as ``offboard.bus.zenoh_bus``; ``t`` is simulated seconds since boot,
the clock of the vehicle's MAVLink timestamps):

    ``<ns>/truth``  at 50 Hz (the vehicle.jsonl truth rate): t, k, pos_ned_m, vel_ned_m_s,
                    q_wxyz, rate_frd_rad_s, rotor_rad_s, thrust_n, torque_frd_nm, armed,
                    mode, on_ground, and the plant's true (time-varying) mass_kg,
                    inertia_kg_m2 and its disturbances force_disturbance_ned_n,
                    torque_disturbance_frd_nm
    ``<ns>/event``  every vehicle event: parameter changes, injected faults and disturbances,
                    mode changes, rejected commands (t, kind, text, data)
    ``<ns>/info``   once at start (the READY fields and the config) and once at the end
    liveliness token ``<ns>/alive``

It sees what vehicle.jsonl sees (the CLI hands it the same records), publishing through the
bounded :class:`offboard.bus.zenoh_bus.Outbox`, so the physics never waits on the network.
"""

from __future__ import annotations

from offboard.bus.zenoh_bus import BusClient, Outbox, _declare_publishers
from offboard.bus.protocol import SCHEMA


class TruthBus:
    def __init__(self, endpoint: str, namespace: str, vehicle=None) -> None:
        self.ns = namespace.strip("/")
        self.vehicle = vehicle  # a SimVehicle: true parameters with each truth record
        if vehicle is not None:
            sim = vehicle.cfg.sim
            self._dist = {"force_disturbance_ned_n": [float(v) for v in sim.force_disturbance_ned_n],
                          "torque_disturbance_frd_nm": [float(v) for v in sim.torque_disturbance_frd_nm]}
        self.client = BusClient(connect=[endpoint])
        try:
            s = self.client.session
            pubs = _declare_publishers(s, self.ns, ("truth", "event", "info"))
            self.client._decl += list(pubs.values())  # noqa: SLF001 - same package family; closed with it
            self.client.token(f"{self.ns}/alive")
            self.outbox = Outbox(pubs, 512, name="truth-outbox")
        except Exception:
            self.client.close()
            raise

    def offer(self, rec: dict) -> None:
        """A vehicle.jsonl record (``type`` truth, event, start or end)."""
        kind = rec.get("type")
        if kind == "truth":
            extra = {}
            if self.vehicle is not None:
                plant = self.vehicle.plant
                m, jx, jy, jz = plant.p.mass_inertia(plant.t)
                extra = {"mass_kg": float(m), "inertia_kg_m2": [float(jx), float(jy), float(jz)], **self._dist}
            self.outbox.offer("truth", {**extra,
                "schema": SCHEMA, "t": rec["t"], "k": rec["k"], "pos_ned_m": list(rec["pos"]),
                "vel_ned_m_s": list(rec["vel"]), "q_wxyz": list(rec["q"]), "rate_frd_rad_s": list(rec["rate"]),
                "rotor_rad_s": list(rec["rotor"]), "thrust_n": rec["thrust_n"], "torque_frd_nm": rec["torque_nm"],
                "armed": rec["armed"], "mode": rec["mode"], "on_ground": rec["on_ground"]})
        elif kind == "event":
            self.outbox.offer("event", {"schema": SCHEMA, "t": rec["t"], "kind": rec["kind"], "text": rec["text"],
                                        "data": rec.get("data")})
        elif kind in ("start", "end"):
            self.outbox.offer("info", {"schema": SCHEMA, **rec})

    def close(self) -> None:
        self.outbox.close()
        self.client.close()
