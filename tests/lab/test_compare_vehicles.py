"""`offboard compare --vehicles` and `--set`: every scenario on each zoo vehicle."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from offboard.lab import compare as cmp

from conftest import REPO


def _scenarios(tmp_path: Path) -> Path:
    p = tmp_path / "sc.yaml"
    p.write_text(f"base: {REPO / 'config' / 'default.yaml'}\nduration_s: 0.4\nscenarios:\n"
                 "  - name: tilted\n    set: [\"trajectory.type=hover\", \"trajectory.center_ned_m=[0, 0, -5]\", "
                 "\"sim.initial.pos_ned_m=[0, 0, -5]\", \"sim.initial.rpy_deg=[20, 0, 0]\"]\n")
    return p


def test_every_scenario_on_each_vehicle_with_the_extra_overrides(tmp_path, monkeypatch):
    sset = cmp.load_scenarios(_scenarios(tmp_path))
    seen = []
    real = cmp.run_task

    def spy(task):
        seen.append(task.overrides)
        return real(task)

    monkeypatch.setattr(cmp, "run_task", spy)
    res = cmp.compare(sset, ["abc_aftsmc"], jobs=1, vehicles=["racer_250", "heavy_8kg"], extra=("sim.mixer=clip",))
    assert [r["scenario"] for r in res["rows"]] == ["tilted [racer_250]", "tilted [heavy_8kg]"]
    # the vehicle after the scenario's own overrides, the extra ones last
    assert [o[-2:] for o in seen] == [("vehicle=racer_250", "sim.mixer=clip"), ("vehicle=heavy_8kg", "sim.mixer=clip")]
    racer, heavy = res["rows"]
    for r in res["rows"]:
        assert r["failure"] is None
        assert (r["level_s"] is None) == (r["tilt_max_after_level_deg"] is None)
        assert (r["att_ok_s"] is None) == (r["att_err_max_after_ok_deg"] is None)
    # 20 degrees off: the racer (196 rad/s^2) is level within 0.4 s (then tilted by its position
    # loop); the heavy quad (60 ms motors: a manifold 1.6 times slower, docs/vehicles.md) later
    assert racer["level_s"] is not None and racer["level_s"] < 0.4 and racer["tilt_max_after_level_deg"] < 10.0
    assert heavy["level_s"] is None or heavy["level_s"] > racer["level_s"] + 0.1
    assert "| tilted [racer_250] | abc_aftsmc |" in cmp.vehicle_table(res)


def test_zoo_lists_the_vehicle_folder(tmp_path):
    names = cmp.zoo_vehicles(cmp.load_scenarios(_scenarios(tmp_path)))
    assert {"paper_3kg", "racer_250", "heavy_8kg", "half_authority_3kg"} <= set(names)


def test_unknown_vehicle_and_bad_set_are_one_line_errors(tmp_path):
    sc = str(_scenarios(tmp_path))
    for extra in (["--vehicles", "nosuch"], ["--set", "sim.mixer=airmode"]):
        out = subprocess.run([sys.executable, "-m", "offboard.cli", "compare", "--scenarios", sc, "--no-progress",
                              "--controllers", "abc_aftsmc", *extra], capture_output=True, text=True)
        assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "--vehicles: unknown nosuch" in subprocess.run(
        [sys.executable, "-m", "offboard.cli", "compare", "--scenarios", sc, "--vehicles", "nosuch"],
        capture_output=True, text=True).stderr


def test_vehicles_json_rows(tmp_path):
    out = subprocess.run([sys.executable, "-m", "offboard.cli", "compare", "--scenarios", str(_scenarios(tmp_path)),
                          "--no-progress", "--controllers", "abc_aftsmc", "--vehicles", "racer_250", "--json",
                          "--jobs", "1"], capture_output=True, text=True, check=True)
    rows = json.loads(out.stdout)["rows"]
    assert [r["scenario"] for r in rows] == ["tilted [racer_250]"]
