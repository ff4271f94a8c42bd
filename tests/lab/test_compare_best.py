"""tools/compare_best.py: each controller's better figure of the tuned and untuned tables."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

from conftest import REPO

spec = importlib.util.spec_from_file_location("compare_best", REPO / "tools" / "compare_best.py")
cb = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cb)


def _row(sc, c, v, failure=None, kind="position"):
    return {"scenario": sc, "controller": c, "kind": kind, "failure": failure,
            "pos_rmse_settled_m": v if kind == "position" else None, "att_err_max_deg": v if kind == "attitude" else None}


def test_better_of_the_two_and_failures_last(tmp_path):
    tuned = {"rows": [_row("a", "abc_aftsmc", 2.0), _row("a", "geometric", 50.0, "crash"), _row("a", "px4_cascade", 4.0)]}
    untuned = {"rows": [_row("a", "abc_aftsmc", 3.0), _row("a", "geometric", 1.0), _row("a", "px4_cascade", 5.0, "crash")]}
    best = cb.best_rows(tuned, untuned)["a"]
    assert best == {"abc_aftsmc": (2.0, "tuned", None), "geometric": (1.0, "untuned", None),
                    "px4_cascade": (4.0, "tuned", None)}
    text = cb.table(tuned, untuned)
    assert "| a | pos_rmse_settled_m | 2 | 1 u | 4 | 2.00 (geometric) |" in text
    (tmp_path / "t.json").write_text(json.dumps(tuned))
    (tmp_path / "u.json").write_text(json.dumps(untuned))
    out = subprocess.run([sys.executable, str(REPO / "tools" / "compare_best.py"), str(tmp_path / "t.json"),
                          str(tmp_path / "u.json")], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == text
    bad = subprocess.run([sys.executable, str(REPO / "tools" / "compare_best.py"), str(tmp_path / "nope.json"),
                          str(tmp_path / "u.json")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "nope.json" in bad.stderr
