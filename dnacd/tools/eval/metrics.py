"""Evaluation metrics: pure functions on sim_link ground-truth columns.

Every function takes the column arrays of one run (``sim_link.truth.read_truth``:
``{name: np.ndarray}``, one row per control tick) and returns plain floats or
arrays. The definitions (also in docs/eval.md):

- window: rows with ``t_s >= warmup_s`` (and ``t_s < end_s`` if given).
- attitude error per axis [rad]: target minus TRUE attitude,
  ``e_roll = roll_target - roll``, ``e_pitch = pitch_target - pitch``
  (the FCU's noisy estimate ``roll_est`` is not used).
- attitude_l2_deg: ``sqrt(mean(e_roll^2 + e_pitch^2))`` in deg, i.e. the RMS
  over time of the norm of the (roll, pitch) error.
- position_l2_cm: RMS over time of ``|pos_d - pos|`` (3-D, NED) in cm;
  velocity_l2_cms: same with velocities, cm/s.
- sigma_roll_deg / sigma_pitch_deg: standard deviation (population) of
  e_roll / e_pitch over the window, deg.
- effort_rms: RMS over time of the norm of the added torque the vehicle
  applied (``offset_applied_roll/pitch``), normalized torque.
- saturation_pct: % of window rows where |added torque| on either axis is at
  the companion's authority limit (>= 0.999 * authority).
- per-lap attitude error: attitude_l2_deg over consecutive windows of one
  trajectory period, starting at warmup_s (a partial last lap is dropped).
- moving RMS: trailing RMS of the error norm over ``win_s`` seconds.
- time to adapt: after ``t_on_s``, the first time from which the moving RMS
  stays below ``threshold_deg`` until the end of the window.
"""

from __future__ import annotations

import math

import numpy as np

DEG = 180.0 / math.pi

# Columns the metrics need (a truth file without them is not a sim_link truth file).
REQUIRED = ("t_s", "roll", "pitch", "roll_target", "pitch_target", "pos_n", "pos_e", "pos_d",
            "pos_d_n", "pos_d_e", "pos_d_d", "vel_n", "vel_e", "vel_d", "vel_d_n", "vel_d_e", "vel_d_d",
            "offset_applied_roll", "offset_applied_pitch")


class MetricsError(ValueError):
    """Truth data unusable for metrics (missing column, empty window); names what."""


def check_columns(cols: dict) -> None:
    """Raise MetricsError naming the first missing required column."""
    for c in REQUIRED:
        if c not in cols:
            raise MetricsError(f"truth data has no column {c!r} (has {len(cols)} columns)")


def window_mask(t_s: np.ndarray, warmup_s: float, end_s: float | None = None) -> np.ndarray:
    """Boolean mask of rows with warmup_s <= t_s (< end_s if given)."""
    m = t_s >= warmup_s
    if end_s is not None:
        m &= t_s < end_s
    return m


def attitude_errors(cols: dict) -> tuple[np.ndarray, np.ndarray]:
    """(e_roll, e_pitch) [rad]: target minus true attitude, per row."""
    return cols["roll_target"] - cols["roll"], cols["pitch_target"] - cols["pitch"]


def error_norm_deg(cols: dict) -> np.ndarray:
    """Norm of the (roll, pitch) attitude error per row [deg]."""
    er, ep = attitude_errors(cols)
    return np.hypot(er, ep) * DEG


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if v.size else math.nan


