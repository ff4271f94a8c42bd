"""`offboard compare`: the scenario file, the table, failures, Monte Carlo, CLI errors."""

from __future__ import annotations

import json

import pytest

from offboard.lab import compare as cmp
from offboard.lab import monte_carlo as MC
from offboard.cli.main import main

from conftest import REPO

SCENARIOS = REPO / "config" / "scenarios.yaml"


def test_scenario_file_has_every_scenario_of_the_issue():
    sset = cmp.load_scenarios(SCENARIOS)
    names = [s.name for s in sset.scenarios]
    for n in ("paper", "offset_3m", "attitude_178deg", "figure8_aggressive", "flip_pitch_yaw", "force_3n",
              "mass_inertia_130", "rotor_saturation", "wind_gusts", "noise_delay_10ms", "rate_50hz", "rate_100hz",
              "rate_250hz"):
        assert n in names
    by = {s.name: s for s in sset.scenarios}
    for n in ("paper", "offset_3m", "force_3n", "mass_inertia_130"):
        assert by[n].duration_s == 60.0  # the Done-means scenarios keep the paper's length


def test_flip_euler_fails_and_quaternion_cascade_does_not():
    # The issue's first Done-means item, from compare's own output.
    sset = cmp.load_scenarios(SCENARIOS)
    res = cmp.compare(sset, ["abc_aftsmc", "euler_ftsmc"], jobs=1, only=["flip_pitch_yaw"])
    rows = {r["controller"]: r for r in res["rows"]}
    assert rows["euler_ftsmc"]["failure"] in ("nan", "divergence")
    assert rows["abc_aftsmc"]["failure"] is None
    assert rows["abc_aftsmc"]["att_err_max_deg"] < 5.0  # after the flip (t > 4 s)
    assert rows["euler_ftsmc"]["att_err_max_deg"] is None or rows["euler_ftsmc"]["att_err_max_deg"] > 30.0
    table = cmp.markdown_table(res)
    assert "| flip_pitch_yaw | euler_ftsmc |" in table and "divergence" in table


