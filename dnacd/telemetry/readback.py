"""Reading a dnacd .rrd back with rerun's own reader (tests, offline analysis).

Contract: :func:`read_rrd` returns ``{entity_path: Series}`` for every
non-static entity of the file's first recording, each with the FCU time [s],
the wall time [s since epoch] and the logged values, sorted by FCU time.
Scalars come back as float arrays, TextLog rows as ``texts``/``levels``,
Transform3D rows as ``translation`` (N, 3). ``python -m dnacd.telemetry.readback
FILE.rrd`` prints one line per entity (rows, time span, value range).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from dnacd.telemetry.entities import TIMELINE_FCU, TIMELINE_WALL


@dataclass
class Series:
    """One entity's rows, sorted by FCU time."""

    t_fcu_s: np.ndarray
    wall_s: np.ndarray
    values: np.ndarray | None = None  # Scalars:scalars (first scalar per row)
    texts: list = field(default_factory=list)  # TextLog:text
    levels: list = field(default_factory=list)  # TextLog:level
    translation: np.ndarray | None = None  # Transform3D:translation (N, 3)


def _time_col(rb: pa.RecordBatch, name: str) -> np.ndarray | None:
    if name not in rb.schema.names:
        return None
    col = rb.column(name)
    # duration/timestamp columns are int64 nanoseconds underneath.
    return col.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(np.float64) * 1e-9


def _first_of_list(col: pa.Array) -> list:
    out = []
    for v in col.to_pylist():
        out.append(v[0] if isinstance(v, list) and v else v)
    return out


def read_rrd(path: str) -> dict[str, Series]:
    """See the module docstring."""
    parts: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        t = _time_col(rb, TIMELINE_FCU)
        if t is None:
            continue
        w = _time_col(rb, TIMELINE_WALL)
        p = parts.setdefault(chunk.entity_path, {"t": [], "w": [], "v": [], "txt": [], "lvl": [], "tr": []})
        p["t"].append(t)
        p["w"].append(w if w is not None else np.full(len(t), np.nan))
        names = rb.schema.names
        if "Scalars:scalars" in names:
            p["v"].append(np.array([np.nan if x is None else x for x in _first_of_list(rb.column("Scalars:scalars"))],
                                   dtype=np.float64))
        if "TextLog:text" in names:
            p["txt"] += _first_of_list(rb.column("TextLog:text"))
            p["lvl"] += _first_of_list(rb.column("TextLog:level")) if "TextLog:level" in names else [None] * len(t)
        if "Transform3D:translation" in names:
            tr = _first_of_list(rb.column("Transform3D:translation"))
            p["tr"].append(np.array([x if x is not None else [np.nan] * 3 for x in tr], dtype=np.float64))
    out: dict[str, Series] = {}
    for ent, p in parts.items():
        t = np.concatenate(p["t"])
        order = np.argsort(t, kind="stable")
        s = Series(t_fcu_s=t[order], wall_s=np.concatenate(p["w"])[order])
        if p["v"]:
            v = np.concatenate(p["v"])
            if len(v) == len(t):
                s.values = v[order]
        if p["txt"] and len(p["txt"]) == len(t):
            s.texts = [p["txt"][i] for i in order]
            s.levels = [p["lvl"][i] for i in order]
        if p["tr"]:
            tr = np.concatenate(p["tr"])
            if len(tr) == len(t):
                s.translation = tr[order]
        out[ent] = s
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m dnacd.telemetry.readback FILE.rrd", file=sys.stderr)
        return 2
    for ent, s in sorted(read_rrd(argv[0]).items()):
        span = f"t={s.t_fcu_s[0]:.3f}..{s.t_fcu_s[-1]:.3f} s" if len(s.t_fcu_s) else "empty"
        extra = ""
        if s.values is not None and len(s.values):
            extra = f" values {np.nanmin(s.values):.4g}..{np.nanmax(s.values):.4g}"
        elif s.texts:
            extra = f" last: {s.texts[-1]!r}"
        print(f"{ent:32s} rows={len(s.t_fcu_s):6d} {span}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
