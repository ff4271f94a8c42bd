"""The README stays short and every repository path it cites exists."""

from __future__ import annotations

import re

from conftest import REPO

README = (REPO / "README.md").read_text(encoding="utf-8")


def _cited_paths() -> set[str]:
    links = re.findall(r"\]\(([^)#\s]+)\)", README)
    code = re.findall(r"`([^`\s]+)`", README)
    out = set()
    for p in links + code:
        p = p.rstrip("/.,")
        if "://" in p or p.startswith(("-", "$", "~")) or "=" in p or "*" in p or "<" in p:
            continue
        if re.match(r"^(config|docs|offboard|sim_bridge|tests|bench|tools|\.ci)/", p) or p in (
                "LICENSE", "CHANGELOG.md", "Makefile", "pyproject.toml"):
            out.add(p)
    return out


def test_readme_is_short():
    assert README.count("\n") < 250


def test_every_cited_path_exists():
    paths = _cited_paths()
    assert len(paths) >= 15  # the check reads the links and code spans it should
    missing = sorted(p for p in paths if not (REPO / p).exists())
    assert not missing, missing
