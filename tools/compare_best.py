"""Each controller at its best: from two `offboard compare --json` results (the tuned presets
and `--untuned`), per scenario and controller the better of the two figures (failures count
as worse than any figure), and ours against the best other row.

    offboard compare --json --out results/tuned
    offboard compare --untuned --json --out results/untuned
    python tools/compare_best.py results/tuned/compare.json results/untuned/compare.json
"""

from __future__ import annotations

import json
import math
import sys

OURS, PUBLISHED = "abc_aftsmc", "abc_aftsmc_paper"


def _metric(row: dict) -> tuple[str, float]:
    key = "att_err_max_deg" if row["kind"] == "attitude" else "pos_rmse_settled_m"
    v = row[key]
    return key, (math.inf if row["failure"] is not None or v is None else float(v))


def best_rows(tuned: dict, untuned: dict) -> dict:
    """{scenario: {controller: (value, which, failure)}}."""
    out: dict = {}
    for label, res in (("tuned", tuned), ("untuned", untuned)):
        for r in res["rows"]:
            _, v = _metric(r)
            cell = out.setdefault(r["scenario"], {})
            if r["controller"] not in cell or v < cell[r["controller"]][0]:
                cell[r["controller"]] = (v, label, r["failure"])
    return out


def _fmt(v: float, failure) -> str:
    return failure or "-" if not math.isfinite(v) else f"{v:.3g}"


def table(tuned: dict, untuned: dict) -> str:
    best = best_rows(tuned, untuned)
    ctrls = list(dict.fromkeys(r["controller"] for r in tuned["rows"]))
    lines = ["| scenario | metric | " + " | ".join(ctrls) + " | ours / best other |",
             "| --- | --- | " + " | ".join("---" for _ in ctrls) + " | --- |"]
    for sc, cell in best.items():
        key = "att_err_max_deg" if next(r for r in tuned["rows"] if r["scenario"] == sc)["kind"] == "attitude" \
            else "pos_rmse_settled_m"
        others = [(v, c) for c, (v, _, _) in cell.items() if c not in (OURS, PUBLISHED)]
        bv, bc = min(others)
        ours = cell[OURS][0]
        ratio = f"{ours / bv:.2f} ({bc})" if math.isfinite(ours) and math.isfinite(bv) and bv > 0 else "-"
        cells = [f"{_fmt(v, f)}{'' if which == 'tuned' else ' u'}" for c in ctrls for v, which, f in [cell[c]]]
        lines.append(f"| {sc} | {key} | " + " | ".join(cells) + f" | {ratio} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.stderr.write("usage: python tools/compare_best.py TUNED.json UNTUNED.json\n")
        return 2
    try:
        tuned, untuned = (json.load(open(p)) for p in argv)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"compare_best: {exc}\n")
        return 2
    print(table(tuned, untuned))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
