"""The telemetry object the control task talks to: a facade over three parts.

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

The parts: :mod:`.producer` (the rings and the producer calls),
:mod:`.sanitize` (drained rows -> what gets logged, bad rows counted),
:mod:`.worker_process` (the worker's start, feeding, death and close).
Here: :class:`Telemetry` (construction, the sender thread, ``stats``,
``close``) and :class:`OffTelemetry`.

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
import sys
import threading
import time

from dnacd.core.params import parse_table
from dnacd.telemetry.config import TelemetryConfig, TelemetryError
from dnacd.telemetry.producer import Producer
from dnacd.telemetry.sanitize import RowSanitizer
from dnacd.telemetry.worker_process import WorkerProcess

log = logging.getLogger("dnacd.telemetry")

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


class Telemetry(Producer):
    """Rerun telemetry through a worker process; build it with :meth:`from_config`. See the module docstring.

    The producer calls (step, event, training, link_rates, pose) are
    :class:`~.producer.Producer`'s, inherited rather than forwarded: they run
    at the control rate, and a forwarding call would add to each.
    """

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
        super().__init__(cfg.buffer_steps)
        self.cfg = cfg
        self.mode = cfg.mode
        self.error: str | None = None
        self._sanitizer = RowSanitizer()
        # Sender-side state (touched only by the sender thread, read by stats()).
        self._flushes = 0
        self._errors = 0
        self._last_error: str | None = None
        self._max_flush_s = 0.0

        self._worker = WorkerProcess(cfg, application_id, recording_id, self._note_error)
        self.urls = dict(self._worker.urls)
        log.info("telemetry: %s (worker pid %d)", self._worker.description, self._worker.pid)
        self._stop = threading.Event()
        self._deadline = math.inf
        self._thread = threading.Thread(target=self._run, name="dnacd-telemetry", daemon=True)
        self._thread.start()

    # -- status ----------------------------------------------------------------
    def stats(self) -> dict:
        """Counters: sent/dropped rows (all streams), flushes, sink, errors, the worker process.

        sent_rows: rows the worker handed to rerun; dropped_rows: rows lost
        anywhere (ring overwrite, worker behind or dead, rerun refused them);
        pending_rows: in the rings or on their way to the worker;
        rerun_in_process: whether rerun's native library is loaded in *this*
        process (False in the daemon: only the worker loads it).
        """
        wp = self._worker
        w = wp.report
        sink = wp.description
        if wp.dead is not None:
            sink = f"{sink}; worker failed: {wp.dead}"
        rc = wp.exit_code()
        last_error = self._last_error or w.get("last_error")
        # The worker exited between two sender polls: report it as failed now (sink,
        # reason, error count) rather than "not alive" with no reason; the sender's
        # verdict follows and takes the pending error's place in the count.
        unhandled = rc is not None and wp.dead is None and not wp.closing
        if unhandled:
            why = f"telemetry worker pid {wp.pid} exited (exit code {rc})"
            sink = f"{sink}; worker failed: {why}"
            if last_error is None:
                last_error = f"{why}; not yet handled"
        return {
            "mode": self.mode,
            "sink": sink,
            "urls": dict(self.urls),
            "sent_rows": w.get("sent_rows", 0),
            "dropped_rows": self.dropped() + wp.lost_rows + w.get("failed_rows", 0),
            "dropped_batches": wp.dropped_batches,
            "flushes": self._flushes,
            "errors": self._errors + w.get("errors", 0) + (1 if unhandled else 0),
            "last_error": last_error,
            "pending_rows": self.pending() + wp.in_flight(),
            "bad_rows": self._sanitizer.bad_rows + self.bad_inputs,
            "max_flush_ms": round(self._max_flush_s * 1e3, 3),
            "worker_max_batch_ms": w.get("max_batch_ms", 0.0),
            "sender_alive": self._thread.is_alive(),
            "worker_pid": wp.pid,
            "worker_alive": rc is None and wp.dead is None,
            "rerun_in_process": "rerun_bindings" in sys.modules,
        }

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Flush what is buffered, let the worker finalize its sink, stop both; returns within ~timeout_s."""
        if self._worker.closing:
            return
        self._worker.closing = True
        self._deadline = time.monotonic() + max(timeout_s - 0.3, 0.1)
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("telemetry: sender thread still busy after %.1f s; abandoning it", timeout_s)
        self._worker.stop(self._deadline, timeout_s)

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
            self._worker.finish(self._deadline)
        except Exception as e:
            self._note_error(e)

    def _note_error(self, e: BaseException | str) -> None:
        self._errors += 1
        msg = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
        if self._errors <= 3 or self._errors % 1000 == 0:
            log.warning("telemetry: %s (%d errors so far)", msg, self._errors)
        self._last_error = msg

    def _flush_once(self) -> None:
        t0 = time.monotonic()
        self._worker.poll()
        try:
            batch, n = self._sanitizer.batch(self)
        except Exception as e:  # never let one odd row stop the sender
            self._note_error(e)
            batch, n = None, 0
        if batch is not None:
            self._worker.offer(batch, n)
        self._worker.pump()
        self._flushes += 1
        self._max_flush_s = max(self._max_flush_s, time.monotonic() - t0)
