"""The telemetry object the control task talks to, and its sender thread.

Contract (agreed interface): the control task calls ``step`` once per
control step and ``event`` / ``training`` / ``link_rates`` / ``pose`` when it
has them. Each call only appends one tuple to a bounded ring (O(1), no
rerun call, no lock, never blocks, never raises). A daemon thread wakes at
``rate_hz``, drains the rings and sends them to rerun in columns
(``send_columns``): one call per entity per flush instead of one per sample.
When the sender is slower than the producer (a sink that blocks, e.g. a gRPC
viewer that went away), the rings overwrite their oldest rows and count them
as dropped; the control task never notices. ``close`` flushes and stops the
thread in bounded time even if the sink hangs (the thread is a daemon and is
abandoned after the join timeout).

Units in: angles [rad], rates [rad/s], torques [normalized], FCU time [us].
What is logged where (and in which unit) is in :mod:`.entities`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque

import numpy as np
import rerun as rr

from . import entities as E
from .blueprint import make_blueprint
from .config import TelemetryConfig, parse_section
from .ring import Ring
from .sink import SinkHandle, TelemetryError, open_sink

log = logging.getLogger("dnacd.telemetry")

_NAN = float("nan")
_RAD2DEG = 180.0 / math.pi
_STEP_COLS = 14  # t_us, wall_s, x0, x1, xd0, xd1, ua0, ua1, ut0, ut1, f0, f1, w_norm, authority
_POSE_COLS = 12  # t_us, wall_s, pos(3), vel(3), quat xyzw(4)  (target path kept aside)
PATH_MIN_DT_S = 0.1  # path decimation [s of FCU time]
PATH_MAX_POINTS = 6000  # path length bound [points] (10 min at 10 Hz)
PATH_SEND_PERIOD_S = 1.0  # re-send the whole path strip at most this often [s wall]
CLOSE_TIMEOUT_S = 3.0

# Colours of the series (RGB); the browser test looks for them in the screenshot.
COLOR_ACTUAL = (31, 119, 255)
COLOR_TARGET = (255, 160, 20)
COLOR_ERROR = (230, 40, 40)
COLOR_ADDED = (40, 200, 90)
COLOR_TOTAL = (170, 90, 230)

_LEVELS = {
    "trace": "TRACE", "debug": "DEBUG", "info": "INFO", "notice": "INFO", "warn": "WARN",
    "warning": "WARN", "error": "ERROR", "err": "ERROR", "critical": "CRITICAL", "fatal": "CRITICAL",
}


def _level(level) -> str:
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


def _to_float_rows(rows: list, ncols: int) -> tuple[np.ndarray, int]:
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


class OffTelemetry:
    """mode = "off": every call is a no-op (near zero cost); same API as :class:`Telemetry`."""

    mode = "off"
    error: str | None = None
    urls: dict = {}

    def __init__(self, error: str | None = None) -> None:
        self.error = error

    def step(self, t_fcu_us, x, x_d, u_add, u_total, f_hat, w_norm, authority) -> None:
        pass

    def event(self, t_fcu_us, level, text) -> None:
        pass

    def training(self, t_fcu_us, cycle, loss) -> None:
        pass

    def link_rates(self, t_fcu_us, rates) -> None:
        pass

    def pose(self, t_fcu_us, pos_ned, vel_ned, quat_wxyz, target_ned=None) -> None:
        pass

    def stats(self) -> dict:
        return {"mode": "off", "sink": "off" if self.error is None else f"off (failed: {self.error})",
                "urls": {}, "sent_rows": 0, "dropped_rows": 0, "flushes": 0,
                "errors": 0 if self.error is None else 1, "last_error": self.error, "pending_rows": 0,
                "bad_rows": 0, "max_flush_ms": 0.0, "sender_alive": False}

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        pass


class Telemetry:
    """Rerun telemetry; build it with :meth:`from_config`. See the module docstring."""

    # -- construction ---------------------------------------------------------
    @staticmethod
    def from_config(section: dict | TelemetryConfig | None, *, strict: bool = False,
                    application_id: str = "dnacd", recording_id: str | None = None):
        """Build the telemetry for a ``[telemetry]`` section.

        A bad key or value raises :class:`~.config.TelemetryConfigError`. If the
        sink cannot be opened (no display for spawn, unwritable path, port in
        use), ``strict=True`` raises :class:`TelemetryError`; otherwise (the
        daemon's default: telemetry must never keep a vehicle from flying) the
        error is logged and an :class:`OffTelemetry` carrying it in ``error``
        and ``stats()`` is returned.
        """
        cfg = parse_section(section)
        if cfg.mode == "off":
            return OffTelemetry()
        try:
            return Telemetry(cfg, application_id=application_id, recording_id=recording_id)
        except TelemetryError as e:
            if strict:
                raise
            log.error("telemetry disabled: %s", e)
            return OffTelemetry(error=str(e))

    def __init__(self, cfg: TelemetryConfig, *, application_id: str = "dnacd",
                 recording_id: str | None = None) -> None:
        self.cfg = cfg
        self.mode = cfg.mode
        self.error: str | None = None
        n = cfg.buffer_steps
        small = min(n, 4096)
        self._steps = Ring(n)
        self._poses = Ring(n)
        self._events = Ring(small)
        self._train = Ring(small)
        self._rates = Ring(small)
        self._targets = Ring(small)
        self._rings = (self._steps, self._poses, self._events, self._train, self._rates, self._targets)
        self._time = time.time
        self._bad_inputs = 0
        # Sender-side state (touched only by the sender thread, read by stats()).
        self._sent_rows = 0
        self._bad_rows = 0
        self._flushes = 0
        self._errors = 0
        self._last_error: str | None = None
        self._max_flush_s = 0.0
        self._path: deque = deque(maxlen=PATH_MAX_POINTS)
        self._target_path: deque = deque(maxlen=PATH_MAX_POINTS)
        self._path_last_t = -1e18
        self._target_last_t = -1e18
        self._path_dirty = False
        self._path_sent_wall = 0.0
        self._link_names: set[str] = set()

        kw = {"recording_id": recording_id} if recording_id else {}
        self._rec = rr.RecordingStream(application_id, **kw)
        self._handle: SinkHandle = open_sink(cfg, self._rec)
        self.urls = dict(self._handle.urls)
        log.info("telemetry: %s", self._handle.description)
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="dnacd-telemetry", daemon=True)
        self._thread.start()

    # -- producer side (control task): O(1), never blocks, never raises --------
    def step(self, t_fcu_us, x, x_d, u_add, u_total, f_hat, w_norm, authority) -> None:
        """One control step.

        t_fcu_us: FCU time [us]; x, x_d: attitude and target [rad] (roll, pitch);
        u_add: added torque sent, u_total: total torque applied [normalized];
        f_hat: f_hat(x) [rad/s] or None; w_norm: |W_hat| or None; authority: watchdog 0..1.
        """
        try:
            if f_hat is None:
                f0 = f1 = _NAN
            else:
                f0 = f_hat[0]
                f1 = f_hat[1]
            self._steps.push((t_fcu_us, self._time(), x[0], x[1], x_d[0], x_d[1], u_add[0], u_add[1],
                              u_total[0], u_total[1], f0, f1, _NAN if w_norm is None else w_norm, authority))
        except Exception:  # malformed input must never reach the control loop
            self._bad_inputs += 1

    def event(self, t_fcu_us, level, text) -> None:
        """A text event (watchdog transition with its reason, fault, notice). level: logging name or int."""
        try:
            self._events.push((t_fcu_us, self._time(), level, text))
        except Exception:
            self._bad_inputs += 1

    def training(self, t_fcu_us, cycle, loss) -> None:
        """One finished training cycle: its number and loss."""
        self._train.push((t_fcu_us, self._time(), cycle, loss))

    def link_rates(self, t_fcu_us, rates) -> None:
        """Message rates: {MSGNAME: rate_hz} or the status shape {MSGNAME: {"rate_hz": ...}}."""
        try:
            self._rates.push((t_fcu_us, self._time(), dict(rates)))
        except Exception:
            self._bad_inputs += 1

    def pose(self, t_fcu_us, pos_ned, vel_ned, quat_wxyz, target_ned=None) -> None:
        """Vehicle pose: position [m] and velocity [m/s] in NED, attitude quaternion (w, x, y, z).

        target_ned: optional position target [m] (drawn as /world/target_path).
        """
        try:
            p, v, q = pos_ned, vel_ned, quat_wxyz
            wall = self._time()
            if q is None:  # position only: the box is drawn level
                self._poses.push((t_fcu_us, wall, p[0], p[1], p[2], v[0], v[1], v[2], _NAN, _NAN, _NAN, _NAN))
            else:  # rerun wants quaternions as (x, y, z, w)
                self._poses.push((t_fcu_us, wall, p[0], p[1], p[2], v[0], v[1], v[2], q[1], q[2], q[3], q[0]))
            if target_ned is not None:
                self._targets.push((t_fcu_us, target_ned[0], target_ned[1], target_ned[2]))
        except Exception:
            self._bad_inputs += 1

    # -- status ----------------------------------------------------------------
    def stats(self) -> dict:
        """Counters: sent/dropped rows (all streams), flushes, sink, errors."""
        return {
            "mode": self.mode,
            "sink": self._handle.description,
            "urls": dict(self.urls),
            "sent_rows": self._sent_rows,
            "dropped_rows": sum(r.dropped for r in self._rings),
            "flushes": self._flushes,
            "errors": self._errors,
            "last_error": self._last_error,
            "pending_rows": sum(r.pending() for r in self._rings),
            "bad_rows": self._bad_rows + self._bad_inputs,
            "max_flush_ms": round(self._max_flush_s * 1e3, 3),
            "sender_alive": self._thread.is_alive(),
        }

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Flush what is buffered, close the sink, stop the thread; returns within ~timeout_s."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("telemetry: sender still blocked in the sink after %.1f s; abandoning it", timeout_s)
        self._handle.close()

    # -- sender thread -----------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        try:
            self._send_static()
        except Exception as e:
            self._note_error(e)
        while not self._stop.is_set():
            t0 = time.monotonic()
            self._flush_once()
            busy = time.monotonic() - t0
            # Keep at least a fifth of the period idle so a slow sink cannot hog the GIL.
            self._stop.wait(max(period - busy, 0.2 * period))
        self._flush_once()
        try:
            self._send_path(force=True)
            # disconnect() finalizes an .rrd (footer) and closes gRPC connections.
            self._rec.flush(timeout_sec=1.0)
        except Exception as e:
            self._note_error(e)
        try:
            self._rec.disconnect()
        except Exception as e:
            self._note_error(e)

    def _note_error(self, e: BaseException) -> None:
        self._errors += 1
        msg = f"{type(e).__name__}: {e}"
        if self._errors <= 3 or self._errors % 1000 == 0:
            log.warning("telemetry: send failed (%d so far): %s", self._errors, msg)
        self._last_error = msg

    def _flush_once(self) -> None:
        t0 = time.monotonic()
        for fn in (self._send_steps, self._send_events, self._send_training, self._send_rates,
                   self._send_poses, self._send_path):
            try:
                fn()
            except Exception as e:
                self._note_error(e)
        self._flushes += 1
        self._max_flush_s = max(self._max_flush_s, time.monotonic() - t0)

    def _send_static(self) -> None:
        rec = self._rec
        rec.send_blueprint(make_blueprint(), make_active=True, make_default=True)
        style = {"actual": COLOR_ACTUAL, "target": COLOR_TARGET, "error": COLOR_ERROR}
        for axis in E.AXES:
            for kind, path in (("actual", E.TRACKING_ACTUAL), ("target", E.TRACKING_TARGET),
                               ("error", E.TRACKING_ERROR)):
                rec.log(path.format(axis=axis), rr.SeriesLines(colors=style[kind], names=f"{axis} {kind} [deg]",
                                                               widths=2.0), static=True)
            rec.log(E.OFFSET_ADDED.format(axis=axis), rr.SeriesLines(colors=COLOR_ADDED if axis == "roll" else
                                                                     (20, 140, 60), names=f"{axis} added", widths=2.0),
                    static=True)
            rec.log(E.OFFSET_TOTAL.format(axis=axis), rr.SeriesLines(colors=COLOR_TOTAL if axis == "roll" else
                                                                     (110, 50, 160), names=f"{axis} total", widths=2.0),
                    static=True)
            rec.log(E.F_HAT.format(axis=axis), rr.SeriesLines(names=f"f_hat {axis} [rad/s]", widths=2.0), static=True)
        rec.log(E.W_NORM, rr.SeriesLines(names="|W_hat|", widths=2.0), static=True)
        rec.log(E.LOSS, rr.SeriesLines(names="loss", widths=2.0), static=True)
        rec.log(E.AUTHORITY, rr.SeriesLines(names="authority", colors=(240, 200, 40), widths=2.0), static=True)
        rec.log(E.WORLD, rr.ViewCoordinates.FRD, static=True)  # NED: x north, y east, z down
        rec.log(E.VEHICLE_BODY, rr.Boxes3D(half_sizes=[0.2, 0.2, 0.04], colors=(200, 200, 200)), static=True)
        rec.log(E.VEHICLE_NOSE, rr.Arrows3D(vectors=[0.4, 0.0, 0.0], colors=(255, 60, 60)), static=True)

    @staticmethod
    def _indexes(a: np.ndarray) -> list:
        return [rr.TimeColumn(E.TIMELINE_FCU, duration=a[:, 0] * 1e-6),
                rr.TimeColumn(E.TIMELINE_WALL, timestamp=a[:, 1])]

    def _send_steps(self) -> None:
        rows = self._steps.drain()
        if not rows:
            return
        a, bad = _to_float_rows(rows, _STEP_COLS)
        self._bad_rows += bad
        if len(a) == 0:
            return
        idx = self._indexes(a)
        send = self._rec.send_columns
        deg = a[:, 2:6] * _RAD2DEG
        for i, axis in enumerate(E.AXES):
            x, xd = deg[:, i], deg[:, 2 + i]
            send(E.TRACKING_ACTUAL.format(axis=axis), idx, rr.Scalars.columns(scalars=x))
            send(E.TRACKING_TARGET.format(axis=axis), idx, rr.Scalars.columns(scalars=xd))
            send(E.TRACKING_ERROR.format(axis=axis), idx, rr.Scalars.columns(scalars=x - xd))
            send(E.OFFSET_ADDED.format(axis=axis), idx, rr.Scalars.columns(scalars=a[:, 6 + i]))
            send(E.OFFSET_TOTAL.format(axis=axis), idx, rr.Scalars.columns(scalars=a[:, 8 + i]))
        if not np.isnan(a[:, 10]).all():
            send(E.F_HAT.format(axis="roll"), idx, rr.Scalars.columns(scalars=a[:, 10]))
            send(E.F_HAT.format(axis="pitch"), idx, rr.Scalars.columns(scalars=a[:, 11]))
        if not np.isnan(a[:, 12]).all():
            send(E.W_NORM, idx, rr.Scalars.columns(scalars=a[:, 12]))
        send(E.AUTHORITY, idx, rr.Scalars.columns(scalars=a[:, 13]))
        self._sent_rows += len(a)

    def _send_events(self) -> None:
        rows = self._events.drain()
        if not rows:
            return
        good = []
        for t, wall, level, text in rows:
            try:
                good.append((float(t), float(wall), _level(level), str(text)[:4000]))
            except (TypeError, ValueError):
                self._bad_rows += 1
        if not good:
            return
        a = np.array([(g[0], g[1]) for g in good])
        self._rec.send_columns(E.WATCHDOG_LOG, self._indexes(a),
                               rr.TextLog.columns(text=[g[3] for g in good], level=[g[2] for g in good]))
        self._sent_rows += len(good)

    def _send_training(self) -> None:
        rows = self._train.drain()
        if not rows:
            return
        a, bad = _to_float_rows(rows, 4)
        self._bad_rows += bad
        if len(a) == 0:
            return
        idx = self._indexes(a) + [rr.TimeColumn(E.TIMELINE_CYCLE, sequence=a[:, 2].astype(np.int64))]
        self._rec.send_columns(E.LOSS, idx, rr.Scalars.columns(scalars=a[:, 3]))
        self._sent_rows += len(a)

    def _send_rates(self) -> None:
        rows = self._rates.drain()
        if not rows:
            return
        per_msg: dict[str, list] = {}
        for t, wall, rates in rows:
            for name, v in rates.items():
                if isinstance(v, dict):
                    v = v.get("rate_hz")
                try:
                    per_msg.setdefault(str(name), []).append((float(t), float(wall), float(v)))
                except (TypeError, ValueError):
                    self._bad_rows += 1
        for name, vals in per_msg.items():
            a = np.array(vals)
            safe = "".join(c if (c.isalnum() or c == "_") else "_" for c in name) or "_"
            if safe not in self._link_names:
                self._link_names.add(safe)
                self._rec.log(E.LINK_RATE.format(msg=safe), rr.SeriesLines(names=f"{safe} [Hz]"), static=True)
            self._rec.send_columns(E.LINK_RATE.format(msg=safe), self._indexes(a),
                                   rr.Scalars.columns(scalars=a[:, 2]))
        self._sent_rows += len(rows)

    def _send_poses(self) -> None:
        rows = self._poses.drain()
        trows = self._targets.drain()
        for t, n, e, d in trows:
            try:
                t_s = float(t) * 1e-6
                if t_s - self._target_last_t >= PATH_MIN_DT_S or t_s < self._target_last_t:
                    self._target_path.append((float(n), float(e), float(d)))
                    self._target_last_t = t_s
                    self._path_dirty = True
            except (TypeError, ValueError):
                self._bad_rows += 1
        if not rows:
            return
        a, bad = _to_float_rows(rows, _POSE_COLS)
        self._bad_rows += bad
        a = a[np.isfinite(a[:, :8]).all(axis=1)]
        if len(a) == 0:
            return
        # Missing or degenerate quaternions become identity (drawn level).
        q = np.nan_to_num(a[:, 8:12], nan=0.0, posinf=0.0, neginf=0.0)
        qn = np.linalg.norm(q, axis=1, keepdims=True)
        q = np.where(qn > 1e-9, q / np.maximum(qn, 1e-12), np.array([0.0, 0.0, 0.0, 1.0]))
        idx = self._indexes(a)
        self._rec.send_columns(E.VEHICLE, idx, rr.Transform3D.columns(translation=a[:, 2:5], quaternion=q))
        self._rec.send_columns(E.VELOCITY, idx, rr.Arrows3D.columns(origins=a[:, 2:5], vectors=a[:, 5:8]))
        for row in a:
            t_s = row[0] * 1e-6
            if t_s - self._path_last_t >= PATH_MIN_DT_S or t_s < self._path_last_t:
                self._path.append((row[2], row[3], row[4]))
                self._path_last_t = t_s
                self._path_dirty = True
        self._last_pose_t = (a[-1, 0], a[-1, 1])
        self._sent_rows += len(a)

    def _send_path(self, force: bool = False) -> None:
        if not self._path_dirty:
            return
        now = time.monotonic()
        if not force and now - self._path_sent_wall < PATH_SEND_PERIOD_S:
            return
        self._path_sent_wall = now
        self._path_dirty = False
        t_us, wall = getattr(self, "_last_pose_t", (0.0, self._time()))
        self._rec.set_time(E.TIMELINE_FCU, duration=t_us * 1e-6)
        self._rec.set_time(E.TIMELINE_WALL, timestamp=wall)
        if len(self._path) >= 2:
            self._rec.log(E.PATH, rr.LineStrips3D([np.array(self._path)], colors=(60, 160, 255), radii=0.02))
        if len(self._target_path) >= 2:
            self._rec.log(E.TARGET_PATH, rr.LineStrips3D([np.array(self._target_path)], colors=(255, 160, 20),
                                                          radii=0.015))
