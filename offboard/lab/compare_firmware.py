"""``offboard compare --autopilot ardupilot-sitl|px4-sitl``: the rows flown on the real
firmware in ``../shared/sitl``, one SITL per flight, each a ``offboard demo`` of its own (a
subprocess: the same command a user runs, from the ground to a landing), and the same figures
the simulator's table has, on the firmware's estimate and, with ``--physics bundled``, on the
model's truth as well.

The row ``autopilot`` is the firmware's own position control flying the same reference
(``--output position``); every other row is a controller of ``offboard controllers`` sending
``--output`` (``rates`` by default) through the autopilot's own rate loop.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Callable, Optional

from offboard.process.children import run_to_end

AUTOPILOT_ROW = "autopilot"
# the rows a comparison on the firmware flies unless --controllers says otherwise
FIRMWARE_ROWS = ("abc_aftsmc", "px4_cascade", "geometric_integral", AUTOPILOT_ROW)
OWN_CONTROL = {"ardupilot-sitl": "ArduCopter's GUIDED position control", "px4-sitl": "PX4's own position control"}
FLIGHT_TIMEOUT_S = 900.0


def demo_command(autopilot: str, row: str, out: Path, *, output: str = "rates", physics: str = "sitl",
                 duration_s: Optional[float] = None, overrides: tuple[str, ...] = (),
                 sitl_binary: Optional[str] = None) -> list[str]:
    """The ``offboard demo`` command line of one row."""
    cmd = [sys.executable, "-m", "offboard", "demo", "--autopilot", autopilot, "--json", "--out", str(out)]
    cmd += ["--output", "position"] if row == AUTOPILOT_ROW else ["--controller", row, "--output", output]
    if physics != "sitl":
        cmd += ["--physics", physics]
    if duration_s is not None:
        cmd += ["--duration", f"{duration_s:g}"]
    if sitl_binary:
        cmd += ["--sitl-binary", sitl_binary]
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def _row_figures(row: str, proc: subprocess.CompletedProcess, out: Path) -> dict:
    fig: dict = {}
    try:
        fig = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else {}
    except (ValueError, IndexError):
        fig = {}
    err = proc.stderr.strip().splitlines()
    physics = fig.get("physics") or {}
    return {
        "controller": row,
        "output": fig.get("output"),
        "returncode": proc.returncode,
        "accepted": bool(fig.get("accepted")),
        "exit_reason": fig.get("exit_reason") or (err[-1] if err else "no summary"),
        "pos_rmse_settled_m": fig.get("pos_rmse_settled_m"),
        # the `position` output: the autopilot flies; our controller's attitude error is not its measure
        "att_err_max_settled": None if fig.get("output") == "position" else fig.get("att_err_max_settled"),
        "truth_pos_rmse_settled_m": physics.get("truth_pos_rmse_settled_m"),
        "wall_s": fig.get("wall_s"),
        "out": str(out),
    }


def compare_on_firmware(autopilot: str, rows: list[str], out: Path, *, output: str = "rates",
                        physics: str = "sitl", duration_s: Optional[float] = None,
                        overrides: tuple[str, ...] = (), sitl_binary: Optional[str] = None,
                        log: Callable[[str], None] = lambda s: None) -> dict:
    """Fly each row on a fresh SITL in turn; the figures of each (its folder ``out/ROW``, its
    stderr in ``out/ROW/stderr.log``). A row that fails still has its line (``returncode``,
    ``exit_reason``)."""
    result = {"autopilot": autopilot, "physics": physics, "output": output, "duration_s": duration_s,
              "overrides": list(overrides), "rows": []}
    for i, row in enumerate(rows, 1):
        row_out = out / row
        row_out.mkdir(parents=True, exist_ok=True)
        cmd = demo_command(autopilot, row, row_out, output=output, physics=physics, duration_s=duration_s,
                           overrides=overrides, sitl_binary=sitl_binary)
        log(f"[{i}/{len(rows)}] {row} on {autopilot}: {' '.join(cmd[1:])}")
        proc, timed_out = run_to_end(cmd, FLIGHT_TIMEOUT_S)
        if timed_out:
            proc.stderr += f"\ntimed out after {FLIGHT_TIMEOUT_S:g} s"
        (row_out / "stderr.log").write_text(proc.stderr)
        fig = _row_figures(row, proc, row_out)
        fig["command"] = cmd[1:]
        result["rows"].append(fig)
        log(f"[{i}/{len(rows)}] {row}: settled RMSE {_fmt_m(fig['pos_rmse_settled_m'])}, "
            f"{'accepted' if fig['accepted'] else 'not accepted'} ({fig['exit_reason']})")
    return result


def _fmt_m(v) -> str:
    return "-" if v is None else (f"{v * 1000:.1f} mm" if v < 1.0 else f"{v:.2f} m")


def firmware_table(result: dict) -> str:
    """The markdown table of ``compare_on_firmware``."""
    own = OWN_CONTROL[result["autopilot"]]
    truth = result["physics"] == "bundled"
    head = "| controller | settled RMSE (firmware's estimate) |"
    head += " settled RMSE (model's truth) |" if truth else ""
    head += " max attitude error, settled | accepted | end |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in result["rows"]:
        name = f"{own} (`{AUTOPILOT_ROW}`)" if r["controller"] == AUTOPILOT_ROW else f"`{r['controller']}`"
        att = ("(not its measure)" if r["output"] == "position" else "-" if r["att_err_max_settled"] is None
               else f"{r['att_err_max_settled']:.4f}")
        cells = [name, _fmt_m(r["pos_rmse_settled_m"])] + ([_fmt_m(r["truth_pos_rmse_settled_m"])] if truth else [])
        cells += [att, "yes" if r["accepted"] else "no", str(r["exit_reason"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
