"""Ground-truth files: one CSV row per control tick.

The header is the first row's keys (in order); every later row must have the
same keys (a ValueError names the missing or extra key). Values are written
with ``repr`` so floats round-trip bit-exactly. The file is flushed every
``flush_every`` rows and on close, so a process ended by SIGTERM (whose
handler closes the writer) loses nothing, and one killed hard loses at most
``flush_every - 1`` rows.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


class TruthWriter:
    """Append truth rows (dict[str, float|int|bool]) to a CSV file."""

    def __init__(self, path: str | Path, flush_every: int = 10) -> None:
        self.path = Path(path)
        self._f = open(self.path, "w", newline="")
        self._cols: list[str] | None = None
        self._colset: set[str] = set()
        self._flush_every = max(1, int(flush_every))
        self._n = 0
        self.rows = 0

    def write(self, row: dict) -> None:
        if self._f is None:
            raise ValueError(f"{self.path}: TruthWriter is closed")
        if self._cols is None:
            self._cols = list(row)
            self._colset = set(self._cols)
            self._f.write(",".join(self._cols) + "\n")
        elif row.keys() != self._colset:
            extra = sorted(set(row) - self._colset)
            missing = sorted(self._colset - set(row))
            raise ValueError(f"{self.path}: truth row keys changed: extra {extra}, missing {missing}")
        self._f.write(",".join(_fmt(row[c]) for c in self._cols) + "\n")
        self.rows += 1
        self._n += 1
        if self._n >= self._flush_every:
            self._f.flush()
            self._n = 0

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.flush()
            self._f.close()
            self._f = None

    def __enter__(self) -> "TruthWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    return str(v)


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """Read a truth CSV into column arrays (float64). A row cut short by a
    hard kill (fewer fields than the header) is dropped."""
    with open(path, newline="") as f:
        r = csv.reader(f)
        try:
            header = next(r)
        except StopIteration:
            return {}
        rows = [row for row in r if len(row) == len(header)]
    data = np.array([[float(v) if v != "" else math.nan for v in row] for row in rows], dtype=float)
    if data.size == 0:
        data = np.zeros((0, len(header)))
    return {c: data[:, i] for i, c in enumerate(header)}
