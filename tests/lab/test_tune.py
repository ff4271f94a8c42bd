"""`offboard tune`: the objective, the search-space file, the preset, Ctrl-C and resume,
several workers on one study, and the one-line errors."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.lab import compare as cmp
from offboard.lab import tune
from offboard.cli.main import main
from offboard.config import ConfigError, config_to_dict, load_config

from conftest import REPO

SCENARIOS = REPO / "config" / "scenarios.yaml"
DEFAULT = REPO / "config" / "default.yaml"
# two short scenarios: each trial flies 2 x 1.5 simulated seconds
SHORT = ["--controller", "abc_aftsmc", "--scenarios", "paper,flip_pure_pitch", "--duration", "1.5"]


def _tree():
    return config_to_dict(load_config(DEFAULT))


def _space(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "space.yaml"
    p.write_text(text)
    return p


# --- the objective ---------------------------------------------------------------------------

def test_scenario_cost_is_the_error_over_the_reach_tolerance_and_a_failure_is_the_cap():
    pos = {"kind": "position", "pos_rmse_settled_m": 0.03, "att_err_max_deg": 2.0, "failure": None}
    att = {"kind": "attitude", "pos_rmse_settled_m": None, "att_err_max_deg": 2.0, "failure": None}
    assert tune.scenario_cost(pos, 0.1, 5.0) == pytest.approx(0.3)
    assert tune.scenario_cost(att, 0.1, 5.0) == pytest.approx(0.4)
    assert tune.scenario_cost({**pos, "failure": "divergence"}, 0.1, 5.0) == tune.FAILURE_COST
    assert tune.scenario_cost({**pos, "pos_rmse_settled_m": None}, 0.1, 5.0) == tune.FAILURE_COST
    assert tune.scenario_cost({**pos, "pos_rmse_settled_m": 4.0}, 0.01, 5.0) == tune.FAILURE_COST  # capped
    assert tune.objective_value([0.3, 0.4, 100.0]) == pytest.approx(100.7 / 3)


def test_evaluate_reports_a_lower_bound_after_each_scenario_but_the_last():
    sset = cmp.load_scenarios(SCENARIOS)
    scen = [s for s in sset.scenarios if s.name in ("paper", "flip_pure_pitch")]
    seen = []
    value, rows = tune.evaluate("abc_aftsmc", sset, scen, 1.5, [], lambda k, v: seen.append((k, v)))
    costs = [tune.scenario_cost(r, sset.reach_pos_m, sset.reach_att_deg) for r in rows]
    assert [r["scenario"] for r in rows] == ["paper", "flip_pure_pitch"]
    assert value == pytest.approx(sum(costs) / 2)
    assert seen == [(0, pytest.approx(costs[0] / 2))]  # <= the objective: the costs are >= 0

    def stop(k, v):
        raise tune.Stop

    with pytest.raises(tune.Stop):  # a pruned trial flies no further scenario
        tune.evaluate("abc_aftsmc", sset, scen, 1.5, [], stop)


# --- search space and preset -----------------------------------------------------------------

def test_every_compare_controller_has_a_space_and_it_passes_the_checks():
    sset = cmp.load_scenarios(SCENARIOS)
    tree = _tree()
    for c in (c for c in cmp.CONTROLLERS if c != cmp.OURS_PUBLISHED):  # the published row is not tuned
        space = tune.load_space(REPO / "config" / "tune" / f"{c}.yaml", tree, c)
        for sc in sset.scenarios[:1]:  # the scenarios override no gain
            tune.check_space(space, sset.base, sc.overrides, tree)
        start = tune.base_values(space, tree)  # the untuned controller is the first trial
        assert start is not None, c


def test_overrides_set_list_items_and_tied_keys(tmp_path):
    tree = _tree()
    space = tune.load_space(_space(tmp_path, "parameters:\n  position.m[0,1]: {low: 0.1, high: 3}\n"
                                   "  baselines.px4.mpc_xy_p+baselines.px4.mpc_z_p: {low: 0.3, high: 3, log: true}\n"
                                   "  attitude.n: {low: 1, high: 4, int: true}\n"), tree)
    ov = tune.overrides_of(space, {"position.m[0,1]": 1.25, "baselines.px4.mpc_xy_p+baselines.px4.mpc_z_p": 1.5,
                                   "attitude.n": 2.0}, tree)
    cfg = load_config(DEFAULT, ov)
    assert cfg.position.m == (1.25, 1.25, tree["position"]["m"][2])
    assert (cfg.baselines.px4.mpc_xy_p, cfg.baselines.px4.mpc_z_p) == (1.5, 1.5)
    assert cfg.attitude.n == 2 and isinstance(cfg.attitude.n, int)


def test_preset_extends_the_base_and_loads_with_the_tuned_values(tmp_path):
    tree = _tree()
    space = tune.load_space(REPO / "config" / "tune" / "px4_cascade.yaml", tree)
    vals = {p.key: math.sqrt(p.low * p.high) for p in space.params}
    out = tune.write_preset(tmp_path / "sub" / "px4.yaml", DEFAULT, "px4_cascade", space, vals, tree, ["a header"])
    text = out.read_text()
    assert text.startswith("# a header\n") and "extends: " in text
    cfg = load_config(out)
    assert cfg.baselines.px4.mpc_xy_p == vals["baselines.px4.mpc_xy_p"]
    assert cfg.baselines.px4.mc_rate_d[:2] == (vals["baselines.px4.mc_rate_d[0,1]"],) * 2
    base = load_config(DEFAULT)
    assert cfg.position == base.position and cfg.attitude == base.attitude  # only the tuned keys change


def test_px4_and_geometric_presets_default_to_the_untuned_gains():
    from offboard.control import px4_loops as px4
    from offboard.control.baselines.geometric import GeometricSE3
    from offboard.control.baselines.px4_cascade import PX4Cascade

    cfg = load_config(DEFAULT)
    c = PX4Cascade(cfg)
    assert c.position.gains == px4.PositionGains()
    assert c.attitude.gains == px4.AttitudeGains() and c.rate.gains == px4.RateGains()
    g1 = GeometricSE3(cfg).gains
    g2 = GeometricSE3(load_config(DEFAULT, ["baselines.geometric.kx_scale=2", "baselines.geometric.kW_scale=0.5"])).gains
    assert g2.kx_n_m == pytest.approx(tuple(2 * k for k in g1.kx_n_m))
    assert g2.kW_nm_s_rad == pytest.approx(tuple(0.5 * k for k in g1.kW_nm_s_rad))
    assert g2.kv_n_s_m == g1.kv_n_s_m and g2.kR_nm_rad == g1.kR_nm_rad
    c2 = PX4Cascade(load_config(DEFAULT, ["baselines.px4.mpc_xy_p=2.0", "baselines.px4.mc_rate_i=[0.2,0.2,0.3]"]))
    assert c2.position.gains.pos_p == (2.0, 2.0, px4.MPC_Z_P) and c2.rate.gains.i[2] == 0.3


# --- one-line errors -------------------------------------------------------------------------

@pytest.mark.parametrize("text, needle", [
    ("parameters:\n  attitude.gamma9: {low: 1, high: 2}\n", "parameters.attitude.gamma9: attitude.gamma9 is not a key"),
    ("parameters:\n  attitude.gamma1: {low: 2, high: 1}\n", "parameters.attitude.gamma1: low must be below high"),
    ("parameters:\n  attitude.gamma1: {low: 0, high: 1, log: true}\n", "parameters.attitude.gamma1.low: must be > 0"),
    ("parameters:\n  attitude.gamma1: {low: -1, high: 1}\n",
     "parameters.attitude.gamma1.low: attitude.gamma1: must be > 0"),
    ("parameters:\n  attitude.gamma1: {low: 1, hi: 2}\n", "parameters.attitude.gamma1.hi: unknown key"),
    ("parameters:\n  position.m: {low: 1, high: 2}\n", "parameters.position.m: position.m is a list"),
    ("parameters:\n  position.m[3]: {low: 1, high: 2}\n", "parameters.position.m[3]: items of position.m"),
    ("parameters:\n  attitude.delta: {low: 1, high: 2}\n", "parameters.attitude.delta: attitude.delta is not a number"),
    ("controller: geometric\nparameters:\n  attitude.gamma1: {low: 1, high: 2}\n",
     "controller: this space is for geometric"),
    ("parameters: {}\n", "parameters: must be a non-empty mapping"),
])
def test_bad_space_is_one_line_naming_file_and_key(tmp_path, text, needle):
    p = _space(tmp_path, text)
    tree = _tree()
    with pytest.raises(ConfigError) as exc:
        space = tune.load_space(p, tree, "abc_aftsmc")
        tune.check_space(space, DEFAULT, [], tree)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{p}: ") and needle in msg, msg


def test_bad_space_through_the_command_is_one_line_exit_2(tmp_path, capsys):
    p = _space(tmp_path, "parameters:\n  attitude.gamma1: {low: -1, high: 1}\n")
    assert main(["tune", *SHORT, "--space", str(p), "--trials", "1", "--out", str(tmp_path / "o.yaml")]) == 2
    err = capsys.readouterr().err
    assert err == f"offboard: error: {p}: parameters.attitude.gamma1.low: attitude.gamma1: must be > 0.0, got -1.0\n"
    assert not (tmp_path / "o.yaml").exists()


@pytest.mark.parametrize("args, needle", [
    (["--controller", "nope"], "--controller: unknown nope"),
    (["--controller", "abc_aftsmc", "--scenarios", "paper,nope"], "--scenarios: unknown nope"),
    (["--controller", "abc_aftsmc", "--trials", "0"], "--trials: must be >= 1"),
    (["--controller", "abc_aftsmc", "--jobs", "0"], "--jobs: must be >= 1"),
    (["--controller", "abc_aftsmc", "--duration", "-1"], "--duration: must be > 0"),
    (["--controller", "abc_aftsmc", "--space", "/nonexistent/s.yaml"], "--space: /nonexistent/s.yaml does not exist"),
    (["--controller", "abc_aftsmc", "--storage", "nosuchdb://x"], "--storage nosuchdb://x: cannot open"),
])
def test_bad_option_is_one_line_exit_2(tmp_path, capsys, args, needle):
    assert main(["tune", *args, "--out", str(tmp_path / "o.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_without_optuna_one_line_says_how_to_install(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna -> ImportError
    assert main(["tune", "--controller", "abc_aftsmc"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'offboard-aftsmc[tune]'" in err


# --- studies in real processes ---------------------------------------------------------------

def _cmd(tmp_path: Path, trials: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "offboard", "tune", *SHORT, "--trials", str(trials), "--out",
            str(tmp_path / "ours.yaml"), *extra]


def _trials(tmp_path: Path, storage: str | None = None):
    import optuna

    url = storage or f"sqlite:///{tmp_path / 'tune-abc_aftsmc.db'}"
    (s,) = optuna.get_all_study_summaries(url)
    return optuna.load_study(study_name=s.study_name, storage=url).get_trials()


def _cpu_s(pid: int) -> float:
    """CPU time a running process has used so far [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _env():
    return {**os.environ, "PYTHONPATH": str(REPO)}


def test_sigint_stops_within_2_s_and_the_same_command_resumes(tmp_path):
    from optuna.trial import TrialState

    db = tmp_path / "tune-abc_aftsmc.db"
    # 20 trials: a trial of SHORT takes a fraction of a second, so with 3 the study could end
    # between the poll that sees one complete and the Ctrl-C
    proc = subprocess.Popen(_cmd(tmp_path, 20, "--no-progress"), cwd=tmp_path, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # until one trial is complete and the next one runs
            time.sleep(0.3)
            if db.exists():
                try:
                    ts = _trials(tmp_path)
                except Exception:  # noqa: BLE001 - the study is being created
                    continue
                if any(t.state == TrialState.COMPLETE for t in ts) and any(t.state == TrialState.RUNNING for t in ts):
                    break
        assert proc.poll() is None, proc.communicate()
        cpu0 = _cpu_s(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        time.sleep(0.1)
        proc.send_signal(signal.SIGINT)  # a second Ctrl-C neither hangs nor prints a traceback
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            time.sleep(0.02)
        stopped_s = time.monotonic() - t0
        assert pid, "still running 20 s after Ctrl-C"
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read()
    finally:
        if proc.returncode is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == 130, err
    # the work between Ctrl-C and exit: < 2 s on an idle machine; its CPU time does not depend
    # on what else the machine runs, the wall time does
    assert usage.ru_utime + usage.ru_stime - cpu0 < 1.0, (stopped_s, usage)
    assert "Traceback" not in err and "interrupted" in err
    first = _trials(tmp_path)
    done = {t.number: t.value for t in first if t.state == TrialState.COMPLETE}
    assert 1 <= len(done) < 20
    assert not any(t.state == TrialState.RUNNING for t in first)  # the interrupted one is marked failed
    assert not (tmp_path / "ours.yaml").exists()

    r = subprocess.run(_cmd(tmp_path, 20, "--json"), cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    after = _trials(tmp_path)
    finished = [t for t in after if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 20  # the completed trials count towards --trials
    assert {t.number: t.value for t in after if t.number in done} == done  # and are kept
    assert min(res["trials_here"]) > max(t.number for t in first)  # numbering continues
    assert res["trials"]["complete"] + res["trials"]["pruned"] == 20
    cfg = load_config(res["preset"])  # the best trial's gains
    best = min((t for t in after if t.state == TrialState.COMPLETE), key=lambda t: t.value)
    assert res["best_trial"] == best.number
    assert cfg.attitude.gamma1 == best.params["attitude.gamma1"]
    assert cfg.position.m[:2] == (best.params["position.m[0,1]"],) * 2
    assert (tmp_path / "ours.png").stat().st_size > 1000
    untuned = next(t for t in after if t.user_attrs.get("untuned"))
    assert untuned.number == 0 and untuned.params["attitude.gamma1"] == load_config(DEFAULT).attitude.gamma1


def test_two_processes_on_one_storage_run_one_study(tmp_path):
    from optuna.trial import TrialState

    url = f"sqlite:///{tmp_path / 'shared.db'}"
    # 40 trials: a trial of SHORT takes a fraction of a second, so with 10 the first worker could
    # finish them all while the second was still importing
    procs = [subprocess.Popen(_cmd(tmp_path / f"w{k}", 40, "--storage", url, "--json"), env=_env(),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in range(2)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=150)
        assert p.returncode == 0, err
        outs.append(json.loads(out))
    mine = [set(o["trials_here"]) for o in outs]
    assert outs[0]["study"] == outs[1]["study"]
    assert mine[0] and mine[1] and not mine[0] & mine[1]  # both worked, on different trials
    trials = _trials(tmp_path, url)
    assert {t.number for t in trials} == mine[0] | mine[1]  # total = sum
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert 40 <= len(finished) <= 41  # each stops once 40 are finished (one may be mid-trial then)


def test_compare_flies_a_controller_with_its_tuned_preset(tmp_path, capsys):
    preset = tmp_path / "geo.yaml"
    preset.write_text(f"extends: {DEFAULT}\nbaselines: {{geometric: {{kx_scale: 3.0}}}}\n")
    sset = cmp.load_scenarios(SCENARIOS)
    runs = [cmp.compare(sset, ["geometric", "abc_aftsmc"], 1.5, 1, only=["paper"], presets=p)
            for p in (None, {"geometric": str(preset)})]
    rows = [{r["controller"]: r for r in res["rows"]} for res in runs]
    assert rows[0]["abc_aftsmc"]["pos_rmse_settled_m"] == rows[1]["abc_aftsmc"]["pos_rmse_settled_m"]
    assert rows[0]["geometric"]["pos_rmse_settled_m"] != rows[1]["geometric"]["pos_rmse_settled_m"]
    assert runs[1]["presets"] == {"geometric": str(preset), "abc_aftsmc": str(sset.preset_of("abc_aftsmc"))}
    assert main(["compare", "--controllers", "geometric", "--preset", "px4_cascade=x.yaml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--preset px4_cascade=x.yaml: expected CONTROLLER=PRESET.yaml" in err
