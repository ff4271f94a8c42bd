"""What a user meets off the happy path: bad options and files (one line, exit 2, before any
work), where the files went, progress lines, config errors naming the right file, the plots'
time axis and legends, the take-off's hand-over to the trajectory, Monte Carlo failures,
``--help`` and ``--version``."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from offboard.cli import main as cli
from offboard.lab import compare as cmp
from offboard.lab import monte_carlo as MC
from offboard.config import ConfigError, load_config
from offboard.flight.params import LinkParams, MissionParams, load_flight_config
from offboard.flight.logio import read_csv, write_csv
from offboard.flight.mission import Mission, Observation, Phase
from offboard.core.mission_types import PHASE_CODE
from offboard.core.trajectory import HoverTrajectory, PaperTrajectory
from offboard.core.types import VehicleState

from conftest import REPO, vehicle_state

DEFAULT = REPO / "config" / "default.yaml"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(args, cwd, timeout=60):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "offboard", *args], cwd=cwd, capture_output=True, text=True,
                       timeout=timeout, env=env)
    return p, time.monotonic() - t0


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "a_file.md").write_text("not a folder\n")
    log = d / "log.csv"
    write_csv(log, {"t": [0.0, 1.0], "phase": [5.0, 5.0], "pos": np.zeros((2, 3)), "ref_pos": np.zeros((2, 3)),
                    "q": np.tile([1.0, 0, 0, 0], (2, 1)), "q_d": np.tile([1.0, 0, 0, 0], (2, 1)),
                    "torque": np.zeros((2, 3)), "thrust_n": [29.4, 29.4], "K_hat": np.ones((2, 3)),
                    "n_hat": np.ones((2, 3)), "e_pos": np.zeros((2, 3)), "e_att": np.zeros((2, 3)),
                    "s": np.zeros((2, 3))})
    (d / "text.csv").write_text("t,pos_x\n0,abc\n")
    (d / "mass.yaml").write_text(f"extends: {DEFAULT}\nvehicle: {{mass_kg: -1}}\n")
    return d


# (arguments, what the one line must contain); {d}: a folder with a_file.md, log.csv, text.csv
BAD = [
    (["simulate", "--out", "{d}/a_file.md"], "--out {d}/a_file.md"),
    (["demo", "--out", "/proc/nope"], "--out /proc/nope"),
    (["compare", "--out", "/proc/nope"], "--out /proc/nope"),
    (["plot", "{d}/log.csv", "--out", "{d}/a_file.md"], "--out {d}/a_file.md"),
    (["fleet", "--out", "/proc/nope"], "--out /proc/nope"),
    (["fly", "--url", "udpin://127.0.0.1:{port}", "--out", "/proc/nope"], "--out /proc/nope"),
    (["fly", "--url", "udpin://127.0.0.1:{port}", "--set", "link.heartbeat_timeout_s=0.3"],
     "link.heartbeat_timeout_s"),
    (["fly", "--url", "bogus://x"], "bogus"),
    (["simulate", "--config", "{d}/missing.yaml"], "missing.yaml"),
    (["simulate", "--config", "{d}/mass.yaml"], "{d}/mass.yaml: vehicle.mass_kg"),
    (["simulate", "--set", "attitude.nope=1"], "attitude.nope"),
    (["simulate", "--set", "attitude.gamma1=abc"], "attitude.gamma1"),
    (["simulate", "--duration", "-1"], "--duration"),
    (["plot", "{d}/missing.csv"], "missing.csv"),
    (["plot", "{d}/text.csv"], "text.csv"),
    (["compare", "--monte-carlo", "2", "--only", "paper,offset_3m"], "--monte-carlo"),
    (["compare", "--only", "nope"], "nope"),
    (["compare", "--scenarios", "{d}/missing.yaml"], "missing.yaml"),
    (["demo", "--set", "vehicle.mass_kg=-1", "--out", "{d}/demo"], "vehicle.mass_kg"),
    (["relay", "--listen", "nohost", "--to", "127.0.0.1:1"], "--listen"),
    (["faults", "--only", "nope"], "nope"),
    (["nocommand"], "nocommand"),
]


@pytest.mark.network
@pytest.mark.parametrize("args, expect", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_invocation_is_one_line_exit_2_before_any_work(files, args, expect):
    port = _free_udp_port()
    sub = {"d": str(files), "port": str(port)}
    p, wall = _run([a.format(**sub) for a in args], cwd=files)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert len(lines) == 1, p.stderr
    assert expect.format(**sub) in lines[0]
    assert p.stdout == ""
    assert wall < 20.0  # refused before the simulation or the flight ran (a whole one takes 30-90 s)


@pytest.mark.network
def test_version_and_help(tmp_path):
    p, _ = _run(["--version"], cwd=tmp_path)
    from importlib.metadata import version

    assert p.returncode == 0 and p.stdout.strip() == f"offboard {version('offboard-aftsmc')}"
    p, _ = _run(["faults", "--help"], cwd=tmp_path)
    assert p.returncode == 0 and "reboot" in p.stdout and "sigint_FLY" in p.stdout


def test_every_option_has_help_and_the_description_is_current():
    parser = cli.build_parser()
    assert "as they land" not in parser.description
    sub = next(a for a in parser._actions if a.choices and isinstance(a.choices, dict))
    missing = [f"{name} {'/'.join(a.option_strings) or a.dest}" for name, sp in sub.choices.items()
               for a in sp._actions if not a.help and "-h" not in a.option_strings]
    assert missing == []
    from sim_bridge.cli import build_parser as vehicle_parser

    assert [a.dest for a in vehicle_parser()._actions if not a.help] == []


def test_license_file_is_bsd_3_clause():
    text = (REPO / "LICENSE").read_text()
    assert "BSD 3-Clause License" in text and "offboard contributors" in text
    assert "Neither the name of the copyright holder" in text


# --- --out: where the files are, progress lines ---------------------------------------------

def test_simulate_says_where_its_files_are_and_prints_progress(tmp_path, capsys, monkeypatch):
    from offboard.cli import simulate

    orig = simulate._progress_printer
    monkeypatch.setattr(simulate, "_progress_printer", lambda every_s=5.0: orig(0.0))
    out = tmp_path / "sim"
    rc = cli.main(["simulate", "--duration", "2", "--out", str(out), "--set", "sim.motors=false"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 0
    assert err[-1] == f"offboard: files in {out}/"
    prog = [line for line in err if "simulate  t = " in line]
    assert len(prog) >= 1 and "position error" in prog[0]
    assert (out / "simulate.csv").exists() and (out / "summary.json").exists()


def test_simulate_json_has_no_progress_lines(capsys):
    assert cli.main(["simulate", "--duration", "1", "--json", "--set", "sim.motors=false"]) == 0
    cap = capsys.readouterr()
    json.loads(cap.out)
    assert "position error" not in cap.err


def test_flight_progress_line_names_elapsed_phase_and_error():
    from offboard.flight.cycle import progress_line
    from offboard.core.mission_types import Action, Setpoint
    from offboard.core.types import Reference

    z = np.zeros(3)
    act = Action(Phase.FLY, Setpoint.TRACK, Reference(np.array([1.0, 2.0, -2.0]), z, z), traj_t_s=12.34)
    st = VehicleState(0.0, np.array([1.0, 2.0, -2.5]), z, np.array([1.0, 0, 0, 0]), z)
    assert progress_line(17.2, act, st, None) == "   17 s  FLY, t = 12.3 s, position error 0.5 m"


# --- simulate --check of a short run --------------------------------------------------------

def test_a_short_simulation_is_judged_on_its_second_half_and_says_why_it_failed(capsys):
    rc = cli.main(["simulate", "--duration", "4", "--check", "--json", "--set", "sim.motors=false"])
    cap = capsys.readouterr()
    fig = json.loads(cap.out)
    assert fig["settle_time_s"] == 2.0 and fig["att_settle_time_s"] == 2.0
    assert fig["pos_rmse_settled_m"] is not None and fig["att_err_max_settled"] is not None
    cfg = load_config(DEFAULT)
    if fig["pos_rmse_settled_m"] > cfg.acceptance.pos_rmse_settled_m_max:
        assert rc == 1
        assert "check failed: settled position RMSE" in cap.err and "acceptance.pos_rmse_settled_m_max" in cap.err
    rc = cli.main(["simulate", "--duration", "4", "--check", "--set", "sim.motors=false",
                   "--set", "acceptance.pos_rmse_settled_m_max=1e-9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and err[-1].startswith("offboard: check failed: settled position RMSE")


# --- config errors name the file ------------------------------------------------------------

def test_config_errors_name_the_file_that_holds_the_key(tmp_path):
    user = tmp_path / "mine.yaml"
    user.write_text(f"extends: {DEFAULT}\nvehicle: {{mass_kg: -1}}\n")
    with pytest.raises(ConfigError, match=rf"^{user}: vehicle.mass_kg: must be > 0"):
        load_config(user)
    with pytest.raises(ConfigError, match=rf"^{user}: vehicle.mass_kg"):
        load_flight_config(user)
    # a bad value in the vehicle file itself still names the vehicle file
    (tmp_path / "v.yaml").write_text((REPO / "config/vehicles/paper_3kg.yaml").read_text() + "\nmass_kg: -2\n")
    user.write_text(f"extends: {DEFAULT}\nvehicle: v.yaml\n")
    with pytest.raises(ConfigError, match=rf"^{tmp_path / 'v.yaml'} \(via {user}\): vehicle.mass_kg"):
        load_config(user)
    # a key set in the preset it extends names that preset
    (tmp_path / "base.yaml").write_text(f"extends: {DEFAULT}\nattitude: {{gamma1: -3}}\n")
    user.write_text("extends: base.yaml\nposition: {m: [1, 1, 1]}\n")
    with pytest.raises(ConfigError, match=rf"^{tmp_path / 'base.yaml'} \(via {user}\): attitude.gamma1"):
        load_config(user)
    # a failing extends names the file that holds it
    user.write_text("extends: nothere.yaml\n")
    with pytest.raises(ConfigError, match=rf"^{user}: extends: {tmp_path / 'nothere.yaml'}: cannot read"):
        load_config(user)
    user.write_text(f"extends: {DEFAULT}\nvehicle: nov.yaml\n")
    with pytest.raises(ConfigError, match=rf"^{user}: vehicle: {tmp_path / 'nov.yaml'}: cannot read"):
        load_config(user)


def test_a_preset_without_extends_gets_a_note_the_bundled_ones_do_not(tmp_path, capsys):
    from offboard.config import defaults_note

    own = tmp_path / "own.yaml"
    own.write_text("attitude: {gamma1: 3}\n")
    note = defaults_note(own)
    assert note and "no extends" in note and "built-in defaults" in note
    assert defaults_note(REPO / "config" / "paper.yaml") is None
    assert defaults_note(DEFAULT) is None
    assert cli.main(["simulate", "--config", str(own), "--duration", "0.05", "--json"]) == 0
    assert f"offboard: note: {own} has no extends" in capsys.readouterr().err


# --- demo: --set on both sides, the rate said -----------------------------------------------

def test_demo_set_of_a_vehicle_key_goes_to_the_bundled_vehicle_too():
    from offboard.cli.flight_run import vehicle_command
    from offboard.cli.fly import demo_vehicle_sets

    said = []
    extra = demo_vehicle_sets(["vehicle.mass_kg=4.5", "attitude.gamma1=3", "sim.plant_mass_scale=1.1",
                               "mission.on_done=hold"], said.append)
    assert extra == ("--set", "vehicle.mass_kg=4.5", "--set", "sim.plant_mass_scale=1.1")
    assert said == ["--set vehicle.mass_kg: applied to the controller's model and to the bundled vehicle",
                    "--set sim.plant_mass_scale: applied to the controller's model and to the bundled vehicle"]
    cmd = vehicle_command(14550, "px4", str(DEFAULT), extra=extra)
    assert cmd[-4:] == ["--set", "vehicle.mass_kg=4.5", "--set", "sim.plant_mass_scale=1.1"]
    # and the vehicle takes them: its config has the 4.5 kg
    from sim_bridge.cli import build_parser as vehicle_parser

    args = vehicle_parser().parse_args(cmd[3:])
    assert load_config(args.config, args.set).vehicle.mass_kg == 4.5


# --- link ------------------------------------------------------------------------------------

def test_fly_waits_long_enough_for_a_booting_px4():
    assert LinkParams().heartbeat_timeout_s >= 30.0


# --- plots -----------------------------------------------------------------------------------

def test_flight_time_axis_is_monotonic_through_takeoff_and_fly():
    from offboard.flight.cycle import flight_time_axis

    # the reference clock: TAKEOFF from -3 up to +1 (its settle time), then FLY restarts at 0
    phase = np.array([PHASE_CODE[Phase.ARM]] * 2 + [PHASE_CODE[Phase.TAKEOFF]] * 5 + [PHASE_CODE[Phase.FLY]] * 3
                     + [PHASE_CODE[Phase.LAND]] * 2, dtype=float)
    tv = np.array([np.nan, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])
    t_ref = np.array([np.nan, np.nan, -3, -2, -1, 0, 1, 0, 1, 2, 2, 2], dtype=float)
    cols = flight_time_axis({"phase": phase, "t_vehicle": tv, "t": t_ref}, fly0=6.0)
    t = cols["t"]
    assert np.isnan(t[0]) and t[7] == 0.0 and t[2] == -5.0
    assert np.all(np.diff(t[1:]) > 0)
    # never reached FLY: from the first tracked cycle
    t2 = flight_time_axis({"phase": phase[:5], "t_vehicle": tv[:5], "t": t_ref[:5]}, fly0=None)["t"]
    np.testing.assert_allclose(t2[2:], [0.0, 1.0, 2.0])


def test_plot_of_a_flight_log_shows_what_the_flight_drew_and_reads_old_logs(tmp_path):
    from offboard.lab.plots import flight_rows

    n = 8
    phase = np.array([2, 4, 4, 5, 5, 5, 7, 7], dtype=float)  # ARM, TAKEOFF, FLY, LAND
    cols = {"t": np.arange(n, dtype=float) - 3, "phase": phase, "e_pos": np.zeros((n, 3))}
    cols["e_pos"][0] = np.nan
    rows = flight_rows(cols)
    np.testing.assert_array_equal(rows["t"], [-2.0, -1.0, 0.0, 1.0, 2.0])
    # the phase name is written beside the code; an older log without it reads the same
    new = {**cols, "phase_name": np.array([Phase.ARM.value] + ["TAKEOFF"] * 2 + ["FLY"] * 3 + ["LAND"] * 2)}
    write_csv(tmp_path / "new.csv", new)
    write_csv(tmp_path / "old.csv", cols)
    header = (tmp_path / "new.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["t", "phase"] and "phase_name" in header
    back = read_csv(tmp_path / "new.csv")
    assert list(back["phase_name"]) == list(new["phase_name"])
    np.testing.assert_array_equal(flight_rows(back)["t"], flight_rows(read_csv(tmp_path / "old.csv"))["t"])


def test_plot_without_matplotlib_is_one_line(files, monkeypatch, capsys):
    import offboard.lab.plots as plots

    monkeypatch.setattr(plots, "have_matplotlib", lambda: False)
    assert cli.main(["plot", str(files / "log.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install" in err[0] and "plots" in err[0]


def test_figures_keep_equal_lines_apart_and_every_label_inside(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import offboard.lab.plots as plots

    figs = {}

    def keep(fig, path, plt):
        fig.tight_layout()
        figs[path.name] = fig
        return path
    monkeypatch.setattr(plots, "_save", keep)
    n = 50
    t = np.linspace(0, 5, n)
    cols = {"t": t, "pos": np.zeros((n, 3)), "ref_pos": np.zeros((n, 3)), "q": np.tile([1.0, 0, 0, 0], (n, 1)),
            "q_d": np.tile([1.0, 0, 0, 0], (n, 1)), "torque": np.zeros((n, 3)), "thrust_n": np.full(n, 29.4),
            "K_hat": np.ones((n, 3)), "n_hat": np.ones((n, 3)), "e_pos": np.zeros((n, 3)),
            "e_att": np.full((n, 3), 1e-3), "s": np.full((n, 3), 1e-2)}
    cols["pos"][:, 2] = cols["ref_pos"][:, 2] = -np.linspace(0, 3, n)
    plots.write_plots(cols, tmp_path)
    k_ax = figs["fig3_adaptive.png"].axes[0]
    styles = {(ln.get_linestyle(), str(ln.get_marker())) for ln in k_ax.get_lines()}
    assert len(styles) == 3  # k1, k2, k3 equal: still three different lines
    fig4 = figs["fig4_errors_path.png"]
    fig4.canvas.draw()
    r = fig4.canvas.get_renderer()
    ax3 = next(a for a in fig4.axes if a.name == "3d")
    box = ax3.zaxis.label.get_window_extent(r)
    assert ax3.get_zlabel() == "altitude [m]"
    assert 0 <= box.x0 and box.x1 <= fig4.bbox.x1  # not cut off at the right edge
    assert all(a.get_ylabel() for a in fig4.axes if a.name != "3d")


# --- the take-off hands over to the trajectory without a jump ---------------------------------

def _state(pos, t, vel=(0.0, 0.0, 0.0)):
    return vehicle_state(pos, vel=vel, t=t)


def test_takeoff_ends_with_the_trajectorys_velocity_and_acceleration():
    traj = PaperTrajectory()
    first = traj.sample(0.0)
    assert np.linalg.norm(first.acc_ned_m_s2) > 0.1  # the paper's trajectory does not start at rest
    m = Mission(MissionParams(), "px4", traj, 5.0)
    m.step(Observation(now_s=0.0, state=_state((0, 0, 0), 0.0), fresh=True, armed=True, mode="OFFBOARD"))
    m._ground_start = False
    m._hold_ref = HoverTrajectory((0.0, 0.0, -1.0), 0.0)
    m._enter(Phase.TAKEOFF, 0.0)
    acts, dt = [], 0.01
    for i in range(1, 4000):
        act = m.step(Observation(now_s=i * dt, state=_state(
            acts[-1].reference.pos_ned_m if acts else (0, 0, -1), i * dt), fresh=True, armed=True, mode="OFFBOARD"))
        acts.append(act)
        if act.phase == Phase.FLY:
            break
    last, fly = acts[-2], acts[-1]
    assert last.phase == Phase.TAKEOFF and fly.phase == Phase.FLY
    # one 10 ms step apart: what the reference moves in that time (ending at rest: 0.165 m/s^2)
    for key, tol in (("pos_ned_m", 2e-3), ("vel_ned_m_s", 2e-3), ("acc_ned_m_s2", 0.03)):
        jump = np.linalg.norm(getattr(fly.reference, key) - getattr(last.reference, key))
        assert jump < tol, (key, jump)
    # the lead-in stays within a few centimetres of the start point
    lead = np.array([a.reference.pos_ned_m for a in acts if a.phase == Phase.TAKEOFF])[-100:]
    assert np.abs(lead - first.pos_ned_m).max() < 0.05


# --- Monte Carlo ----------------------------------------------------------------------------

def test_monte_carlo_counts_every_miss_as_a_failure_with_its_reason():
    sset = cmp.load_scenarios(REPO / "config" / "scenarios.yaml")
    mc = MC.monte_carlo(sset, 1, ["abc_aftsmc"], "paper", duration_s=1.0, seed=0, jobs=1,
                         spec=MC.MonteCarloSpec(success_rmse_m=1e-9))
    s = mc["stats"]["abc_aftsmc"]
    assert s["success_rate"] == 0.0 and s["failures"] == 1
    assert sum(s["failure_reasons"].values()) == 1
    table = MC.monte_carlo_table(mc)
    assert "| 0% | 1 |" in table and ("settled RMSE > 1e-09 m" in table or "no settled RMSE" in table
                                      or any(k in table for k in s["failure_reasons"]))
    assert not math.isnan(s["runs"])


@pytest.mark.parametrize("preset", ["config/default.yaml", "config/px4-sih.yaml", "config/ardupilot-sitl.yaml"])
def test_demo_loads_its_preset_once(preset):
    """The demo's note reads the preset's own rate from the YAML tree, and the real-time
    priority is a typed replace: both equal what a second full load gave."""
    from offboard.cli.flight_run import load_flight, preset_rate_hz, with_realtime_priority

    sets = ["controller.output=attitude", "controller.rate_hz=100"]
    assert preset_rate_hz(preset) == load_flight(preset, []).base.controller.rate_hz
    assert with_realtime_priority(load_flight(preset, sets), 20) == load_flight(
        preset, sets + ["controller.realtime_priority=20"])
    assert with_realtime_priority(load_flight(preset, sets), 20) != load_flight(preset, sets)
