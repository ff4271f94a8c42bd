"""One controller interface (offboard.control.base.Controller), the registry by name
(offboard.controllers) and ``--controller``: every built-in controller is one, each can be
held on the ground without winding up, a user's class written outside the package flies the
bundled vehicle over MAVLink, and every mistake in naming one is a single line, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.base import Controller, missing_members
from offboard.controllers import BUILTIN, CONTROLLERS, ControllerError, make_controller
from offboard.core.types import Reference

from conftest import REPO, vehicle_state

EXAMPLE = "docs/examples/pd_controller.py:PDController"


@pytest.fixture(scope="module")
def cfg():
    return load_config(REPO / "config" / "default.yaml")


def _state(t, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    return vehicle_state(pos, w=w, vel=vel, t=t)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_builtin_is_a_controller_named_as_registered(cfg, name):
    ctrl = make_controller(name, cfg)
    assert isinstance(ctrl, Controller) and missing_members(ctrl) == []
    assert ctrl.name == name
    out = ctrl.update(_state(0.0, pos=(0.1, 0.0, -1.0)), Reference(np.array([0.0, 0.0, -1.0]), np.zeros(3),
                                                                   np.zeros(3)), 0.0)
    # level at hover, 0.1 m north of the reference: about the hover thrust, and a nose-up pitch rate
    # (positive in FRD) to accelerate south, with no roll
    assert out.valid and out.thrust_n == pytest.approx(cfg.vehicle.mass_kg * cfg.gravity_m_s2, rel=0.02)
    assert out.rate_cmd_frd_rad_s[1] > 0.0 and abs(out.rate_cmd_frd_rad_s[0]) < 1e-9


@pytest.mark.parametrize("name", CONTROLLERS)
def test_holding_on_the_ground_winds_nothing_up(cfg, name):
    """Two held steps or three hundred (3 s on the ground, the reference 1 m up and climbing):
    the first steps after lift-off are the same to the last bit."""
    ref = Reference(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -0.5]), np.zeros(3))
    outs = []
    for n_hold in (2, 300):
        c = make_controller(name, cfg)
        for k in range(n_hold):
            c.update(_state(0.01 * k), ref, 0.01 if k else 0.0, hold=True)
        row = []
        for j, (z, vz) in enumerate(((-0.05, -0.2), (-0.06, -0.25))):
            o = c.update(_state(0.01 * (n_hold + j), pos=(0.0, 0.0, z), vel=(0.0, 0.0, vz), w=(0.01, 0.0, 0.0)),
                         ref, 0.01)
            row += [o.thrust_n, *o.torque_frd_nm, *o.rate_cmd_frd_rad_s]
        outs.append(row)
    assert outs[0] == outs[1]


def test_the_hold_check_can_fail(cfg):
    """Without the hold, 300 steps on the ground wind the D21 observer up: the check above
    would see it (thrust tens of newtons apart)."""
    ref = Reference(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -0.5]), np.zeros(3))
    thrust = []
    for n in (2, 300):
        c = make_controller("abc_aftsmc", cfg)
        for k in range(n):
            c.update(_state(0.01 * k), ref, 0.01 if k else 0.0)
        thrust.append(c.update(_state(0.01 * n, pos=(0.0, 0.0, -0.05)), ref, 0.01).thrust_n)
    assert abs(thrust[0] - thrust[1]) > 1.0


def test_paper_row_flies_the_paper_laws(cfg):
    ours, paper = make_controller("abc_aftsmc", cfg), make_controller("abc_aftsmc_paper", cfg)
    assert paper.name == "abc_aftsmc_paper" and paper.attitude_gains != ours.attitude_gains
    assert paper.vehicle == ours.vehicle


def test_the_cascade_is_built_from_the_vehicle_and_its_gains_alone(cfg):
    """``Cascade(vehicle, position, attitude, g)`` (the library's constructor) and
    ``Cascade.from_config(cfg)`` fly the same steps to the bit; the cascade keeps no preset."""
    from offboard.control.cascade import Cascade

    a = Cascade(cfg.vehicle, cfg.position, cfg.attitude, cfg.gravity_m_s2)
    b = Cascade.from_config(cfg)
    assert not hasattr(a, "cfg")
    ref = Reference(np.array([0.3, -0.2, -1.0]), np.zeros(3), np.zeros(3), yaw_rad=0.2)
    for n in range(50):
        st = _state(0.01 * n, pos=(0.01 * n, 0.0, -0.9), vel=(0.1, 0.0, 0.0), w=(0.02, -0.01, 0.0))
        oa, ob = a.update(st, ref, 0.01), b.update(st, ref, 0.01)
        assert oa.thrust_n == ob.thrust_n and np.array_equal(oa.torque_frd_nm, ob.torque_frd_nm)
        assert np.array_equal(oa.q_d_wxyz, ob.q_d_wxyz) and np.array_equal(oa.rate_cmd_frd_rad_s, ob.rate_cmd_frd_rad_s)


def test_registry_lists_the_classes_it_builds(cfg):
    for name, (module, cls, about) in BUILTIN.items():
        assert type(make_controller(name, cfg)).__name__ == cls and about
        assert module.startswith("offboard.control.")


def test_a_user_class_is_built_by_from_config_and_checked(cfg, tmp_path):
    (tmp_path / "mine.py").write_text(textwrap.dedent("""
        class NoAttitude:
            name = "no_attitude"
            built_with = None
            def __init__(self, mass):
                self.mass = mass
            @classmethod
            def from_config(cls, cfg):
                return cls(cfg.vehicle.mass_kg)
            def reset(self):
                pass
            def update(self, state, ref, dt_s, *, hold=False):
                raise NotImplementedError
        class NoUpdate:
            name = "x"
            def __init__(self, cfg):
                pass
            def reset(self):
                pass
        class Broken:
            def __init__(self, cfg):
                raise KeyError("vehicle.wing_span")
    """))
    path = str(tmp_path / "mine.py")
    ctrl = make_controller(f"{path}:NoAttitude", cfg, members=("name", "reset", "update"))
    assert ctrl.mass == cfg.vehicle.mass_kg
    with pytest.raises(ControllerError, match=r"NoAttitude is not a controller: it lacks update_attitude\(\)"):
        make_controller(f"{path}:NoAttitude", cfg)
    with pytest.raises(ControllerError, match=r"lacks update\(\), update_attitude\(\)"):
        make_controller(f"{path}:NoUpdate", cfg)
    with pytest.raises(ControllerError, match=r"could not be built from the config: KeyError: 'vehicle.wing_span'"):
        make_controller(f"{path}:Broken", cfg)
    with pytest.raises(ControllerError, match=r"has no class 'Nope'"):
        make_controller(f"{path}:Nope", cfg)


@pytest.mark.parametrize("law, message", [
    ("nope", "--controller: unknown controller 'nope' (known: abc_aftsmc, "),
    ("no_such_module_here:Cls", "--controller: no module named 'no_such_module_here'"),
    ("missing_file.py:Cls", "--controller: 'missing_file.py': no such file"),
    ("docs/examples/pd_controller.py:Nope", "has no class 'Nope'"),
    ("offboard.core.geometry:np", "has no class 'np'"),
])
def test_a_wrong_controller_is_one_line_exit_2(tmp_path, law, message):
    p = subprocess.run([sys.executable, "-m", "offboard", "simulate", "--controller", law, "--duration", "1"],
                       capture_output=True, text=True, cwd=tmp_path if "docs/" not in law else REPO, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_a_law_in_the_preset_names_the_file(tmp_path):
    preset = tmp_path / "mine.yaml"
    preset.write_text(f"extends: {REPO / 'config' / 'default.yaml'}\ncontroller:\n  law: nope\n")
    p = subprocess.run([sys.executable, "-m", "offboard", "simulate", "--config", str(preset), "--duration", "1"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and p.stderr.strip() == (
        f"offboard: error: {preset}: controller.law: unknown controller 'nope' (known: "
        f"{', '.join(CONTROLLERS)}; or module:Class for your own)")


def test_the_example_controller_simulates_within_two_centimetres():
    p = subprocess.run([sys.executable, "-m", "offboard", "simulate", "--controller", EXAMPLE, "--json"],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    fig = json.loads(p.stdout)
    assert fig["controller"] == EXAMPLE
    assert fig["pos_rmse_settled_m"] < 0.02 and fig["final_pos_err_m"] < 0.05


def test_controllers_command_lists_the_registry():
    p = subprocess.run([sys.executable, "-m", "offboard", "controllers", "--json"], capture_output=True, text=True,
                       cwd=REPO, timeout=60)
    assert p.returncode == 0
    assert [c["name"] for c in json.loads(p.stdout)["controllers"]] == list(CONTROLLERS)


@pytest.mark.parametrize("law", ["px4_cascade", "indi", EXAMPLE])
def test_demo_flies_the_bundled_vehicle_with_another_controller(tmp_path, law):
    """Over MAVLink (real UDP on loopback, the bundled vehicle a subprocess), from the ground to
    a landing: a baseline, the INDI row and a class written outside the package."""
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "offboard", "demo", "--controller", law, "--duration", "8", "--json",
                        "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    fig = json.loads(p.stdout)
    assert fig["controller"] == law and fig["output"] == "rates"
    assert fig["accepted"] and fig["exit_reason"] == "landed", (fig["exit_reason"], fig["pos_rmse_settled_m"])
    assert fig["pos_rmse_settled_m"] < 0.05
    assert json.loads((out / "summary.json").read_text())["controller"] == law
