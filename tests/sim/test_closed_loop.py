"""Closed-loop checks of the acceptance figures (in-process, no network)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from offboard.config import load_config
from sim_bridge.physics.closed_loop import run_closed_loop

from conftest import REPO

PAPER = REPO / "config" / "paper.yaml"
DEFAULT = REPO / "config" / "default.yaml"


@pytest.fixture(scope="module")
def paper_run():
    return run_closed_loop(load_config(PAPER), duration_s=60.0)


@pytest.mark.slow
def test_paper_preset_converges(paper_run):
    f = paper_run.figures
    a = paper_run.record.array
    t = a("t")
    att = np.linalg.norm(a("e_att"), axis=1)
    err = np.linalg.norm(a("e_pos"), axis=1)
    assert not f.nan
    assert att[t >= 5.0].max() < 1e-3  # attitude error below 1e-3 after 5 s
    assert f.att_err_max_settled < 1e-3
    # adaptive gains bounded (and below their clamps: the paper preset's clamps are wide)
    assert np.all(np.isfinite(a("K_hat"))) and f.K_hat_max < 1000.0
    assert f.n_hat_max < 1000.0
    # position error shrinking from the initial offset (5.7 m)
    assert err[0] == pytest.approx(math.sqrt(33.0), rel=1e-6)
    assert err[t >= 20].max() < 0.1 * err[0]
    windows = [err[(t >= a) & (t < b)].mean() for a, b in ((0, 2), (2, 5), (5, 10), (10, 15))]
    assert windows == sorted(windows, reverse=True)
    # afterwards what is left is the altitude offset below (it follows the slow mass change)
    assert err[t >= 20].max() < 0.12
    # the paper's law leaves a steady altitude offset (no term cancels the mass error, D11):
    # the vehicle flies below the climbing reference by several centimetres
    assert -0.15 < f.alt_offset_settled_m < -0.03


@pytest.mark.slow
def test_default_preset_tracks_the_paper_scenario_within_a_centimetre():
    f = run_closed_loop(load_config(DEFAULT), duration_s=60.0).figures
    assert not f.nan
    assert f.pos_rmse_settled_m < 0.01
    assert abs(f.alt_offset_settled_m) < 0.005  # D11 removes the paper's offset
    assert f.ground_contacts == 0


@pytest.mark.slow
def test_tanh_cuts_torque_total_variation_over_100_times(paper_run):
    sign = run_closed_loop(load_config(PAPER, ["attitude.switch=sign"]), duration_s=60.0).figures
    tanh = paper_run.figures
    assert not sign.nan
    assert sign.torque_tv > 100.0 * tanh.torque_tv


@pytest.mark.slow
@pytest.mark.parametrize("rpy", ["170,0,0", "0,-170,0"])
def test_default_preset_recovers_from_nearly_upside_down_with_motor_limits(rpy):
    cfg = load_config(DEFAULT, ["trajectory.type=hover", "trajectory.center_ned_m=[0,0,-50]",
                                "sim.initial.pos_ned_m=[0,0,-50]", f"sim.initial.rpy_deg=[{rpy}]",
                                "sim.motors=true"])
    r = run_closed_loop(cfg, duration_s=8.0)
    a = r.record.array
    t = a("t")
    att = np.linalg.norm(a("e_att"), axis=1)
    assert att[0] > math.sin(math.radians(160) / 2)  # it really starts ~170 degrees off
    assert att[t >= 3.0].max() < 0.01
    assert not r.figures.nan
    assert r.figures.ground_contacts == 0
    assert 0.5 < r.figures.altitude_lost_m < 40.0  # reported, and far from the ground
    assert r.figures.saturated_fraction > 0.0  # the rotor limits were really in play


@pytest.mark.slow
def test_D14_anti_windup_keeps_a_light_vehicle_out_of_a_saturation_limit_cycle():
    """A Monte Carlo draw of `offboard compare` (paper scenario, seed 0, draw 3): plant 17 %
    lighter and 13 % more inertia than the controller's model, 23 deg roll, 0.9 m off, rotor
    limits. Without D14 K_hat and n_hat wind up against the rotor limits and it never settles."""
    draw = ["sim.initial.pos_ned_m=[-0.568819, 0.286119, -1.71252]", "sim.initial.vel_ned_m_s=[0.1886, -0.324178, -0.216762]",
            "sim.initial.rpy_deg=[23.4165, -16.3705, 7.39123]", "sim.plant_mass_scale=0.833606",
            "sim.plant_inertia_scale=1.13306", "sim.force_disturbance_ned_n=[0.35738, -1.20832, 0.0]", "sim.seed=3"]
    on = run_closed_loop(load_config(DEFAULT, draw), duration_s=30.0).figures
    off = run_closed_loop(load_config(DEFAULT, draw + ["attitude.anti_windup=false", "position.anti_windup=false"]),
                          duration_s=30.0).figures
    assert on.pos_rmse_settled_m < 0.03 and on.att_err_max_settled < 0.05 and not on.nan and on.ground_contacts == 0
    # without D14: saturated nearly throughout and outside the Monte Carlo's success bound (0.1 m)
    assert off.pos_rmse_settled_m > 0.1 and off.saturated_fraction > 0.5


def test_paper_bias_extension_removes_the_altitude_offset():
    base = ["sim.settle_time_s=30"]
    off = run_closed_loop(load_config(PAPER, base), duration_s=45.0).figures
    on = run_closed_loop(load_config(PAPER, base + ["position.bias_enabled=true"]), duration_s=45.0).figures
    assert abs(on.alt_offset_settled_m) < 0.25 * abs(off.alt_offset_settled_m)


def test_reaching_time_is_reported_with_the_paper_bound():
    # sign() at 1 kHz chatters with |s| ~ K_hat dt, so the threshold is set above that band
    f = run_closed_loop(load_config(PAPER, ["attitude.switch=sign", "acceptance.reach_threshold=0.1"]),
                        duration_s=3.0).figures
    # with sign(), eq. (t9) bounds the time to reach s = 0 for the nominal plant
    assert f.reach_time_s is not None and f.reach_time_bound_s is not None
    assert f.reach_time_s <= f.reach_time_bound_s
    assert f.reach_bound_holds is True


def test_sensor_noise_is_seeded():
    over = ["sim.noise_pos_m=0.01", "sim.noise_att_rad=0.002", "sim.seed=3"]
    a = run_closed_loop(load_config(DEFAULT, over), duration_s=2.0).figures
    b = run_closed_loop(load_config(DEFAULT, over), duration_s=2.0).figures
    c = run_closed_loop(load_config(DEFAULT, over[:-1] + ["sim.seed=4"]), duration_s=2.0).figures
    assert a.pos_rmse_m == b.pos_rmse_m
    assert a.pos_rmse_m != c.pos_rmse_m


# --- the command line -------------------------------------------------------------------------

JSON_KEYS = {"pos_rmse_m", "pos_rmse_settled_m", "final_pos_err_m", "att_err_max_settled", "reach_time_s",
             "reach_time_bound_s", "torque_tv", "K_hat_max", "n_hat_max", "saturated_fraction", "nan", "wall_s",
             "sim_s"}


def _offboard(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "offboard.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def test_simulate_json_and_out(tmp_path):
    p = _offboard("simulate", "--config", str(DEFAULT), "--duration", "3", "--json", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert JSON_KEYS <= set(d)
    assert d["sim_s"] == pytest.approx(3.0) and d["nan"] is False
    rows = (tmp_path / "simulate.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 250 + 1  # header + every control step at 250 Hz (t = 0 included)
    for name in ("fig1_tracking.png", "fig2_inputs.png", "fig3_adaptive.png", "fig4_errors_path.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the CSV reads back into the same figures
    from offboard.flight.logio import read_csv

    cols = read_csv(tmp_path / "simulate.csv")
    rms = float(np.sqrt(np.mean(np.sum(cols["e_pos"] ** 2, axis=1))))
    assert rms == pytest.approx(d["pos_rmse_m"], rel=1e-9)
    p = _offboard("plot", str(tmp_path / "simulate.csv"), "--out", str(tmp_path / "replot"))
    assert p.returncode == 0, p.stderr
    assert len(list((tmp_path / "replot").glob("*.png"))) == 4


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--config", "no/such.yaml"], "no/such.yaml"),
    (["simulate", "--set", "attitude.gama1=3"], "attitude.gama1"),
    (["simulate", "--set", "attitude.gamma1=-3"], "attitude.gamma1"),
    (["simulate", "--set", "attitude.switch=foo"], "attitude.switch"),
    (["simulate", "--duration", "-1"], "--duration"),
    (["simulate", "--bogus"], "--bogus"),
    (["plot", "no_such.csv"], "no_such.csv"),
])
def test_user_errors_are_one_line_exit_2(args, needle, tmp_path):
    p = _offboard(*args, cwd=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert needle in lines[0] and "Traceback" not in p.stderr


def test_bad_vehicle_file_is_named(tmp_path):
    (tmp_path / "v.yaml").write_text("mass_kg: -1\n")
    (tmp_path / "c.yaml").write_text(f"extends: {DEFAULT}\nvehicle: v.yaml\n")
    p = _offboard("simulate", "--config", str(tmp_path / "c.yaml"), cwd=tmp_path)
    assert p.returncode == 2
    assert "v.yaml" in p.stderr and "mass_kg" in p.stderr
