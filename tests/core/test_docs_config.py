"""docs/config.md is generated from the config dataclasses (offboard.cli.docs_config): it must be
what the generator prints now, and name every key the loader accepts, with its default and bounds."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

from offboard.cli import docs_config
from offboard.core.params import Config, PositionGains
from offboard.flight.params import FlightParams

from conftest import REPO


def _leaves(cls, prefix=""):
    for f in dataclasses.fields(cls):
        key = f.metadata.get("key", f.name)
        dotted = f"{prefix}.{key}" if prefix else key
        tp = f.type if not isinstance(f.type, str) else None
        default = f.default if f.default is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default) or (tp is not None and dataclasses.is_dataclass(tp)):
            yield from _leaves(type(default) if default is not None else tp, dotted)
        else:
            yield dotted


def test_docs_config_md_is_the_generated_reference():
    out = subprocess.run([sys.executable, "-m", "offboard.cli.docs_config"], cwd=REPO, capture_output=True,
                         text=True, timeout=60, check=True).stdout
    have = (REPO / "docs" / "config.md").read_text()
    assert out == have, "docs/config.md is stale: python -m offboard.cli.docs_config > docs/config.md"


def test_every_key_is_listed_once():
    text = docs_config.render()
    keys = list(_leaves(Config)) + list(_leaves(FlightParams))
    assert len(keys) > 150  # the walk found the nested sections
    for k in keys:
        assert text.count(f"| `{k}` |") == 1, k


def test_a_row_carries_type_default_bounds_and_unit():
    text = docs_config.render()
    row = next(line for line in text.splitlines() if line.startswith("| `position.tilt_max_deg` |"))
    cells = [c.strip() for c in row.strip("|").split(" | ")]
    assert cells[1:5] == ["float", f"`{PositionGains.tilt_max_deg:g}`", "> 0, < 90", "deg"]
    row = next(line for line in text.splitlines() if line.startswith("| `gravity_m_s2` |"))
    assert [c.strip() for c in row.strip("|").split(" | ")][1:5] == ["float", "`9.8`", "> 0", "m/s^2"]
