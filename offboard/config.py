"""YAML -> frozen, validated dataclasses (the edge; the core never reads files).

A config file is a mapping whose keys are the fields of ``offboard.core.params.Config``. Two keys
are special:

- ``extends: other.yaml`` deep-merges this file over another (paths relative to this file);
  a file without it starts from the built-in defaults of ``offboard.core.params``;
- ``vehicle: vehicles/x500.yaml`` (a string) loads the vehicle from its own file; a mapping
  is taken inline.

Every error is a ``ConfigError`` whose text is one line naming the file and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import yaml

from offboard.core.params import AttitudeGains, Config, ControllerConfig, VehicleParams


class ConfigError(Exception):
    """A user mistake in a config file or override; its text is one line."""


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-5`` and ``2E3`` as numbers (YAML 1.2), which
    PyYAML's YAML 1.1 rules would return as strings."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _yaml_load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _one_line(text: Any) -> str:
    """User text as it goes into an error message: repr'd if it would break the line."""
    text = str(text)
    return text if text.isprintable() else repr(text)


def _key_of(f: dataclasses.Field) -> str:
    return f.metadata.get("key", f.name)


def _check_bounds(value: float, meta: typing.Mapping, where: str) -> None:
    if "gt" in meta and not value > meta["gt"]:
        raise ConfigError(f"{where}: must be > {meta['gt']}, got {value}")
    if "ge" in meta and not value >= meta["ge"]:
        raise ConfigError(f"{where}: must be >= {meta['ge']}, got {value}")
    if "lt" in meta and not value < meta["lt"]:
        raise ConfigError(f"{where}: must be < {meta['lt']}, got {value}")
    if "le" in meta and not value <= meta["le"]:
        raise ConfigError(f"{where}: must be <= {meta['le']}, got {value}")


def _convert(tp: Any, value: Any, where: str, meta: typing.Mapping) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, where, meta)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{where}: must be one of {', '.join(map(str, choices))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        return build(tp, value, where)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: must be a list of {len(args)}, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
        _check_bounds(value, meta, where)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value}")
        _check_bounds(value, meta, where)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported field type {tp!r} at {where}")  # a bug in params.py


def build(cls: type, data: Any, where: str = ""):
    """Construct dataclass ``cls`` from a mapping; unknown keys and bad values are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'top level'}: must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {_key_of(f): f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            near = ", ".join(sorted(fields))
            raise ConfigError(f"{_join(where, _one_line(key))}: unknown key (known: {near})")
    kwargs = {}
    for key, f in fields.items():
        if key in data:
            kwargs[f.name] = _convert(hints[f.name], data[key], _join(where, key), f.metadata)
    try:
        return cls(**kwargs)
    except ValueError as exc:  # cross-field checks in __post_init__ say "key: message"
        raise ConfigError(f"{_join(where, str(exc))}") from None


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: cannot read (not UTF-8 text at byte {exc.start})") from None
    try:
        data = _yaml_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{at}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


ORIGINS = "__origins__"  # the key of load_tree's tree that says which file set each leaf


def _leaves(data: Any, prefix: str = ""):
    """The dotted paths of a tree's leaves (a mapping's values that are not mappings)."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, _join(prefix, str(k)))
    elif prefix:
        yield prefix


