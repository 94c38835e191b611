"""Pure figures of one latency run (no I/O, no processes).

Latencies are in microseconds [us] in every returned dict; inputs are the
vehicle's arrays (nanoseconds, -1 = unanswered).
"""

from __future__ import annotations

import numpy as np

PERCENTILES = (("p50_us", 50.0), ("p99_us", 99.0), ("p999_us", 99.9))


def latency_figures(lat_ns: np.ndarray) -> dict:
    """{"sent", "answered", "p50_us", "p99_us", "p999_us", "max_us"} of one
    set of samples; percentiles over the answered ones (None when none was)."""
    lat_ns = np.asarray(lat_ns, dtype=np.int64)
    ok = lat_ns[lat_ns >= 0] / 1000.0
    out = {"sent": int(lat_ns.size), "answered": int(ok.size)}
    if ok.size:
        for key, q in PERCENTILES:
            out[key] = round(float(np.percentile(ok, q)), 1)
        out["max_us"] = round(float(ok.max()), 1)
    else:
        for key, _ in PERCENTILES:
            out[key] = None
        out["max_us"] = None
    return out


def in_windows(t_fcu_us: np.ndarray, windows: list, t_open_end_us: int | None = None) -> np.ndarray:
    """Boolean mask: samples whose FCU time lies in a window [start, end]
    (inclusive; end None = still open, up to ``t_open_end_us`` or forever)."""
    t = np.asarray(t_fcu_us, dtype=np.int64)
    mask = np.zeros(t.shape, dtype=bool)
    big = np.iinfo(np.int64).max if t_open_end_us is None else int(t_open_end_us)
    for w in windows:
        start, end = int(w[0]), (big if w[1] is None else int(w[1]))
        mask |= (t >= start) & (t <= end)
    return mask


def merge_windows(seen: dict, windows: list) -> None:
    """Fold the status' training windows into ``seen`` {start: end|None}
    (the daemon keeps only the last few, so they are polled and merged)."""
    for w in windows or ():
        if not isinstance(w, (list, tuple)) or len(w) != 2:
            continue
        start, end = w
        if end is not None or start not in seen:
            seen[int(start)] = None if end is None else int(end)


def split_training(t_fcu_us: np.ndarray, lat_ns: np.ndarray, windows: list) -> dict:
    """{"training": figures, "outside": figures, "training_windows": n}."""
    mask = in_windows(t_fcu_us, windows)
    lat = np.asarray(lat_ns)
    t = np.asarray(t_fcu_us)
    n_win = sum(1 for w in windows if t.size and int(w[0]) <= int(t[-1])
                and (w[1] is None or int(w[1]) >= int(t[0])))
    return {"training": latency_figures(lat[mask]), "outside": latency_figures(lat[~mask]),
            "training_windows": n_win}


def ratio(a, b) -> float | None:
    """a / b rounded, or None if either is missing or b is 0."""
    if a is None or b is None or b == 0:
        return None
    return round(float(a) / float(b), 2)