def compute(cols: dict, *, warmup_s: float, authority: float, lap_s: float | None = None,
            end_s: float | None = None) -> dict:
    """All scalar metrics of one run over the window (see the module docstring).

    authority: the companion's added-torque limit [normalized torque], for
    saturation_pct; lap_s: trajectory period [s] for the per-lap errors (None:
    no laps). Returns a flat dict of floats (+ ``lap_attitude_l2_deg`` list).
    Raises MetricsError when a column is missing or the window is empty.
    """
    check_columns(cols)
    t = cols["t_s"]
    m = window_mask(t, warmup_s, end_s)
    n = int(m.sum())
    if n == 0:
        raise MetricsError(f"no truth rows in the window t_s >= {warmup_s} s"
                           f"{'' if end_s is None else f' and < {end_s} s'} (last t_s {t[-1] if t.size else None})")
    er, ep = attitude_errors(cols)
    er, ep = er[m], ep[m]
    dp = np.stack([cols[f"pos_d_{a}"] - cols[f"pos_{a}"] for a in "ned"], axis=1)[m]
    dv = np.stack([cols[f"vel_d_{a}"] - cols[f"vel_{a}"] for a in "ned"], axis=1)[m]
    ur, up = cols["offset_applied_roll"][m], cols["offset_applied_pitch"][m]
    lim = 0.999 * authority
    out = {
        "window_s": float(t[m][-1] - t[m][0]) if n > 1 else 0.0,
        "window_rows": n,
        "attitude_l2_deg": float(np.sqrt(np.mean(er * er + ep * ep))) * DEG,
        "position_l2_cm": float(np.sqrt(np.mean(np.sum(dp * dp, axis=1)))) * 100.0,
        "velocity_l2_cms": float(np.sqrt(np.mean(np.sum(dv * dv, axis=1)))) * 100.0,
        "sigma_roll_deg": float(np.std(er)) * DEG,
        "sigma_pitch_deg": float(np.std(ep)) * DEG,
        "roll_rms_deg": _rms(er) * DEG,
        "pitch_rms_deg": _rms(ep) * DEG,
        "max_attitude_err_deg": float(np.max(np.hypot(er, ep))) * DEG,
        "effort_rms": float(np.sqrt(np.mean(ur * ur + up * up))),
        "saturation_pct": 100.0 * float(np.mean((np.abs(ur) >= lim) | (np.abs(up) >= lim))),
    }
    out["lap_attitude_l2_deg"] = lap_errors(cols, warmup_s=warmup_s, lap_s=lap_s, end_s=end_s) if lap_s else []
    return out


def lap_errors(cols: dict, *, warmup_s: float, lap_s: float, end_s: float | None = None) -> list[float]:
    """attitude_l2_deg per complete lap of lap_s seconds from warmup_s [deg]."""
    if not lap_s or lap_s <= 0:
        raise MetricsError(f"lap_s={lap_s!r}: must be > 0")
    t = cols["t_s"]
    e2 = np.square(error_norm_deg(cols))
    # the last row covers one tick more: a 10 s run at 250 Hz ends at 9.996 s but holds 10 s
    tick = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    stop = float(t[-1]) + tick if end_s is None else min(float(t[-1]) + tick, end_s)
    out = []
    k = 0
    while warmup_s + (k + 1) * lap_s <= stop + 1e-9:
        m = (t >= warmup_s + k * lap_s) & (t < warmup_s + (k + 1) * lap_s)
        if m.any():
            out.append(float(np.sqrt(np.mean(e2[m]))))
        k += 1
    return out


def moving_rms(t_s: np.ndarray, v: np.ndarray, win_s: float) -> np.ndarray:
    """Trailing RMS of v over the last win_s seconds at every row (same units as v).

    Rows are assumed evenly spaced in time (one per control tick); the first
    rows average over what exists so far.
    """
    if v.size == 0:
        return v.astype(float)
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    w = max(1, int(round(win_s / dt))) if dt > 0 else 1
    c = np.concatenate([[0.0], np.cumsum(np.square(v, dtype=float))])
    idx = np.arange(v.size)
    lo = np.maximum(0, idx + 1 - w)
    return np.sqrt((c[idx + 1] - c[lo]) / (idx + 1 - lo))


def time_to_adapt(cols: dict, *, t_on_s: float, threshold_deg: float, win_s: float = 1.0,
                  end_s: float | None = None) -> float:
    """Seconds after t_on_s until the moving RMS attitude error (win_s trailing)
    falls below threshold_deg for good (until end_s / the end). inf if never;
    0.0 if it never rose above the threshold after t_on_s."""
    t = cols["t_s"]
    mr = moving_rms(t, error_norm_deg(cols), win_s)
    m = window_mask(t, t_on_s, end_s)
    if not m.any():
        raise MetricsError(f"no truth rows after t_on_s = {t_on_s} s")
    tt, mm = t[m], mr[m]
    above = np.nonzero(mm >= threshold_deg)[0]
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == mm.size - 1:
        return math.inf
    return float(tt[last + 1] - t_on_s)


def tracking_lost(cols: dict, *, warmup_s: float, limit_deg: float, win_s: float = 1.0) -> bool:
    """True when the moving RMS attitude error exceeds limit_deg anywhere after
    warmup_s, or the true attitude became non-finite (the vehicle diverged)."""
    t = cols["t_s"]
    m = window_mask(t, warmup_s)
    if not np.all(np.isfinite(cols["roll"][m])) or not np.all(np.isfinite(cols["pitch"][m])):
        return True
    mr = moving_rms(t, error_norm_deg(cols), win_s)[m]
    return bool(mr.size and np.nanmax(mr) > limit_deg)