def load_tree(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """A preset file as one merged tree: ``extends`` chains merged (child wins), a ``vehicle:``
    file name replaced by that file's contents. The tree's ``ORIGINS`` entry maps each leaf's
    dotted key to the file that set it, for error messages. Not validated:
    :func:`config_from_tree` does that, so that callers with extra sections
    (``offboard.flight.params``) can take theirs out first."""
    path = Path(path).resolve()
    if path in seen:
        raise ConfigError(f"{seen[-1]}: extends: {path.name}: cycle ({' -> '.join(p.name for p in seen + (path,))})")
    data = _read_yaml(path)
    parent = data.pop("extends", None)
    origins = {k: str(path) for k in _leaves(data)}
    vehicle = data.get("vehicle")
    if isinstance(vehicle, str):
        vpath = (path.parent / vehicle)
        try:
            data["vehicle"] = _read_yaml(vpath)
        except ConfigError as exc:
            raise ConfigError(f"{path}: vehicle: {vpath}: {_after_path(str(exc), vpath)}") from None
        origins.pop("vehicle", None)
        origins.update({k: str(vpath) for k in _leaves(data["vehicle"], "vehicle")})
    if parent is None:
        data[ORIGINS] = origins
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: extends: must be a file name")
    ppath = path.parent / parent
    try:
        base = load_tree(ppath, seen + (path,))
    except ConfigError as exc:
        if str(exc).startswith(str(ppath.resolve()) + ":"):  # the parent itself: say who extends it
            raise ConfigError(f"{path}: extends: {ppath.resolve()}: {_after_path(str(exc), ppath.resolve())}") from None
        raise
    base_origins = base.pop(ORIGINS)
    for sec, keys in _auto_keys().items():  # `gains: auto` here: the parents' gains give way
        if isinstance(data.get(sec), dict) and data[sec].get("gains") == "auto" and isinstance(base.get(sec), dict):
            base[sec] = {k: v for k, v in base[sec].items() if k not in keys}
    if isinstance(vehicle, str):  # a vehicle file replaces the parent's vehicle section whole
        base.pop("vehicle", None)
        base_origins = {k: v for k, v in base_origins.items() if not k.startswith("vehicle.")}
    merged = _merge(base, data)
    merged[ORIGINS] = {**base_origins, **origins}
    return merged


def _after_path(msg: str, path: Path) -> str:
    """A ConfigError's text without its leading ``PATH: ``."""
    prefix = f"{path}: "
    return msg[len(prefix):] if msg.startswith(prefix) else msg


def error_origin(path: Path, origins: dict, msg: str, overrides: typing.Iterable["Override"] = ()) -> str:
    """Which file an error about ``msg``'s key belongs to: "FILE (via PRESET)" for the file
    that set that key (a vehicle file, a preset further up the ``extends`` chain), "PRESET
    (with --set)" for an override, else ``path``."""
    key = re.sub(r"\[\d+\]", "", msg.split(":", 1)[0].strip())
    if any(key == k or key.startswith(k + ".") or k.startswith(key + ".")
           for k in (override_key(o) for o in overrides)):
        return f"{path} (with --set)"
    origin = origins.get(key)
    below = {v for k, v in origins.items() if k.startswith(key + ".")}  # a section's own error
    if origin is None and len(below) == 1:
        origin = below.pop()
    parts = key.split(".")
    for n in range(len(parts) - 1, 0, -1):  # a key under a leaf (e.g. a mapping given a scalar)
        if origin is None and ".".join(parts[:n]) in origins:
            origin = origins[".".join(parts[:n])]
    if origin is None or Path(origin).resolve() == Path(path).resolve():
        return str(path)
    return f"{origin} (via {path})"


BUNDLED_DIRS = (Path(__file__).resolve().parent.parent / "config",)


def defaults_note(path: str | Path) -> str | None:
    """A note for a preset of the user's that has no ``extends:``: every key it does not set
    takes the built-in default of ``offboard/core/params.py``, not
    ``config/default.yaml``'s. None for the bundled presets and for a file that extends."""
    p = Path(path)
    try:
        data = _yaml_load(p.read_text(encoding="utf-8"))
        rp = p.resolve()
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None  # loading it says what is wrong
    if not isinstance(data, dict) or "extends" in data:
        return None
    try:
        from importlib.resources import files

        shipped = (Path(str(files("offboard.presets"))).resolve(),)
    except (ModuleNotFoundError, TypeError):
        shipped = ()
    if any(rp.parent == d or rp.parent.parent == d for d in BUNDLED_DIRS + shipped):
        return None
    return (f"{path} has no extends: the keys it does not set take their built-in defaults (offboard/core/params.py), "
            f"not config/default.yaml's; add `extends: default.yaml` (a path relative to the file) to start from it")


def _auto_keys() -> dict:
    from offboard.control.vehicle_gains import AUTO_KEYS

    return AUTO_KEYS


def _fill_auto_gains(data: dict) -> None:
    """``attitude.gains: auto`` / ``position.gains: auto``: the keys the preset does not set
    come from the vehicle (offboard.control.vehicle_gains); the ``gains`` key is removed."""
    auto = [sec for sec in ("attitude", "position") if isinstance(data.get(sec), dict) and "gains" in data[sec]]
    if not auto:
        return
    for sec in auto:
        if data[sec]["gains"] != "auto":
            raise ConfigError(f"{sec}.gains: must be auto (or absent), got {_one_line(data[sec]['gains'])}")
    from offboard.control.vehicle_gains import vehicle_gains

    vdata = {k: v for k, v in (data.get("vehicle") or {}).items() if k != "__file__"}
    vehicle = build(VehicleParams, vdata, "vehicle")
    ctrl = data.get("controller") or {}
    bw = ctrl.get("rate_loop_bandwidth_rad_s", ControllerConfig.rate_loop_bandwidth_rad_s)
    att = data.get("attitude") or {}
    k0 = att.get("K_hat0", AttitudeGains.K_hat0) if isinstance(att, dict) else AttitudeGains.K_hat0
    try:
        k0 = float(min(k0)) if isinstance(k0, (list, tuple)) else float(k0)
    except (TypeError, ValueError):
        k0 = float(min(AttitudeGains.K_hat0))  # building the section says what is wrong with it
    rate_hz = ctrl.get("rate_hz", ControllerConfig.rate_hz)
    if not isinstance(rate_hz, (int, float)) or isinstance(rate_hz, bool) or rate_hz <= 0:
        rate_hz = None  # building the controller section says what is wrong with it
    try:
        rule = vehicle_gains(vehicle, float(data.get("gravity_m_s2", 9.8)),
                             bw if ctrl.get("output", ControllerConfig.output) in ("rates", "attitude") else None,
                             rate_hz, k0)
    except ValueError as exc:
        raise ConfigError(f"vehicle: {exc}") from None
    for sec in auto:
        del data[sec]["gains"]
        for k, v in rule[sec].items():
            data[sec].setdefault(k, v)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"--set {_one_line(text)}: expected KEY=VALUE, e.g. attitude.gamma1=12")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set {_one_line(text)}: bad key {key!r}")
    try:
        value = _yaml_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"--set {_one_line(text)}: value is not valid YAML") from None
    return parts, value


