"""Write TOML (the standard library only reads it).

Contract: :func:`toml_value` renders one scalar or array; :func:`to_toml`
renders a table of scalars, arrays, sub-tables and arrays of tables, which
``tomllib.loads`` reads back equal. A value TOML cannot hold raises ValueError.
Used for every file dnacd generates: config.toml, the benchmark's and the
evaluation's daemon configs, the evaluation's scenario copies, test configs.
"""

from __future__ import annotations

import json
import math


def toml_value(v) -> str:
    """One value as TOML: bool, int, float (inf/nan too), str, list/tuple of those."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def to_toml(d: dict) -> str:
    """A whole document: top-level keys first, then [tables] and [[arrays of tables]]."""
    lines: list[str] = []

    def table(t: dict, prefix: str) -> None:
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v))
            else:
                lines.append(f"{k} = {toml_value(v)}")
        for k, v in subs:
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                table(v, name + ".")
            else:
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table(item, name + ".")

    table(d, "")
    return "\n".join(lines).lstrip("\n") + "\n"
