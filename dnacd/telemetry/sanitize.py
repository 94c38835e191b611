"""What gets logged of the rows the producer wrote: numeric columns, bad rows dropped and counted.

:meth:`RowSanitizer.batch` drains every ring of a :class:`~.producer.Producer`
and returns the batch the worker logs (see worker.Sender.send_batch):

- steps, training, poses: (N, ncols) float64 arrays; a row that is not
  ``ncols`` numbers is dropped. NaN and Inf values pass as they are, except
  that a pose whose time, wall time, position or velocity is not finite is
  left out (and counted nowhere); its quaternion may be NaN (drawn level).
- events: (t_us, wall_s, level, text) with the level mapped to a rerun level
  name (:func:`level_name`) and the text cut to 4000 characters.
- rates: (t_us, wall_s, {name: rate_hz}); a value that is not a number is dropped.
- targets: (t_s, n, e, d), FCU time converted to [s].

Every other dropped row adds one to ``bad_rows``.
"""

from __future__ import annotations

import logging

import numpy as np

from dnacd.telemetry.producer import POSE_COLS, STEP_COLS, TRAIN_COLS, Producer

MAX_TEXT_CHARS = 4000  # event text beyond this is cut

_LEVELS = {
    "trace": "TRACE", "debug": "DEBUG", "info": "INFO", "notice": "INFO", "warn": "WARN",
    "warning": "WARN", "error": "ERROR", "err": "ERROR", "critical": "CRITICAL", "fatal": "CRITICAL",
}


def level_name(level) -> str:
    """rerun's level name of a logging level (int) or level name (any case); unknown: INFO."""
    if isinstance(level, int) and not isinstance(level, bool):
        if level >= logging.CRITICAL:
            return "CRITICAL"
        if level >= logging.ERROR:
            return "ERROR"
        if level >= logging.WARNING:
            return "WARN"
        if level >= logging.INFO:
            return "INFO"
        return "DEBUG"
    return _LEVELS.get(str(level).lower(), "INFO")


def to_float_rows(rows: list, ncols: int) -> tuple[np.ndarray, int]:
    """Rows of numbers -> (N, ncols) float64 array; malformed rows are dropped and counted."""
    try:
        a = np.asarray(rows, dtype=np.float64)
        if a.ndim == 2 and a.shape[1] == ncols:
            return a, 0
    except (TypeError, ValueError):
        pass
    good = []
    for r in rows:
        try:
            v = np.asarray(r, dtype=np.float64)
            if v.shape == (ncols,):
                good.append(v)
        except (TypeError, ValueError):
            pass
    bad = len(rows) - len(good)
    return (np.vstack(good) if good else np.empty((0, ncols))), bad


class RowSanitizer:
    """Drains the rings into one batch; see the module docstring. Counter: bad_rows."""

    def __init__(self) -> None:
        self.bad_rows = 0

    def batch(self, rings: Producer) -> tuple[dict | None, int]:
        """Drain every ring: (the batch, or None if nothing was left; the rows it holds, targets not counted)."""
        # Drained in this order, each cleaned before the next is drained.
        parts = {
            "steps": self._numeric(rings.steps, STEP_COLS),
            "events": self._events(rings.events.drain()),
            "train": self._numeric(rings.train, TRAIN_COLS),
            "rates": self._rates(rings.rates.drain()),
            "targets": self._targets(rings.targets.drain()),
        }
        poses = self._numeric(rings.poses, POSE_COLS)
        parts["poses"] = poses[np.isfinite(poses[:, :8]).all(axis=1)]
        b = {k: v for k, v in parts.items() if len(v)}
        n = sum(len(v) for k, v in b.items() if k != "targets")
        return (b if b else None), n

    def _numeric(self, ring, ncols: int) -> np.ndarray:
        rows = ring.drain()
        if not rows:
            return np.empty((0, ncols))
        a, bad = to_float_rows(rows, ncols)
        self.bad_rows += bad
        return a

    def _events(self, rows: list) -> list:
        good = []
        for t, wall, level, text in rows:
            try:
                good.append((float(t), float(wall), level_name(level), str(text)[:MAX_TEXT_CHARS]))
            except (TypeError, ValueError):
                self.bad_rows += 1
        return good

    def _rates(self, rows: list) -> list:
        good = []
        for t, wall, rates in rows:
            clean = {}
            for name, v in rates.items():
                if isinstance(v, dict):
                    v = v.get("rate_hz")
                try:
                    clean[str(name)] = float(v)
                except (TypeError, ValueError):
                    self.bad_rows += 1
            try:
                good.append((float(t), float(wall), clean))
            except (TypeError, ValueError):
                self.bad_rows += 1
        return good

    def _targets(self, rows: list) -> list:
        good = []
        for t, tn, te, td in rows:
            try:
                good.append((float(t) * 1e-6, float(tn), float(te), float(td)))  # FCU time [us] -> [s]
            except (TypeError, ValueError):
                self.bad_rows += 1
        return good