# An override: a ``--set KEY=VALUE`` string as the user typed it, or a (KEY, value) pair that a
# command-line flag sets with a typed value (``--output rates`` is ("controller.output", "rates")).
Override = typing.Union[str, tuple[str, typing.Any]]


def override_key(o: Override) -> str:
    """The dotted key an override sets."""
    return (o[0] if isinstance(o, tuple) else o.split("=", 1)[0]).strip()


def _override(o: Override) -> tuple[list[str], typing.Any, str]:
    """(key parts, value, the text its errors quote) of an override."""
    if isinstance(o, tuple):
        key, value = o
        return key.split("."), value, f"{key}={value}"
    parts, value = parse_override(o)
    return parts, value, o


def apply_overrides(data: dict, overrides: typing.Iterable[Override]) -> dict:
    data = copy.deepcopy(data)
    for o in overrides:
        parts, value, text = _override(o)
        node = data
        for p in parts[:-1]:
            child = node.get(p)
            if child is None:
                child = node[p] = {}
            if not isinstance(child, dict):
                raise ConfigError(f"--set {_one_line(text)}: {_one_line(p)} is not a section")
            node = child
        node[parts[-1]] = value
    return data


# sections of a preset that only a MAVLink flight reads (offboard.flight.params)
FLIGHT_SECTIONS = ("mission", "safety", "link", "bus")


def load_config(path: str | Path, overrides: typing.Iterable[Override] = ()) -> Config:
    """Load a preset file with ``--set`` overrides into a validated ``Config``. The flight
    sections (``FLIGHT_SECTIONS``) are left to ``load_flight_config``, which checks them."""
    data = load_tree(Path(path))
    for name in FLIGHT_SECTIONS:
        data.pop(name, None)
    return config_from_tree(Path(path), data, overrides)


def config_from_tree(path: Path, data: dict, overrides: typing.Iterable[Override] = ()) -> Config:
    """The validated ``Config`` of a tree read by :func:`load_tree` from ``path``, after the
    ``--set`` overrides; ConfigError naming the file that holds the bad key (the preset, a
    preset it extends, its vehicle file, or "PRESET (with --set)")."""
    overrides = list(overrides)
    data = dict(data)
    origins = data.pop(ORIGINS, {})
    data = apply_overrides(data, overrides)
    vehicle = data.get("vehicle")
    if isinstance(vehicle, str):  # --set vehicle=FILE (or a bundled vehicle's name)
        vpath = resolve_vehicle(path, vehicle)
        data["vehicle"] = _read_yaml(vpath)
        origins = {k: v for k, v in origins.items() if not k.startswith("vehicle.")}
        origins.update({k: str(vpath) for k in _leaves(data["vehicle"], "vehicle")})
    try:
        _fill_auto_gains(data)  # reads the vehicle: its errors are named like the others
        return build(Config, data)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(f"{error_origin(path, origins, msg, overrides)}: {msg}") from None


def resolve_vehicle(preset: Path, name: str) -> Path:
    """A vehicle given as a file name (relative to the preset, or to the current folder) or as
    the name of one in the preset's ``vehicles/`` folder (``half_authority_3kg``)."""
    for cand in (Path(preset).parent / name, Path(name), Path(preset).parent / "vehicles" / f"{name}.yaml"):
        if cand.is_file():
            return cand
    raise ConfigError(f"vehicle: no file {name} (nor {Path(preset).parent / 'vehicles' / (name + '.yaml')})")


def load_vehicle(path: str | Path) -> VehicleParams:
    path = Path(path)
    try:
        return build(VehicleParams, _read_yaml(path))
    except ConfigError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ConfigError(f"{path}: {exc}") from None


def config_to_dict(cfg: Any) -> Any:
    """The inverse of ``build``: plain data (YAML keys), for logs and the bus."""
    if dataclasses.is_dataclass(cfg):
        return {_key_of(f): config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple):
        return [config_to_dict(v) for v in cfg]
    return cfg


def replace_path(cfg: Any, dotted: str, value: Any) -> Any:
    """A copy of ``cfg`` with one key (YAML dotted path) set and re-validated."""
    data = config_to_dict(cfg)
    data = apply_overrides(data, [])
    node = data
    parts = dotted.split(".")
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            raise ConfigError(f"{dotted}: unknown section {p}")
        node = node[p]
    if parts[-1] not in node:
        raise ConfigError(f"{dotted}: unknown key")
    node[parts[-1]] = value
    return build(type(cfg), data)