@pytest.mark.slow
def test_cli_table_has_every_scenario_controller_cell(tmp_path, capsys):
    rc = main(["compare", "--duration", "0.3", "--json", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    sset = cmp.load_scenarios(SCENARIOS)
    cells = {(r["scenario"], r["controller"]) for r in out["rows"]}
    assert cells == {(s.name, c) for s in sset.scenarios for c in cmp.CONTROLLERS}
    md = (tmp_path / "compare.md").read_text()
    for s in sset.scenarios:
        for c in cmp.CONTROLLERS:
            assert f"| {s.name} | {c} |" in md
    assert set(out["summary"]) == {s.name for s in sset.scenarios}
    assert json.loads((tmp_path / "compare.json").read_text())["rows"][0]["scenario"]
    pytest.importorskip("matplotlib")
    assert len(list(tmp_path.glob("compare_*.png"))) == len(sset.scenarios)


def test_monte_carlo_stats_and_progress(capsys):
    sset = cmp.load_scenarios(SCENARIOS)
    bar = cmp.progress_bar(label="mc")
    mc = MC.monte_carlo(sset, 2, ["abc_aftsmc", "geometric"], "paper", duration_s=2.0, seed=1, jobs=1, progress=bar)
    assert set(mc["stats"]) == {"abc_aftsmc", "geometric"}
    for s in mc["stats"].values():
        assert s["runs"] == 2 and 0.0 <= s["success_rate"] <= 1.0
        assert s["rmse_p50_m"] <= s["rmse_p90_m"] <= s["rmse_max_m"]
    # the same draws for every controller of a run, different between runs
    r0 = [r for r in mc["rows"] if r["run"] == 0]
    assert len(r0) == 2
    err = capsys.readouterr().err
    assert "mc [" in err and "4/4" in err
    again = MC.monte_carlo(sset, 2, ["abc_aftsmc"], "paper", duration_s=2.0, seed=1, jobs=1)
    assert [r["pos_rmse_settled_m"] for r in again["rows"]] == [r["pos_rmse_settled_m"] for r in mc["rows"]
                                                                if r["controller"] == "abc_aftsmc"]


def test_monte_carlo_over_vehicles_flies_each_in_turn_and_names_every_crash():
    """``vehicles``: draw k on vehicles[k % n], the vehicle in each row and in the table's
    title, baselines on the base preset; ``extra`` reaches every flight; a crash has its draw,
    time and speed."""
    sset = cmp.load_scenarios(SCENARIOS)
    mc = MC.monte_carlo(sset, 3, ["abc_aftsmc", "px4_cascade"], "paper", duration_s=1.5, seed=2, jobs=1,
                        vehicles=["paper_3kg", "racer_250"])
    assert [r["vehicle"] for r in mc["rows"] if r["controller"] == "abc_aftsmc"] == ["paper_3kg", "racer_250",
                                                                                     "paper_3kg"]
    assert mc["vehicles"] == ["paper_3kg", "racer_250"] and "on paper_3kg, racer_250 in turn" in MC.monte_carlo_table(mc)
    assert mc["presets"]["px4_cascade"] == str(sset.base)
    assert mc["crashes"] == [] and all(r["crash"] is None for r in mc["rows"])
    # extra overrides reach every flight: a heavier plant, another error
    heavy = MC.monte_carlo(sset, 1, ["abc_aftsmc"], "paper", duration_s=1.5, seed=2, jobs=1,
                           extra=("vehicle=heavy_8kg",))
    light = MC.monte_carlo(sset, 1, ["abc_aftsmc"], "paper", duration_s=1.5, seed=2, jobs=1)
    assert heavy["rows"][0]["pos_rmse_settled_m"] != light["rows"][0]["pos_rmse_settled_m"]
    # the published gains crash in nearly every draw (docs/comparison.md): each crash is listed
    fall = MC.monte_carlo(sset, 2, ["abc_aftsmc_paper"], "paper", duration_s=6.0, seed=0, jobs=1)
    crashed = [r for r in fall["rows"] if r["failure"] == "crash"]
    assert len(crashed) == 2 and [c["draw"] for c in fall["crashes"]] == [r["run"] for r in crashed]
    for c, r in zip(fall["crashes"], crashed):
        assert c == {"controller": "abc_aftsmc_paper", "draw": r["run"], "vehicle": None, **r["crash"]}
        assert 0.0 < c["t_s"] < 6.0 and c["speed_m_s"] > sset.crash_speed_m_s

BAD = {
    "unknown top key": ("base: {base}\nfoo: 1\nscenarios: [{name: a, set: []}]\n", "foo: unknown key"),
    "bad override": ("base: {base}\nscenarios: [{name: a, set: ['sim.nope=1']}]\n", "scenarios[0] (a)"),
    "bad value": ("base: {base}\nscenarios: [{name: a, set: ['sim.delay_s=-1']}]\n", "sim.delay_s"),
    "duplicate": ("base: {base}\nscenarios: [{name: a}, {name: a}]\n", "appears twice"),
    "no scenarios": ("base: {base}\n", "scenarios: must be a non-empty list"),
    "not yaml": ("base: [\n", "not valid YAML"),
    "missing base": ("base: nothere.yaml\nscenarios: [{name: a}]\n", "does not exist"),
    "bad duration": ("base: {base}\nscenarios: [{name: a, duration_s: -3}]\n", "duration_s"),
    "preset of an unknown controller": ("base: {base}\npresets: {lqr: x.yaml}\nscenarios: [{name: a}]\n",
                                        "presets.lqr: not a tunable controller"),
    "preset of the published gains": ("base: {base}\npresets: {abc_aftsmc_paper: x.yaml}\nscenarios: [{name: a}]\n",
                                      "presets.abc_aftsmc_paper"),
    "missing preset": ("base: {base}\npresets: {geometric: nothere.yaml}\nscenarios: [{name: a}]\n",
                       "presets.geometric: 'nothere.yaml' is not a file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenarios_file_is_one_line_exit_2(case, tmp_path, capsys):
    text, needle = BAD[case]
    f = tmp_path / "scenarios.yaml"
    f.write_text(text.replace("{base}", str(REPO / "config" / "default.yaml")))
    rc = main(["compare", "--scenarios", str(f), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("offboard: error: ")
    assert str(f) in err and needle in err


@pytest.mark.parametrize("argv,needle", [
    (["--controllers", "abc_aftsmc,lqr"], "--controllers: unknown lqr"),
    (["--only", "nosuch"], "--only: unknown scenario nosuch"),
    (["--duration", "-1"], "--duration"),
    (["--scenarios", "/nonexistent/s.yaml"], "cannot read"),
])
def test_cli_user_mistakes_are_one_line_exit_2(argv, needle, capsys):
    rc = main(["compare", "--no-progress", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and needle in err


def test_failure_classes_crash_and_ok():
    # Falling at 8 m/s, 1 m above the ground: full thrust (T/W 2.5) needs 2.2 m to stop it,
    # so the PX4 cascade hits the ground faster than 2 m/s; ours from rest does not.
    th = (5.0, 30.0, 2.0, 0.1, 5.0)
    base = str(REPO / "config" / "default.yaml")
    crash = cmp.run_task(cmp.Task("t", "px4_cascade", base, ("sim.initial.pos_ned_m=[0, 0, -1]",
                                                           "sim.initial.vel_ned_m_s=[0, 0, 8]"), 3.0, 0.0, th))
    ok = cmp.run_task(cmp.Task("t", "abc_aftsmc", base, ("sim.initial.pos_ned_m=[0, 0, -1]",), 3.0, 0.0, th))
    assert crash["failure"] == "crash"
    assert ok["failure"] is None and ok["reach_time_s"] is None  # still 0.8 m away at 3 s


def test_reach_time_is_entering_and_staying():
    import numpy as np

    t = np.arange(6.0)
    assert cmp._stay_within(t, np.array([3.0, 0.05, 0.2, 0.05, 0.01, 0.0]), 0.1) == 3.0
    assert cmp._stay_within(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2]), 0.1) is None
    assert cmp._stay_within(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.nan]), 0.1) is None
    assert cmp._stay_within(t, np.zeros(6), 0.1) == 0.0


def test_scenario_file_presets_fly_their_controller_and_untuned_ignores_them(tmp_path, capsys):
    """`presets:` of a scenario file gives a controller its own preset; --preset wins over it;
    --untuned flies the base."""
    default = REPO / "config" / "default.yaml"
    (tmp_path / "geo.yaml").write_text(f"extends: {default}\nbaselines: {{geometric: {{kx_scale: 3.0}}}}\n")
    (tmp_path / "bad.yaml").write_text(f"extends: {default}\nbaselines: {{geometric: {{kx_scale: -1}}}}\n")
    f = tmp_path / "scenarios.yaml"
    f.write_text(f"base: {default}\npresets: {{geometric: geo.yaml}}\nset: ['sim.initial.pos_ned_m=[0, 0, -1]']\n"
                 "scenarios: [{name: paper}]\n")
    sset = cmp.load_scenarios(f)
    assert sset.preset_of("geometric") == tmp_path / "geo.yaml" and sset.preset_of("abc_aftsmc") == default
    tuned = cmp.compare(sset, ["geometric"], 1.5, 1)
    assert tuned["presets"]["geometric"] == str(tmp_path / "geo.yaml")
    rc = main(["compare", "--scenarios", str(f), "--controllers", "geometric", "--duration", "1.5", "--json",
               "--no-progress", "--jobs", "1", "--untuned"])
    base = json.loads(capsys.readouterr().out)
    assert rc == 0 and base["presets"]["geometric"] == str(default)
    assert base["rows"][0]["pos_rmse_settled_m"] != tuned["rows"][0]["pos_rmse_settled_m"]
    assert "Presets: geometric `geo.yaml`" in cmp.markdown_table(tuned)
    f.write_text(f.read_text().replace("geo.yaml", "bad.yaml"))  # a preset the config refuses
    assert main(["compare", "--scenarios", str(f), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "presets.geometric (paper)" in err and "kx_scale" in err


def test_cli_monte_carlo_runs_with_the_file_presets(capsys):
    """`compare --monte-carlo` through the command line: one draw, JSON with the stats and the
    preset each controller flew (the scenario file's: for ours the base, its gain rule)."""
    rc = main(["compare", "--monte-carlo", "1", "--duration", "1", "--controllers", "abc_aftsmc",
               "--json", "--no-progress", "--jobs", "1"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["n"] == 1 and out["stats"]["abc_aftsmc"]["runs"] == 1
    assert out["presets"]["abc_aftsmc"].endswith("config/default.yaml")
