"""The telemetry object the control task talks to, its sender thread, and the worker process.

Contract (agreed interface): the control task calls ``step`` once per
control step and ``event`` / ``training`` / ``link_rates`` / ``pose`` when it
has them. Each call only appends one tuple to a bounded ring (O(1), no
rerun call, no lock, never blocks, never raises). A daemon thread wakes at
``rate_hz``, drains the rings, turns them into numeric columns and ships
them, non-blocking, over a socket to a child process
(:mod:`.worker`, ``python -m dnacd.telemetry.worker``) that owns the rerun
RecordingStream and makes every rerun call. The daemon process never
imports rerun: rerun's native calls hold the GIL for a large share of each
second, which the control loop would otherwise wait for.

Losses are counted, never waited for: when the sender is slower than the
producer the rings overwrite their oldest rows; when the worker falls
behind (its socket and a bounded out-buffer are full) a whole flush is
dropped; when the worker dies (crash, kill) the error shows in ``stats()``
(``last_error``, ``worker_alive``) and every later row counts as dropped;
the control task notices none of it. ``close`` flushes, asks the worker to
finalize its sink (an .rrd gets its footer) and returns within about
``timeout_s`` whatever the worker does (it is killed at the deadline).

Units in: angles [rad], rates [rad/s], torques [normalized], FCU time [us].
What is logged where (and in which unit) is in :mod:`.entities`.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from dnacd.core.params import parse_table
from dnacd.telemetry.config import TelemetryConfig, TelemetryError
from dnacd.telemetry.ring import Ring
from dnacd.telemetry.wire import Reader, WireError, frame

log = logging.getLogger("dnacd.telemetry")

_NAN = float("nan")
_STEP_COLS = 14  # t_us, wall_s, x0, x1, xd0, xd1, ua0, ua1, ut0, ut1, f0, f1, w_norm, authority
_POSE_COLS = 12  # t_us, wall_s, pos(3), vel(3), quat xyzw(4)  (target path kept aside)
PATH_MIN_DT_S = 0.1  # path decimation [s of FCU time]
PATH_MAX_POINTS = 6000  # path length bound [points] (10 min at 10 Hz)
PATH_SEND_PERIOD_S = 1.0  # re-send the whole path strip at most this often [s wall]
CLOSE_TIMEOUT_S = 3.0
WORKER_START_TIMEOUT_S = 30.0  # import rerun + open the sink (serve waits for its web child) [s]
MAX_OUTBUF_BYTES = 16 * 1024 * 1024  # bytes queued for a slow worker before flushes are dropped
_PKG_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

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
                "bad_rows": 0, "max_flush_ms": 0.0, "sender_alive": False, "worker_pid": None,
                "worker_alive": False, "rerun_in_process": "rerun_bindings" in sys.modules}

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        pass


class Telemetry:
    """Rerun telemetry through a worker process; build it with :meth:`from_config`. See the module docstring."""

    # -- construction ---------------------------------------------------------
    @staticmethod
    def from_config(section: dict | TelemetryConfig | None, *, strict: bool = False,
                    application_id: str = "dnacd", recording_id: str | None = None):
        """Build the telemetry for a ``[telemetry]`` section.

        section: the validated :class:`TelemetryConfig` (``cfg.telemetry``), or
        a raw table validated by the same schema (a bad key or value raises
        :class:`~dnacd.core.params.ConfigError`). If the
        sink cannot be opened (no display for spawn, unwritable path, port in
        use, the worker process cannot start), ``strict=True`` raises
        :class:`TelemetryError`; otherwise (the daemon's default: telemetry must
        never keep a vehicle from flying) the error is logged and an
        :class:`OffTelemetry` carrying it in ``error`` and ``stats()`` is returned.
        """
        cfg = parse_table(TelemetryConfig, section)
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
        self._bad_rows = 0
        self._flushes = 0
        self._errors = 0
        self._last_error: str | None = None
        self._max_flush_s = 0.0
        self._shipped_rows = 0  # rows handed to the worker (accepted into the out-buffer)
        self._lost_rows = 0  # rows dropped after leaving the rings (worker behind or dead)
        self._dropped_batches = 0
        self._worker: dict = {}  # the worker's last report (see worker.Sender.counters)
        self._worker_closed = False  # the worker's final report arrived
        self._worker_dead: str | None = None
        self._outbuf = bytearray()
        self._reader = Reader()

        self._proc, self._sock, desc, urls = self._start_worker(application_id, recording_id)
        self._description = desc
        self.urls = dict(urls)
        log.info("telemetry: %s (worker pid %d)", desc, self._proc.pid)
        self._stop = threading.Event()
        self._deadline = math.inf
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="dnacd-telemetry", daemon=True)
        self._thread.start()

    def _start_worker(self, application_id: str, recording_id: str | None):
        """Start the worker, send it the config, wait for its ready/error answer (bounded)."""
        mine, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = _PKG_ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "dnacd.telemetry.worker", "--fd", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env)
        except OSError as e:
            mine.close()
            raise TelemetryError(f"telemetry: cannot start the worker process ({sys.executable}): {e}") from e
        finally:
            theirs.close()
        cfg = {k: getattr(self.cfg, k) for k in self.cfg.__dataclass_fields__}
        try:
            mine.sendall(frame(("init", cfg, application_id, recording_id)))
            deadline = time.monotonic() + WORKER_START_TIMEOUT_S
            reply = None
            while reply is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TelemetryError(f"telemetry: the worker process did not open the {self.cfg.mode} sink "
                                         f"within {WORKER_START_TIMEOUT_S:.0f} s")
                mine.settimeout(min(left, 0.5))
                try:
                    data = mine.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    rc = proc.wait(5)
                    raise TelemetryError(f"telemetry: the worker process exited with code {rc} before opening "
                                         "the sink (see its messages in the daemon's stderr)")
                self._reader.feed(data)
                msgs = self._reader.messages()
                if msgs:
                    reply = msgs[0]
            if reply[0] == "error":
                raise TelemetryError(reply[1])
            if reply[0] != "ready":
                raise TelemetryError(f"telemetry: unexpected worker answer {reply!r:.100}")
        except (TelemetryError, OSError, WireError, subprocess.TimeoutExpired) as e:
            mine.close()
            self._kill(proc)
            if isinstance(e, TelemetryError):
                raise
            raise TelemetryError(f"telemetry: talking to the worker process failed: {e}") from e
        mine.setblocking(False)
        return proc, mine, reply[1], reply[2]

    @staticmethod
    def _kill(proc: subprocess.Popen) -> None:
        if proc.poll() is None:
            proc.kill()
        try:
            proc.wait(2.0)
        except subprocess.TimeoutExpired:
            log.error("telemetry: worker pid %d did not exit after SIGKILL", proc.pid)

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
    def _in_flight(self) -> int:
        if self._worker_dead is not None or self._worker_closed:
            return 0
        w = self._worker
        return max(self._shipped_rows - w.get("sent_rows", 0) - w.get("failed_rows", 0), 0)

    def stats(self) -> dict:
        """Counters: sent/dropped rows (all streams), flushes, sink, errors, the worker process.

        sent_rows: rows the worker handed to rerun; dropped_rows: rows lost
        anywhere (ring overwrite, worker behind or dead, rerun refused them);
        pending_rows: in the rings or on their way to the worker;
        rerun_in_process: whether rerun's native library is loaded in *this*
        process (False in the daemon: only the worker loads it).
        """
        w = self._worker
        sink = self._description
        if self._worker_dead is not None:
            sink = f"{sink}; worker failed: {self._worker_dead}"
        rc = self._proc.poll()
        last_error = self._last_error or w.get("last_error")
        if rc is not None and self._worker_dead is None and not self._closed and last_error is None:
            # The worker exited between two sender polls: say so now rather than
            # report "not alive" with no reason; the sender's verdict follows.
            last_error = f"telemetry worker pid {self._proc.pid} exited (exit code {rc}); not yet handled"
        return {
            "mode": self.mode,
            "sink": sink,
            "urls": dict(self.urls),
            "sent_rows": w.get("sent_rows", 0),
            "dropped_rows": sum(r.dropped for r in self._rings) + self._lost_rows + w.get("failed_rows", 0),
            "dropped_batches": self._dropped_batches,
            "flushes": self._flushes,
            "errors": self._errors + w.get("errors", 0),
            "last_error": last_error,
            "pending_rows": sum(r.pending() for r in self._rings) + self._in_flight(),
            "bad_rows": self._bad_rows + self._bad_inputs,
            "max_flush_ms": round(self._max_flush_s * 1e3, 3),
            "worker_max_batch_ms": w.get("max_batch_ms", 0.0),
            "sender_alive": self._thread.is_alive(),
            "worker_pid": self._proc.pid,
            "worker_alive": rc is None and self._worker_dead is None,
            "rerun_in_process": "rerun_bindings" in sys.modules,
        }

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Flush what is buffered, let the worker finalize its sink, stop both; returns within ~timeout_s."""
        if self._closed:
            return
        self._closed = True
        self._deadline = time.monotonic() + max(timeout_s - 0.3, 0.1)
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("telemetry: sender thread still busy after %.1f s; abandoning it", timeout_s)
        if self._proc.poll() is None:
            try:
                self._proc.wait(max(self._deadline - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                log.warning("telemetry: worker pid %d did not finish within %.1f s; killing it",
                            self._proc.pid, timeout_s)
                self._kill(self._proc)
        if not self._worker_closed:  # no final report: what it had not confirmed is lost
            self._lost_rows += self._in_flight()
            self._worker_closed = True
        try:
            self._sock.close()
        except OSError:
            pass

    # -- sender thread -----------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            self._flush_once()
            busy = time.monotonic() - t0
            # Keep at least a fifth of the period idle so the sender cannot hog the GIL.
            self._stop.wait(max(period - busy, 0.2 * period))
        self._flush_once()
        try:
            self._finish_worker()
        except Exception as e:
            self._note_error(e)

    def _note_error(self, e: BaseException | str) -> None:
        self._errors += 1
        msg = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
        if self._errors <= 3 or self._errors % 1000 == 0:
            log.warning("telemetry: %s (%d errors so far)", msg, self._errors)
        self._last_error = msg

    def _worker_failed(self, why: str) -> None:
        """The worker is gone: say so once; rows in flight and from now on count as dropped."""
        if self._worker_dead is not None:
            return
        try:
            rc = self._proc.wait(0.5)
        except subprocess.TimeoutExpired:
            rc = None
            self._kill(self._proc)
        reason = f"telemetry worker pid {self._proc.pid} {why} (exit code {rc}); telemetry rows are now dropped"
        self._lost_rows += self._in_flight()
        self._worker_dead = reason
        self._outbuf.clear()
        log.error("%s", reason)
        self._note_error(reason)

    def _poll_worker(self) -> None:
        """Read the worker's reports without blocking; notice its death."""
        if self._worker_dead is not None or self._worker_closed:
            return
        eof = None
        try:
            while True:
                data = self._sock.recv(1 << 16)
                if not data:
                    eof = "closed its socket"
                    break
                self._reader.feed(data)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as e:
            eof = f"socket error {e}"
        try:  # parse before judging an EOF: the final report may precede it
            for m in self._reader.messages():
                if m[0] in ("report", "closed"):
                    self._worker = m[1]
                    if m[0] == "closed":
                        if not self._closed:  # it stopped on its own (SIGTERM): a failure to report
                            self._worker_failed("stopped before close() (terminated?)")
                            return
                        self._worker_closed = True
        except Exception as e:  # a corrupt stream (WireError, bad pickle) means a broken worker
            self._worker_failed(f"sent a corrupt message ({e})")
            return
        if self._worker_closed:
            return
        if eof is not None:
            self._worker_failed(eof)
        elif self._proc.poll() is not None:
            self._worker_failed("exited")

    def _pump(self) -> None:
        """Write as much of the out-buffer as the socket takes now (never blocks)."""
        while self._outbuf and self._worker_dead is None:
            try:
                k = self._sock.send(self._outbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self._worker_failed(f"socket error {e}")
                return
            del self._outbuf[:k]

    def _flush_once(self) -> None:
        t0 = time.monotonic()
        self._poll_worker()
        try:
            batch, n = self._drain_batch()
        except Exception as e:  # never let one odd row stop the sender
            self._note_error(e)
            batch, n = None, 0
        if batch is not None:
            if self._worker_dead is not None or self._worker_closed:
                self._lost_rows += n
            else:
                data = frame(("batch", batch))
                if len(self._outbuf) + len(data) > MAX_OUTBUF_BYTES:
                    self._lost_rows += n  # the worker is behind: drop this flush, never wait
                    self._dropped_batches += 1
                else:
                    self._outbuf += data
                    self._shipped_rows += n
        self._pump()
        self._flushes += 1
        self._max_flush_s = max(self._max_flush_s, time.monotonic() - t0)

    def _finish_worker(self) -> None:
        """At close: send what is left and ``close``, wait for the final report until the deadline."""
        if self._worker_dead is not None:
            return
        self._outbuf += frame(("close",))
        while time.monotonic() < self._deadline and self._worker_dead is None and not self._worker_closed:
            want_w = [self._sock] if self._outbuf else []
            try:
                r, w, _ = select.select([self._sock], want_w, [], max(min(self._deadline - time.monotonic(), 0.1), 0))
            except (OSError, ValueError):
                return
            if w:
                self._pump()
            if r:
                self._poll_worker()

    def _drain_batch(self) -> tuple[dict | None, int]:
        """Drain every ring into numeric columns for the worker (see worker.Sender.send_batch)."""
        b: dict = {}
        n = 0
        rows = self._steps.drain()
        if rows:
            a, bad = _to_float_rows(rows, _STEP_COLS)
            self._bad_rows += bad
            if len(a):
                b["steps"] = a
                n += len(a)
        rows = self._events.drain()
        if rows:
            good = []
            for t, wall, level, text in rows:
                try:
                    good.append((float(t), float(wall), _level(level), str(text)[:4000]))
                except (TypeError, ValueError):
                    self._bad_rows += 1
            if good:
                b["events"] = good
                n += len(good)
        rows = self._train.drain()
        if rows:
            a, bad = _to_float_rows(rows, 4)
            self._bad_rows += bad
            if len(a):
                b["train"] = a
                n += len(a)
        rows = self._rates.drain()
        if rows:
            good = []
            for t, wall, rates in rows:
                clean = {}
                for name, v in rates.items():
                    if isinstance(v, dict):
                        v = v.get("rate_hz")
                    try:
                        clean[str(name)] = float(v)
                    except (TypeError, ValueError):
                        self._bad_rows += 1
                try:
                    good.append((float(t), float(wall), clean))
                except (TypeError, ValueError):
                    self._bad_rows += 1
            if good:
                b["rates"] = good
                n += len(good)
        targets = []
        for t, tn, te, td in self._targets.drain():
            try:
                targets.append((float(t) * 1e-6, float(tn), float(te), float(td)))
            except (TypeError, ValueError):
                self._bad_rows += 1
        if targets:
            b["targets"] = targets
        rows = self._poses.drain()
        if rows:
            a, bad = _to_float_rows(rows, _POSE_COLS)
            self._bad_rows += bad
            a = a[np.isfinite(a[:, :8]).all(axis=1)]
            if len(a):
                b["poses"] = a
                n += len(a)
        return (b if b else None), n
