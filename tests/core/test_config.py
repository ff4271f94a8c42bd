"""offboard.config (YAML -> frozen dataclasses) and offboard.core.params (the dataclasses).

Every user mistake must be a ``ConfigError`` whose text is one line naming the file and
the dotted key (docs/architecture.md, "Edges").
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.config import (
    ConfigError,
    apply_overrides,
    build,
    config_to_dict,
    load_config,
    load_vehicle,
    parse_override,
    replace_path,
)
from offboard.flight.mavlink_flight import RATE_LOOP_BANDWIDTH_RAD_S  # a PX4-tuned rate loop (docs/control.md, "Presets and tuning")
from offboard.core.params import (
    AttitudeGains,
    Config,
    PositionGains,
    SimConfig,
    TrajectoryConfig,
    VehicleParams,
)
from conftest import REPO


# --- helpers -------------------------------------------------------------------------------

def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def names_file(msg: str, path: Path) -> bool:
    return str(path) in msg or str(path.resolve()) in msg


def config_error(path: Path, *, overrides: typing.Sequence[str] = ()) -> str:
    """Load, expect a ConfigError, check it is one line, return its text."""
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides=overrides)
    msg = str(info.value)
    assert "\n" not in msg and "\r" not in msg, msg
    return msg


def assert_error(path: Path, text: str, *needles: str, file: Path | None = None) -> str:
    """Write ``text`` to ``path``; loading it must fail naming the file and every needle."""
    write(path, text)
    msg = config_error(path)
    assert names_file(msg, file or path), msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    return msg


def bounded_fields(cls: type, prefix: str = "") -> typing.Iterator[tuple[str, typing.Any, dict]]:
    """(dotted YAML key, type, bounds) of every field of ``cls`` that has gt/ge/lt/le."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f.metadata.get("key", f.name)
        dotted = f"{prefix}.{key}" if prefix else key
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            yield from bounded_fields(tp, dotted)
            continue
        bounds = {k: f.metadata[k] for k in ("gt", "ge", "lt", "le") if k in f.metadata}
        if bounds:
            yield dotted, tp, bounds


def _scalar_and_len(tp: typing.Any) -> tuple[typing.Any, int | None]:
    """(element type, tuple length or None) of float, int, Vec3, Optional[...]."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) is typing.Union or type(tp).__name__ == "UnionType":
        return _scalar_and_len(args[0])
    if typing.get_origin(tp) is tuple:
        return args[0], len(args)
    return tp, None


def _out_of_bounds_cases() -> list[tuple[str, str]]:
    cases = []
    for dotted, tp, bounds in bounded_fields(Config):
        scalar, n = _scalar_and_len(tp)
        for op, b in bounds.items():
            bad = {"gt": b, "lt": b, "ge": b - 1, "le": b + 1}[op]
            bad = int(bad) if scalar is int else float(bad)
            value = [bad] * n if n else bad
            cases.append((dotted, json.dumps(value)))
    return cases


OUT_OF_BOUNDS = _out_of_bounds_cases()


# --- params.py on its own ------------------------------------------------------------------

def test_params_defaults_are_valid_and_frozen():
    cfg = Config()
    assert cfg.gravity_m_s2 == 9.8
    assert cfg.attitude.r == pytest.approx(0.6)
    assert cfg.position.tilt_max_rad == pytest.approx(math.radians(60.0))
    assert cfg.trajectory.yaw_rad == 0.0
    v = cfg.vehicle
    assert v.thrust_max_n == pytest.approx(4.0 * v.rotor_thrust_coeff * v.rotor_speed_max_rad_s**2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.attitude.gamma1 = 3.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gravity_m_s2 = 9.81  # type: ignore[misc]


def test_params_cross_field_checks_raise_value_error():
    with pytest.raises(ValueError, match="^n: "):
        AttitudeGains(n=5, l=5)
    with pytest.raises(ValueError, match="^rotor_speed_min_rad_s: "):
        VehicleParams(rotor_speed_min_rad_s=10.0, rotor_speed_max_rad_s=10.0)
    assert AttitudeGains(n=1, l=2).r == 0.5


def test_every_field_type_is_supported_by_the_loader():
    # build() raises TypeError for a field type it does not know; the round trip visits all
    assert build(Config, config_to_dict(Config())) == Config()


# --- loading a valid file ------------------------------------------------------------------

VALID = """\
gravity_m_s2: 9.80665
controller:
  rate_hz: 250
  output: attitude
