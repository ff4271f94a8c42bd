"""Per-step flight logs as CSV (write and read back), shared by `simulate`, `fly` and `plot`."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# Column groups: name -> component suffixes. Scalars have a single empty suffix.
_SUFFIX = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z")}
# columns of text (the others are numbers); a log without them (older) reads as well
TEXT_COLUMNS = ("phase_name",)


def write_csv(path: Path, columns: dict) -> int:
    """Write a dict of equal-length sequences (scalars or vectors) to CSV; returns rows."""
    names, data = [], []
    for key, values in columns.items():
        arr = np.asarray(values)
        if arr.dtype.kind in "US":  # a text column (phase_name)
            names.append(key)
            data.append(arr.astype(object)[:, None])
            continue
        arr = arr.astype(float)
        if arr.ndim == 1:
            names.append(key)
            data.append(arr[:, None])
        else:
            width = arr.shape[1]
            suffix = _SUFFIX.get(width, tuple(str(i) for i in range(width)))
            names.extend(f"{key}_{s}" for s in suffix)
            data.append(arr)
    table = np.hstack([d.astype(object) for d in data]) if data else np.zeros((0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in table:
            w.writerow([v if isinstance(v, str) else repr(float(v)) for v in row])
    return table.shape[0]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a log written by ``write_csv``: vectors regrouped under their base name."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty log")
    header, body = rows[0], rows[1:]
    text = {i for i, name in enumerate(header) if name in TEXT_COLUMNS}
    try:
        table = np.array([[0.0 if i in text else float(v) for i, v in enumerate(r)] for r in body]) if body \
            else np.zeros((0, len(header)))
    except ValueError as exc:
        raise ValueError(f"not a number in the log ({exc})") from None
    out: dict[str, list] = {}
    texts = {header[i]: np.array([r[i] for r in body], dtype=str) for i in text}
    for i, name in enumerate(header):
        if i in text:
            continue
        base, _, suf = name.rpartition("_")
        if base and suf in ("x", "y", "z", "w") or (base and suf.isdigit()):
            out.setdefault(base, []).append(i)
        else:
            out.setdefault(name, []).append(i)
    cols = {k: (table[:, idx[0]] if len(idx) == 1 else table[:, idx]) for k, idx in out.items()}
    return {**cols, **texts}
