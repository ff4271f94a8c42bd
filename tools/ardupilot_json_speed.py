"""The lockstep's speed: ArduCopter SITL on the bundled physics (sim-vehicle --physics-for
ardupilot), no controller, from start until the firmware is ready to arm in GUIDED, at a
given SITL --speedup. Prints one JSON line (docs/ardupilot-physics.md, "Figures").

    python tools/ardupilot_json_speed.py SPEEDUP [--binary PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from offboard.lab import sitl as S  # noqa: E402
from offboard.lab.sitl_ready import wait_ardupilot_ready  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("speedup", type=float)
    ap.add_argument("--binary", default=None)
    args = ap.parse_args()
    found = S.find_binary("ardupilot", args.binary)
    log = Path(tempfile.mkdtemp(prefix="ap-json-speed-"))
    phys = {}

    def start_physics(instance: int) -> None:
        phys["p"] = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--physics-for", "ardupilot", "--port",
                                      str(9002 + 10 * instance), "--log-dir", str(log), "--set",
                                      "sim.physics_rate_hz=400"], cwd=REPO, stdout=subprocess.PIPE, text=True)
        phys["p"].stdout.readline()  # READY

    cfg = S.ArduPilotSitlConfig(found.path, model="JSON:127.0.0.1", speedup=args.speedup, start_timeout_s=30.0,
                                extra_defaults=(REPO / "config" / "ardupilot" / "paper_3kg.parm",))
    sitl = S.ArduPilotSitl(cfg)
    t0 = time.monotonic()
    try:
        proc = sitl.start(on_instance=start_physics)
        ready = wait_ardupilot_ready(proc.url, 300.0)
        wall = time.monotonic() - t0
    finally:
        sitl.stop()
        if "p" in phys:
            phys["p"].terminate()
            phys["p"].wait(10)
            phys["p"].stdout.close()
    end = json.loads((log / "physics.jsonl").read_text().splitlines()[-1])
    print(json.dumps({"speedup": args.speedup, "wall_to_ready_s": round(wall, 1),
                      "ready_wall_s": ready.as_dict()["ready_s"], "physics_time_at_stop_s": round(end["t"], 2),
                      "physics_real_time_factor": round(end["real_time_factor"], 2),
                      "lockstep": end["steps"] == end["last_frame"] + 1}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