position:
  m: [1, 2.5, 3]
  bias_enabled: true
  yaw_deg: null
  tilt_max_deg: 35
attitude:
  gamma1: 12.5
  n: 1
  l: 3
  switch: sat
  lambda: 7
  torque_max_nm: [0.5, 0.5, 0.2]
trajectory:
  type: waypoints
  waypoints_ned_m:
    - [0, 0, -1]
    - [1.5, 2, -3]
sim:
  seed: 42
  initial:
    rpy_deg: [0, 0, 90]
  param_variation:
    enabled: false
    mapping: [none, mass, izz, none]
"""


def test_valid_file_loads_into_frozen_dataclasses(tmp_path):
    cfg = load_config(write(tmp_path / "c.yaml", VALID))
    assert isinstance(cfg, Config)
    assert cfg.gravity_m_s2 == 9.80665
    assert cfg.controller.rate_hz == 250.0 and isinstance(cfg.controller.rate_hz, float)
    assert cfg.controller.output == "attitude"
    assert cfg.position.m == (1.0, 2.5, 3.0) and all(isinstance(x, float) for x in cfg.position.m)
    assert cfg.position.bias_enabled is True
    assert cfg.position.yaw_deg is None
    assert cfg.position.tilt_max_rad == pytest.approx(math.radians(35.0))
    a = cfg.attitude
    assert (a.gamma1, a.n, a.l, a.switch, a.lambda_) == (12.5, 1, 3, "sat", 7.0)
    assert isinstance(a.n, int)
    assert a.torque_max_nm == (0.5, 0.5, 0.2)
    assert cfg.trajectory.type == "waypoints"
    assert cfg.trajectory.waypoints_ned_m == ((0.0, 0.0, -1.0), (1.5, 2.0, -3.0))
    assert cfg.sim.seed == 42
    assert cfg.sim.initial.rpy_deg == (0.0, 0.0, 90.0)
    assert cfg.sim.param_variation.enabled is False
    assert cfg.sim.param_variation.mapping == ("none", "mass", "izz", "none")
    for section in (cfg, cfg.attitude, cfg.sim.initial):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(section, dataclasses.fields(section)[0].name, None)


def test_defaults_fill_missing_keys(tmp_path):
    cfg = load_config(write(tmp_path / "c.yaml", "attitude:\n  gamma1: 12\n"))
    assert cfg.attitude == dataclasses.replace(AttitudeGains(), gamma1=12.0)
    assert cfg.position == PositionGains()
    assert cfg.sim == SimConfig()
    assert dataclasses.replace(cfg, attitude=AttitudeGains()) == Config()


def test_empty_file_is_all_defaults(tmp_path):
    assert load_config(write(tmp_path / "c.yaml", "")) == Config()
    assert load_config(write(tmp_path / "d.yaml", "# only a comment\n")) == Config()


def test_scientific_notation_is_a_number(tmp_path):
    # PyYAML's YAML 1.1 rules would read 1e-5 as a string; rotor coefficients need it
    text = "vehicle:\n  rotor_thrust_coeff: 1e-5\n  rotor_drag_coeff: 1.6E-7\n  rotor_speed_max_rad_s: 1.2e3\n"
    v = load_config(write(tmp_path / "c.yaml", text)).vehicle
    assert (v.rotor_thrust_coeff, v.rotor_drag_coeff, v.rotor_speed_max_rad_s) == (1e-5, 1.6e-7, 1200.0)
    cfg = load_config(tmp_path / "c.yaml", overrides=["vehicle.rotor_thrust_coeff=2e-5"])
    assert cfg.vehicle.rotor_thrust_coeff == 2e-5
    # a quoted number stays a string
    assert_error(tmp_path / "q.yaml", "attitude:\n  gamma1: '1e3'\n", "attitude.gamma1", "number")


# --- extends -------------------------------------------------------------------------------

def test_extends_deep_merges(tmp_path):
    write(tmp_path / "base.yaml", "attitude:\n  gamma1: 20\n  gamma2: 40\n  switch: sign\nposition:\n  m: [1, 1, 1]\n")
    child = write(tmp_path / "child.yaml", "extends: base.yaml\nattitude:\n  gamma1: 12\n")
    cfg = load_config(child)
    assert cfg.attitude.gamma1 == 12.0  # the child's value
    assert cfg.attitude.gamma2 == 40.0 and cfg.attitude.switch == "sign"  # the parent's others
    assert cfg.position.m == (1.0, 1.0, 1.0)
    assert cfg.attitude.gamma3 == AttitudeGains().gamma3  # untouched by both: default


def test_extends_chain_relative_to_each_file_and_lists_replace(tmp_path, monkeypatch):
    write(tmp_path / "base.yaml", "position:\n  m: [1, 1, 1]\n  eta: [0.1, 0.2, 0.3]\nattitude:\n  gamma2: 5\n")
    write(tmp_path / "presets" / "mid.yaml", "extends: ../base.yaml\nposition:\n  m: [2, 2, 2]\n")
    leaf = write(tmp_path / "presets" / "deep" / "leaf.yaml", "extends: ../mid.yaml\nattitude:\n  gamma1: 3\n")
    monkeypatch.chdir(tmp_path / "presets" / "deep")  # paths are relative to the file, not cwd
    cfg = load_config(leaf)
    assert cfg.position.m == (2.0, 2.0, 2.0)  # a list is replaced, not merged
    assert cfg.position.eta == (0.1, 0.2, 0.3)
    assert (cfg.attitude.gamma1, cfg.attitude.gamma2) == (3.0, 5.0)


def test_extends_cycle_is_an_error(tmp_path):
    write(tmp_path / "a.yaml", "extends: b.yaml\n")
    write(tmp_path / "b.yaml", "extends: a.yaml\n")
    msg = config_error(tmp_path / "a.yaml")
    assert "cycle" in msg and "extends" in msg
    assert names_file(msg, tmp_path / "a.yaml") or names_file(msg, tmp_path / "b.yaml")
    write(tmp_path / "self.yaml", "extends: self.yaml\n")
    msg = config_error(tmp_path / "self.yaml")
    assert "cycle" in msg and names_file(msg, tmp_path / "self.yaml")


def test_extends_missing_or_not_a_name(tmp_path):
    msg = assert_error(tmp_path / "c.yaml", "extends: nowhere.yaml\n", "cannot read", file=tmp_path / "nowhere.yaml")
    assert "nowhere.yaml" in msg
    assert_error(tmp_path / "d.yaml", "extends: [a.yaml]\n", "extends")


def test_an_error_in_the_parent_names_the_child_or_parent_file(tmp_path):
    write(tmp_path / "base.yaml", "attitude:\n  gamma1: -1\n")
    child = write(tmp_path / "child.yaml", "extends: base.yaml\n")
    msg = config_error(child)
    assert "attitude.gamma1" in msg and names_file(msg, child)


# --- vehicle files -------------------------------------------------------------------------

def test_vehicle_file_relative_to_the_config_file(tmp_path, monkeypatch):
    write(tmp_path / "cfg" / "vehicles" / "x500.yaml", "name: x500\nmass_kg: 2.0\ninertia_kg_m2: [0.02, 0.02, 0.04]\n")
    cfg_path = write(tmp_path / "cfg" / "c.yaml", "vehicle: vehicles/x500.yaml\nattitude:\n  gamma1: 11\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config(cfg_path)
    assert cfg.vehicle == VehicleParams(name="x500", mass_kg=2.0, inertia_kg_m2=(0.02, 0.02, 0.04))
    assert cfg.attitude.gamma1 == 11.0
    assert load_vehicle(tmp_path / "cfg" / "vehicles" / "x500.yaml") == cfg.vehicle


def test_vehicle_file_from_a_parent_and_child_override(tmp_path):
    write(tmp_path / "vehicles" / "v.yaml", "name: v\nmass_kg: 2.0\narm_length_m: 0.2\n")
    write(tmp_path / "base.yaml", "vehicle: vehicles/v.yaml\n")
    child = write(tmp_path / "sub" / "child.yaml", "extends: ../base.yaml\nvehicle:\n  mass_kg: 2.5\n")
    v = load_config(child).vehicle
    assert (v.name, v.mass_kg, v.arm_length_m) == ("v", 2.5, 0.2)


def test_inline_vehicle_mapping(tmp_path):
    cfg = load_config(write(tmp_path / "c.yaml", "vehicle:\n  mass_kg: 1.25\n  frame: quad_plus\n"))
    assert (cfg.vehicle.mass_kg, cfg.vehicle.frame) == (1.25, "quad_plus")


@pytest.mark.parametrize(
    ("vehicle_text", "needles"),
    [
        ("mass_kg: -1\n", ("vehicle.mass_kg", "> 0")),
        ("mas_kg: 2\n", ("vehicle.mas_kg", "unknown key")),
        ("frame: hexa\n", ("vehicle.frame", "quad_x")),
        ("rotor_speed_min_rad_s: 900\nrotor_speed_max_rad_s: 800\n", ("vehicle.rotor_speed_min_rad_s",)),
        ("mass_kg: [2\n", ("not valid YAML", "line 2")),
        ("- 1\n", ("top level must be a mapping",)),
    ],
    ids=["range", "unknown", "literal", "cross-field", "yaml", "not-mapping"],
)
def test_an_error_inside_a_vehicle_file_names_the_vehicle_file(tmp_path, vehicle_text, needles):
    vfile = write(tmp_path / "vehicles" / "bad.yaml", vehicle_text)
    cfg_path = write(tmp_path / "c.yaml", "vehicle: vehicles/bad.yaml\n")
    msg = config_error(cfg_path)
    assert names_file(msg, vfile), msg
    for n in needles:
        assert n in msg, msg
    with pytest.raises(ConfigError) as info:
        load_vehicle(vfile)
    assert names_file(str(info.value), vfile) and "\n" not in str(info.value)


def test_missing_vehicle_file(tmp_path):
    cfg_path = write(tmp_path / "c.yaml", "vehicle: vehicles/none.yaml\n")
    msg = config_error(cfg_path)
    assert "none.yaml" in msg and "cannot read" in msg


# --- errors: one line, file and dotted key -------------------------------------------------

@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("gama1: 3\n", ("gama1", "unknown key", "attitude")),  # the known keys are listed
        ("attitude:\n  gama1: 3\n", ("attitude.gama1", "unknown key", "gamma1")),
        ("sim:\n  initial:\n    pos_m: [0, 0, 0]\n", ("sim.initial.pos_m", "unknown key")),
        ("attitude:\n  lambda_: 3\n", ("attitude.lambda_", "unknown key")),  # the YAML key is lambda
        ("attitude:\n  gamma1: abc\n", ("attitude.gamma1", "number", "abc")),
        ("attitude:\n  gamma1: true\n", ("attitude.gamma1", "number")),
        ("attitude:\n  n: 3.0\n", ("attitude.n", "integer")),
        ("attitude:\n  n: '3'\n", ("attitude.n", "integer")),
        ("position:\n  bias_enabled: 1\n", ("position.bias_enabled", "true or false")),
        ("position:\n  bias_enabled: 1.0\n", ("position.bias_enabled", "true or false")),
        ("vehicle:\n  name: 12\n", ("vehicle.name", "string")),
        ("attitude:\n  gamma1: -1\n", ("attitude.gamma1", "> 0", "-1")),
        ("attitude:\n  gamma1: 0\n", ("attitude.gamma1", "> 0")),
        ("position:\n  tilt_max_deg: 95\n", ("position.tilt_max_deg", "< 90", "95")),
        ("vehicle:\n  hover_throttle: 1.5\n", ("vehicle.hover_throttle", "< 1")),
        ("attitude:\n  switch: foo\n", ("attitude.switch", "sign", "tanh", "sat", "foo")),
        ("trajectory:\n  type: spiral\n", ("trajectory.type", "spiral")),
        ("position:\n  m: [1, 2]\n", ("position.m", "3", "2")),
        ("position:\n  m: [1, 2, 3, 4]\n", ("position.m", "3", "4")),
        ("position:\n  m: 1\n", ("position.m", "list")),
        ("position:\n  m: [1, -2, 3]\n", ("position.m[1]", "> 0")),
        ("position:\n  m: [1, x, 3]\n", ("position.m[1]", "number")),
        ("trajectory:\n  waypoints_ned_m: [[0, 0, 0], [1, 2]]\n", ("trajectory.waypoints_ned_m[1]", "3")),
        ("sim:\n  param_variation:\n    mapping: [mass, ixx, iyy, foo]\n", ("sim.param_variation.mapping[3]", "foo")),
        ("attitude:\n  gamma1: .nan\n", ("attitude.gamma1", "finite")),
        ("gravity_m_s2: .inf\n", ("gravity_m_s2", "finite")),
        ("position:\n  m: [1, .nan, 3]\n", ("position.m[1]", "finite")),
        ("attitude:\n  n: 5\n  l: 5\n", ("attitude.n", "below l")),
        ("attitude:\n  n: 6\n  l: 5\n", ("attitude.n", "below l")),
        ("attitude: 3\n", ("attitude", "mapping")),
        ("attitude:\n", ("attitude", "mapping")),
    ],
)
def test_errors_name_the_file_and_the_dotted_key(tmp_path, text, needles):
    assert_error(tmp_path / "c.yaml", text, *needles)


@pytest.mark.parametrize(("dotted", "bad"), OUT_OF_BOUNDS, ids=[f"{d}={b}" for d, b in OUT_OF_BOUNDS])
def test_every_bound_is_enforced(tmp_path, dotted, bad):
    path = write(tmp_path / "c.yaml", "")
    msg = config_error(path, overrides=[f"{dotted}={bad}"])
    assert dotted in msg and names_file(msg, path), msg


def test_bounds_table_is_not_empty():
    keys = {d for d, _ in OUT_OF_BOUNDS}
    assert {"attitude.gamma1", "attitude.lambda", "position.tilt_max_deg", "position.m", "vehicle.mass_kg"} <= keys


def test_missing_file(tmp_path):
    msg = config_error(tmp_path / "nope.yaml")
    assert names_file(msg, tmp_path / "nope.yaml") and "cannot read" in msg


def test_directory_is_not_readable(tmp_path):
    (tmp_path / "dir.yaml").mkdir()
    msg = config_error(tmp_path / "dir.yaml")
    assert names_file(msg, tmp_path / "dir.yaml") and "cannot read" in msg


def test_non_utf8_file(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("vehicle:\n  name: caf\u00e9\n".encode("latin-1"))
    msg = config_error(path)
    assert names_file(msg, path) and "cannot read" in msg


def test_invalid_yaml_mentions_the_line(tmp_path):
    msg = assert_error(tmp_path / "c.yaml", "attitude:\n  gamma1: 1\n  gamma2: 2\n   bad: 4\n", "not valid YAML")
    assert "line 4" in msg


@pytest.mark.parametrize("text", ["- 1\n- 2\n", "42\n", "just a string\n"])
def test_top_level_must_be_a_mapping(tmp_path, text):
    assert_error(tmp_path / "c.yaml", text, "top level must be a mapping")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.text(min_size=1, max_size=12), value=st.text(max_size=12))
def test_errors_stay_one_line_for_any_text(tmp_path, key, value):
    # a quoted string for a float, and an arbitrary unknown key (newlines included)
    path = tmp_path / "h.yaml"
    path.write_text(yaml.safe_dump({"attitude": {"gamma1": value}}, default_style='"'), encoding="utf-8")
    assert "attitude.gamma1" in config_error(path)
    if key not in {f.metadata.get("key", f.name) for f in dataclasses.fields(AttitudeGains)}:
        path.write_text(yaml.safe_dump({"attitude": {key: 1}}), encoding="utf-8")
        assert "attitude." in config_error(path)


def test_build_without_a_file():
    with pytest.raises(ConfigError, match=r"^attitude\.gama1: unknown key"):
        build(Config, {"attitude": {"gama1": 1}})
    with pytest.raises(ConfigError, match="^top level: must be a mapping"):
        build(Config, [1, 2])
    assert build(AttitudeGains, {"lambda": 2}) == AttitudeGains(lambda_=2.0)


# --- overrides -----------------------------------------------------------------------------

def test_overrides_set_values_of_each_type(tmp_path):
    path = write(tmp_path / "c.yaml", "attitude:\n  gamma1: 20\n")
    cfg = load_config(
        path,
        overrides=[
            "attitude.gamma1=12",
            "attitude.switch=sign",
            "position.m=[1,2,3]",
            "position.bias_enabled=true",
            "attitude.n=2",
            "attitude.lambda=4.5",
            "sim.initial.rpy_deg=[0, 5, 90]",
            "position.yaw_deg=null",
        ],
    )
    assert cfg.attitude.gamma1 == 12.0 and isinstance(cfg.attitude.gamma1, float)
    assert cfg.attitude.switch == "sign"
    assert cfg.position.m == (1.0, 2.0, 3.0)
    assert cfg.position.bias_enabled is True
    assert cfg.attitude.n == 2 and isinstance(cfg.attitude.n, int)
    assert cfg.attitude.lambda_ == 4.5
    assert cfg.sim.initial.rpy_deg == (0.0, 5.0, 90.0)
    assert cfg.position.yaw_deg is None


def test_a_flags_typed_override_sets_the_value_as_given(tmp_path):
    """A flag sets a (key, value) pair: the value is not re-read as YAML (a path with ': ' or
    '#' in it stays a path), it is checked as a --set string is, and the two kinds mix."""
    from offboard.flight.params import load_flight_config

    path = write(tmp_path / "c.yaml", "attitude:\n  gamma1: 20\n")
    typed = load_config(path, [("controller.output", "attitude"), ("controller.rate_hz", 250.0), "attitude.gamma1=12"])
    text = load_config(path, ["controller.output=attitude", "controller.rate_hz=250", "attitude.gamma1=12"])
    assert typed == text and typed.controller.rate_hz == 250.0 and typed.attitude.gamma1 == 12.0
    odd = "keys/a: b #1.key"
    fcfg = load_flight_config(path, [("link.key_file", odd), ("bus.endpoints.connect", ["tcp/127.0.0.1:7447"])])
    assert fcfg.link.key_file == odd and fcfg.bus.endpoints.connect == ("tcp/127.0.0.1:7447",)
    with pytest.raises(ConfigError):  # the same text as a --set string is YAML: a mapping, not a path
        load_flight_config(path, [f"link.key_file={odd}"])
    msg = config_error(path, overrides=[("controller.rate_hz", -1.0)])
    assert "controller.rate_hz" in msg and names_file(msg, path)


def test_later_override_wins_and_file_values_survive(tmp_path):
    path = write(tmp_path / "c.yaml", "attitude:\n  gamma1: 20\n  gamma2: 7\n")
    cfg = load_config(path, overrides=["attitude.gamma1=12", "attitude.gamma1=13"])
    assert (cfg.attitude.gamma1, cfg.attitude.gamma2) == (13.0, 7.0)


def test_override_bad_key_names_the_key(tmp_path):
    path = write(tmp_path / "c.yaml", "")
    msg = config_error(path, overrides=["attitude.nope=1"])
    assert "attitude.nope" in msg and "unknown key" in msg and names_file(msg, path)
    msg = config_error(path, overrides=["nope=1"])
    assert "nope" in msg and "unknown key" in msg


def test_override_bad_value_names_the_key(tmp_path):
    path = write(tmp_path / "c.yaml", "")
    msg = config_error(path, overrides=["attitude.gamma1=-3"])
    assert "attitude.gamma1" in msg and "> 0" in msg and names_file(msg, path) and "--set" in msg
    msg = config_error(path, overrides=["attitude.switch=foo"])
    assert "attitude.switch" in msg and "foo" in msg


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("attitude.gamma1", "KEY=VALUE"),
        ("attitude..gamma1=1", "bad key"),
        (".gamma1=1", "bad key"),
        ("=1", "bad key"),
        ("position.m=[1, 2", "not valid YAML"),
        ("attitude.gamma1.x=1", "not a section"),
        ("attitude.gam\nma1=1", "unknown key"),  # a newline in user text stays escaped
        ("position.m=[1,\n 2", "not valid YAML"),
    ],
)
def test_malformed_overrides(tmp_path, override, needle):
    path = write(tmp_path / "c.yaml", "attitude:\n  gamma1: 3\n")
    msg = config_error(path, overrides=[override])
    assert needle in msg, msg


def test_apply_overrides_on_plain_data():
    data = {"attitude": {"gamma1": 3.0}}
    out = apply_overrides(data, ["attitude.gamma2=4", "sim.initial.pos_ned_m=[1, 2, 3]", "attitude.switch=sign"])
    assert out == {
        "attitude": {"gamma1": 3.0, "gamma2": 4, "switch": "sign"},
        "sim": {"initial": {"pos_ned_m": [1, 2, 3]}},
    }
    assert data == {"attitude": {"gamma1": 3.0}}  # not modified in place
    assert parse_override("a.b= 12.5") == (["a", "b"], 12.5)
    assert parse_override("a=x=y") == (["a"], "x=y")
    assert parse_override("a=") == (["a"], "")


# --- lambda, round trip, replace_path ------------------------------------------------------

def test_lambda_is_the_yaml_key_of_lambda_(tmp_path):
    cfg = load_config(write(tmp_path / "c.yaml", "attitude:\n  lambda: 12\n"))
    assert cfg.attitude.lambda_ == 12.0
    d = config_to_dict(cfg)
    assert d["attitude"]["lambda"] == 12.0 and "lambda_" not in d["attitude"]


def test_config_to_dict_round_trip(tmp_path):
    for cfg in (Config(), load_config(write(tmp_path / "c.yaml", VALID))):
        d = config_to_dict(cfg)
        assert build(Config, d) == cfg
        # plain data: YAML-dumpable, and the dump loads back to the same config
        dumped = write(tmp_path / "dump.yaml", yaml.safe_dump(d))
        assert load_config(dumped) == cfg
        assert json.loads(json.dumps(d)) == d


def test_replace_path_returns_a_new_validated_config():
    cfg = Config()
    new = replace_path(cfg, "attitude.gamma1", 12.0)
    assert new.attitude.gamma1 == 12.0
    assert cfg.attitude.gamma1 == AttitudeGains().gamma1  # the original is unchanged
    assert new == dataclasses.replace(cfg, attitude=dataclasses.replace(cfg.attitude, gamma1=12.0))
    assert replace_path(cfg, "attitude.lambda", 3).attitude.lambda_ == 3.0
    assert replace_path(cfg, "sim.initial.pos_ned_m", [1, 2, 3]).sim.initial.pos_ned_m == (1.0, 2.0, 3.0)
    assert replace_path(cfg, "gravity_m_s2", 9.81).gravity_m_s2 == 9.81
    assert replace_path(cfg.attitude, "switch", "sat") == dataclasses.replace(cfg.attitude, switch="sat")
    assert replace_path(cfg, "trajectory.type", "hover").trajectory == TrajectoryConfig(type="hover")


@pytest.mark.parametrize(
    ("dotted", "value", "needle"),
    [
        ("attitude.gamma1", -1.0, "attitude.gamma1"),
        ("attitude.gamma1", "abc", "attitude.gamma1"),
        ("attitude.gamma1", float("nan"), "finite"),
        ("attitude.switch", "foo", "attitude.switch"),
        ("attitude.n", 5, "attitude.n"),  # n >= l
        ("position.m", [1.0, 2.0], "position.m"),
        ("attitude.nope", 1.0, "attitude.nope"),
        ("nope.gamma1", 1.0, "nope"),
        ("attitude.gamma1.x", 1.0, "attitude.gamma1.x"),
    ],
)
def test_replace_path_rejects_bad_values(dotted, value, needle):
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), dotted, value)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


# --- shipped presets: the `rates` output stays inside an autopilot's rate-loop bandwidth -------



def _manifold_attitude_bandwidth(cfg) -> float:
    """d(rate command)/d(angle) at zero error, roll axis, measured on the AFTSMC's own output
    by a small roll error with everything else at rest (the rates output's loop gain)."""
    import numpy as np

    from offboard.control.attitude import AFTSMC

    ctrl = AFTSMC(cfg.attitude, cfg.vehicle.inertia_kg_m2)
    angle = 1e-4
    q = np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])
    out = ctrl.update(q, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0.0)
    return abs(out.rate_cmd_frd_rad_s[0]) / angle


@pytest.mark.parametrize("preset", sorted(p.name for p in (REPO / "config").glob("*.yaml")
                                          if p.name != "scenarios.yaml"))
def test_presets_flying_rates_keep_the_manifold_inside_the_rate_loop_bandwidth(preset):
    """With Table 3's gains on the X500 (38 rad/s) the bundled PX4-like rate loop oscillated by
    +-13 deg in `offboard demo --config config/x500.yaml`; the default gains (7.7) fly it."""
    from offboard.flight.params import load_flight_config

    # a preset for `fly` may carry mission/safety/link sections (ardupilot-sitl, px4-sih)
    cfg = load_flight_config(REPO / "config" / preset).base
    bw = _manifold_attitude_bandwidth(cfg)
    # the closed form `fly` warns with agrees with the controller's own output
    from offboard.control.attitude import manifold_bandwidth_rad_s

    assert bw == pytest.approx(manifold_bandwidth_rad_s(cfg.attitude), rel=1e-3)
    if cfg.controller.output == "rates":  # paper.yaml applies the torque (Table 3 there)
        assert bw < RATE_LOOP_BANDWIDTH_RAD_S, f"{preset}: {bw:.1f} rad/s"
