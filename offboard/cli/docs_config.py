"""The config reference, generated from the dataclasses that define the keys
(``offboard.core.params.Config`` and the flight sections of ``offboard.flight.params``):
every key with its type, default, bounds (the field metadata the loader checks), unit and the
comment beside it in the source.

    python -m offboard.cli.docs_config > docs/config.md

tests/core/test_docs_config.py checks that docs/config.md is what this prints.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import sys
import typing

from offboard.core.params import Config
from offboard.flight.params import FlightParams

# name suffix -> unit, longest first (a bracketed unit in the comment wins)
UNITS = (("_kg_m2", "kg m^2"), ("_rad_s2", "rad/s^2"), ("_m_s2", "m/s^2"), ("_rad_s", "rad/s"), ("_m_s", "m/s"),
         ("_1_s", "1/s"), ("_nm", "N m"), ("_kg", "kg"), ("_deg", "deg"), ("_rad", "rad"), ("_hz", "Hz"),
         ("_ms", "ms"), ("_us", "us"), ("_m", "m"), ("_s", "s"), ("_n", "N"), ("_frac", "fraction"))
BOUNDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
BRACKET_UNIT = re.compile(r"\[([^\]]+)\]")

HEADER = """# Config reference

Generated from the config dataclasses by `python -m offboard.cli.docs_config > docs/config.md`
(`offboard/core/params.py` for the preset, `offboard/flight/params.py` for the flight sections);
a test checks that this file is what it prints. The loader (`offboard/config.py`) checks every
bound below and names the file and key of a value outside it (exit 2).

A preset is YAML with these keys. Besides them:

- `extends: other.yaml`: start from that preset (relative to this file); this file's keys win.
- `vehicle: name.yaml` (a file name instead of the `vehicle` section): the vehicle from
  `config/vehicles/` or beside the preset ([vehicles.md](vehicles.md)).
- `attitude.gains: auto`, `position.gains: auto`: the keys of that section the preset leaves
  out come from the vehicle (`offboard gains` shows them; [vehicles.md](vehicles.md)).
- `--set KEY=VALUE` on the command line sets one key (YAML syntax for the value).

Keys are dotted as `--set` takes them. Units come from the key's suffix (`_m`, `_m_s`,
`_rad_s`, `_deg`, ...) or the bracket in its note. A tuple is a YAML list. `null` is YAML's
none. What the commands write (the JSON keys of `simulate --json`, the columns of
`flight.csv` and `simulate.csv`, `summary.json`) is in [control.md](control.md#simulate---json-keys)
and [cli.md](cli.md#flightcsv-fly-demo).
"""


def _type_name(tp: typing.Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin is typing.Union:
        names = [_type_name(a) for a in args if a is not type(None)]
        return " \\| ".join(names) + (" \\| null" if type(None) in args else "")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin in (list, typing.List):
        return f"list of {_type_name(args[0])}" if args else "list"
    if origin is dict:
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _value(v: typing.Any) -> str:
    if v is None:
        return "`null`"
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    if isinstance(v, tuple):
        return "`[" + ", ".join(_plain(x) for x in v) + "]`"
    if isinstance(v, str):
        return f"`{v}`" if v else '`""`'
    return f"`{_plain(v)}`"


def _plain(v: typing.Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _comments(cls: type) -> dict[str, str]:
    """field name -> its comment in the class source (the one beside it, after those above it)."""
    out: dict[str, str] = {}
    above: list[str] = []
    for line in inspect.getsource(cls).splitlines()[1:]:
        s = line.strip()
        if s.startswith("#"):
            above.append(s.lstrip("# ").strip())
            continue
        m = re.match(r"^(\w+)\s*:[^#]*?(?:#\s*(.*))?$", s)
        if m and not s.startswith(("def ", "return ")):
            notes = above + ([m.group(2).strip()] if m.group(2) else [])
            out[m.group(1)] = " ".join(notes)
        above = []
    return out


def _unit(name: str, note: str) -> str:
    m = BRACKET_UNIT.search(note)
    if m:
        return m.group(1)
    for suffix, unit in UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _default(f: dataclasses.Field) -> typing.Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def _sections(cls: type, prefix: str) -> typing.Iterator[tuple[str, type, list[str]]]:
    """(dotted section, its class, its table rows), depth first; nested dataclasses are sections."""
    hints = typing.get_type_hints(cls)
    notes = _comments(cls)
    rows: list[str] = []
    nested = []
    for f in dataclasses.fields(cls):
        key = f.metadata.get("key", f.name)
        dotted = f"{prefix}.{key}" if prefix else key
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            nested.append((dotted, tp))
            continue
        note = notes.get(f.name, "").replace("|", "\\|")
        bounds = ", ".join(f"{sym} {_plain(f.metadata[k])}" for k, sym in BOUNDS if k in f.metadata)
        default = _default(f)
        rows.append(f"| `{dotted}` | {_type_name(tp)} | {'(required)' if default is dataclasses.MISSING else _value(default)} "
                    f"| {bounds} | {_unit(f.name, note)} | {note} |")
    if rows:
        yield prefix, cls, rows
    for dotted, tp in nested:
        yield from _sections(tp, dotted)


def render() -> str:
    parts = [HEADER]
    for title, root in (("The preset", Config), ("The flight sections (`fly`, `demo`)", FlightParams)):
        parts.append(f"## {title}\n")
        for section, cls, rows in _sections(root, ""):
            doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
            if cls.__doc__ is None or cls.__doc__.startswith(cls.__name__ + "("):  # dataclass's own repr doc
                doc = ""
            parts.append(f"### `{section or '(top level)'}` ({cls.__name__})\n")
            if doc:
                parts.append(doc + "\n")
            parts.append("| key | type | default | bounds | unit | note |\n| --- | --- | --- | --- | --- | --- |\n"
                         + "\n".join(rows) + "\n")
    return "\n".join(parts)


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
