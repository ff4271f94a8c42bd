"""Per-step flight logs as CSV (write and read back), shared by `simulate`, `fly` and `plot`."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# Column groups: name -> component suffixes. Scalars have a single empty suffix.
_SUFFIX = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z")}


def write_csv(path: Path, columns: dict) -> int:
    """Write a dict of equal-length sequences (scalars or vectors) to CSV; returns rows."""
    names, data = [], []
    for key, values in columns.items():
        arr = np.asarray(values, dtype=float)
        if arr.ndim == 1:
            names.append(key)
            data.append(arr[:, None])
        else:
            width = arr.shape[1]
            suffix = _SUFFIX.get(width, tuple(str(i) for i in range(width)))
            names.extend(f"{key}_{s}" for s in suffix)
            data.append(arr)
    table = np.hstack(data) if data else np.zeros((0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in table:
            w.writerow([repr(float(v)) for v in row])
    return table.shape[0]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a log written by ``write_csv``: vectors regrouped under their base name."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty log")
    header, body = rows[0], rows[1:]
    table = np.array([[float(v) for v in r] for r in body]) if body else np.zeros((0, len(header)))
    out: dict[str, list] = {}
    for i, name in enumerate(header):
        base, _, suf = name.rpartition("_")
        if base and suf in ("x", "y", "z", "w") or (base and suf.isdigit()):
            out.setdefault(base, []).append(i)
        else:
            out.setdefault(name, []).append(i)
    return {k: (table[:, idx[0]] if len(idx) == 1 else table[:, idx]) for k, idx in out.items()}
