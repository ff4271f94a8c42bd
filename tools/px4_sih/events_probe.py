"""Listen to a fresh PX4 SITL's offboard link: arming refusal, OFFBOARD without setpoints,
PX4's own take-off, OFFBOARD with position setpoints, then offboard loss; every EVENT (410)
decoded with offboard.mavlink.px4_events (the SITL's etc/extras/all_events.json.xz) and printed
with its raw frame as hex (what tests/edges/test_px4_events.py keeps).

    PYTHONPATH=. python tools/px4_sih/events_probe.py [--instances 5,6,7] [--loss-s 20]
        [--param COM_OBL_RC_ACT=4 ...] [--frames frames.jsonl]

One PX4 at a time (offboard.lab.sitl.Px4Sitl, stopped at the end whatever happens).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from offboard.mavlink import link as L  # noqa: E402
from offboard.mavlink import modes, px4_events  # noqa: E402
from offboard.lab.sitl import Px4Sitl, Px4SitlConfig, find_binary  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", default="5,6,7")
    ap.add_argument("--loss-s", type=float, default=20.0, help="how long to watch after the setpoints stop")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="PARAM_SET first (float or int)")
    ap.add_argument("--frames", default=None, help="append every EVENT frame (hex) with its text to this JSONL file")
    a = ap.parse_args()
    found = find_binary("px4")
    meta = px4_events.EventMetadata.load(Path(found.path).parent.parent / px4_events.METADATA_IN_FIRMWARE)
    frames_out = open(a.frames, "a") if a.frames else None
    sitl = Px4Sitl(Px4SitlConfig(found.path, instances=tuple(int(x) for x in a.instances.split(","))))
    with sitl as p:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", p.mavlink_port))
        sock.settimeout(0.01)
        codec = L.Codec(255, 190)
        agg = L.TelemetryAggregator(load_event_metadata=False, event_metadata=meta)
        peer = [None]
        target = [None]
        t0 = time.monotonic()
        last_mode = [None]
        last_hb = [0.0]

        def log(*x):
            print(f"{time.monotonic() - t0:7.2f}", *x, flush=True)

        def send(data: bytes) -> None:
            if peer[0] is not None:
                sock.sendto(data, peer[0])

        def pump(dur: float, setpoint=None) -> None:
            t_end = time.monotonic() + dur
            t_sp = 0.0
            while time.monotonic() < t_end:
                now = time.monotonic()
                if now - last_hb[0] >= 1.0:
                    send(codec.heartbeat())
                    last_hb[0] = now
                if setpoint and now - t_sp >= 0.05:
                    setpoint()
                    t_sp = now
                try:
                    data, addr = sock.recvfrom(65535)
                except socket.timeout:
                    continue
                peer[0] = addr
                for m in codec.parse(data):
                    if target[0] is None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                        target[0] = (m.get_srcSystem(), 1)
                        agg.set_target(*target[0])
                    n_txt = len(agg.statustexts)
                    agg.update(m, now)
                    ty = m.get_type()
                    if ty == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == target[0]:
                        mode = (modes.mode_name("px4", m.custom_mode), bool(m.base_mode & 128))
                        if mode != last_mode[0]:
                            log("HEARTBEAT", mode[0], "armed" if mode[1] else "disarmed")
                            last_mode[0] = mode
                    elif ty == "COMMAND_ACK":
                        log("COMMAND_ACK", m.command, "result", m.result)
                    elif ty == "STATUSTEXT":
                        log("STATUSTEXT", m.severity, repr(m.text), "id", m.id, "chunk", m.chunk_seq)
                    elif ty == f"UNKNOWN_{px4_events.EVENT_MSG_ID}":
                        ev = px4_events.parse_event(m.payload)
                        r = meta.render(ev)
                        log(f"EVENT seq {ev.sequence} 0x{ev.id:08x} lvl {ev.external_level}/{ev.internal_level} "
                            f"{r.name}{' (hidden)' if r.hidden else ''}: {r.text!r}"
                            f"{' [not kept]' if len(agg.statustexts) == n_txt and not r.hidden else ''}")
                        if frames_out:
                            frames_out.write(json.dumps({"t": round(now - t0, 3), "frame": bytes(m.data).hex(),
                                                         "name": r.name, "text": r.text}) + "\n")
                    elif ty == f"UNKNOWN_{px4_events.CURRENT_EVENT_SEQUENCE_MSG_ID}":
                        pass

        def cmd(c: int, *prm: float) -> None:
            send(codec.command_long(target[0][0], 1, c, list(prm)))

        def hold() -> None:
            send(codec.position_target(target[0][0], 1, int((time.monotonic() - t0) * 1000), (0.0, 0.0, -2.5),
                                     (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0))

        pump(3.0)
        if target[0] is None:
            log("no heartbeat")
            return 1
        for kv in a.param:
            name, value = kv.split("=")
            v = float(value)
            is_int = "." not in value
            wire = struct.unpack("<f", struct.pack("<i", int(v)))[0] if is_int else v
            send(codec.param_set(target[0][0], 1, name, wire, 6 if is_int else 9))
            pump(0.5)
            log("PARAM_SET", name, value)
        log("--- 1: arm at once")
        cmd(400, 1)
        pump(3)
        log("--- 2: OFFBOARD without setpoints (disarmed)")
        cmd(176, 1, 6)
        pump(3)
        log("--- 2b: back to HOLD (PX4 would not arm in OFFBOARD without setpoints)")
        cmd(176, 1, 4, 3)
        pump(2)
        log("--- 3: wait until PX4 arms, then its own take-off to 2.5 m")
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not agg.armed:
            cmd(400, 1)
            pump(3)
        if not agg.armed:
            log("never armed")
            return 1
        cmd(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        pump(12)
        log("--- 4: stream position setpoints, then OFFBOARD")
        pump(1.5, hold)
        cmd(176, 1 | 128, 6)
        pump(4, hold)
        log("--- 5: setpoints stop (offboard loss)")
        pump(a.loss_s)
        log("event counters", agg.event_counters)
    if frames_out:
        frames_out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
