"""The telemetry worker: the only process that loads rerun (``python -m dnacd.telemetry.worker --fd N``).

Why a process: rerun's native calls hold the GIL (about 78 ms of every
second at 1000 Hz), which the daemon's control loop would otherwise wait for.

Contract: the worker reads messages (:mod:`.wire`) from the socket ``fd``
its parent passed it. The first is ``("init", cfg_dict, application_id,
recording_id)``: it opens the sink (:func:`.sink.open_sink`) on its own
RecordingStream and answers ``("ready", description, urls)`` or ``("error",
message)`` (then exits 2). Then each ``("batch", dict)`` (columns already
made numeric by the parent, see :meth:`Sender.send_batch`) is sent to rerun
with ``send_columns``; about every 0.2 s and at the end it answers
``("report", counters)``. ``("close",)`` or end of file (the parent died)
flushes, finalizes the sink (an .rrd gets its footer), sends a last report
and exits 0. SIGTERM does the same; SIGINT is ignored (a Ctrl-C in the
daemon's terminal must go through the daemon's own shutdown). If the
parent goes away while the worker is stuck inside rerun, a watchdog thread
exits the process after ORPHAN_GRACE_S. The worker drops to SCHED_OTHER and
nice +WORKER_NICE at start: telemetry yields the CPU to control.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections import deque

import numpy as np
import rerun as rr

from dnacd.telemetry import entities as E
from dnacd.telemetry.blueprint import make_blueprint
from dnacd.telemetry.config import TelemetryConfig
from dnacd.telemetry.sink import TelemetryError, open_sink
from dnacd.telemetry.telemetry import (COLOR_ACTUAL, COLOR_ADDED, COLOR_ERROR, COLOR_TARGET, COLOR_TOTAL, PATH_MAX_POINTS,
                        PATH_MIN_DT_S, PATH_SEND_PERIOD_S)
from dnacd.telemetry.wire import Reader, frame

log = logging.getLogger("dnacd.telemetry.worker")

_RAD2DEG = 180.0 / np.pi
REPORT_PERIOD_S = 0.2
ORPHAN_GRACE_S = 5.0
WORKER_NICE = 10  # added to the inherited nice value (the trainer worker uses 5)


class Sender:
    """Owns the RecordingStream; turns parent batches into rerun calls. Counters in :meth:`counters`."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.sent_rows = 0
        self.failed_rows = 0
        self.errors = 0
        self.last_error: str | None = None
        self.batches = 0
        self.max_batch_s = 0.0
        self._path: deque = deque(maxlen=PATH_MAX_POINTS)
        self._target_path: deque = deque(maxlen=PATH_MAX_POINTS)
        self._path_last_t = -1e18
        self._target_last_t = -1e18
        self._path_dirty = False
        self._path_sent_wall = 0.0
        self._last_pose_t: tuple | None = None
        self._link_names: set[str] = set()

    def counters(self) -> dict:
        return {"sent_rows": self.sent_rows, "failed_rows": self.failed_rows, "errors": self.errors,
                "last_error": self.last_error, "batches": self.batches,
                "max_batch_ms": round(self.max_batch_s * 1e3, 3)}

    def _note_error(self, e: BaseException, rows: int = 0) -> None:
        self.errors += 1
        self.failed_rows += rows
        self.last_error = f"{type(e).__name__}: {e}"

    def send_static(self) -> None:
        rec = self.rec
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

    def send_batch(self, b: dict) -> None:
        """One flush of the parent.

        Keys (each optional): steps (N, 14) float64 [t_us, wall_s, x0, x1, xd0,
        xd1, ua0, ua1, ut0, ut1, f0, f1, w_norm, authority]; events [(t_us,
        wall_s, LEVEL, text)]; train (N, 4) [t_us, wall_s, cycle, loss]; rates
        [(t_us, wall_s, {name: rate_hz float})]; poses (N, 12) finite [t_us,
        wall_s, pos(3), vel(3), quat xyzw(4) or NaN]; targets [(t_s, n, e, d)].
        """
        t0 = time.monotonic()
        for key, fn in (("steps", self._send_steps), ("events", self._send_events), ("train", self._send_training),
                        ("rates", self._send_rates), ("poses", self._send_poses)):
            v = b.get(key)
            if v is None or len(v) == 0:
                continue
            try:
                fn(v)
                self.sent_rows += len(v)
            except Exception as e:  # a bad batch must not end the worker
                self._note_error(e, len(v))
        try:
            self._add_targets(b.get("targets") or ())
            self._send_path()
        except Exception as e:
            self._note_error(e)
        self.batches += 1
        self.max_batch_s = max(self.max_batch_s, time.monotonic() - t0)

    @staticmethod
    def _indexes(a: np.ndarray) -> list:
        return [rr.TimeColumn(E.TIMELINE_FCU, duration=a[:, 0] * 1e-6),
                rr.TimeColumn(E.TIMELINE_WALL, timestamp=a[:, 1])]

    def _send_steps(self, a: np.ndarray) -> None:
        idx = self._indexes(a)
        send = self.rec.send_columns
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

    def _send_events(self, good: list) -> None:
        a = np.array([(g[0], g[1]) for g in good], dtype=np.float64)
        self.rec.send_columns(E.WATCHDOG_LOG, self._indexes(a),
                              rr.TextLog.columns(text=[g[3] for g in good], level=[g[2] for g in good]))

    def _send_training(self, a: np.ndarray) -> None:
        idx = self._indexes(a) + [rr.TimeColumn(E.TIMELINE_CYCLE, sequence=a[:, 2].astype(np.int64))]
        self.rec.send_columns(E.LOSS, idx, rr.Scalars.columns(scalars=a[:, 3]))

    def _send_rates(self, rows: list) -> None:
        per_msg: dict[str, list] = {}
        for t, wall, rates in rows:
            for name, v in rates.items():
                per_msg.setdefault(name, []).append((t, wall, v))
        for name, vals in per_msg.items():
            a = np.array(vals, dtype=np.float64)
            safe = "".join(c if (c.isalnum() or c == "_") else "_" for c in name) or "_"
            if safe not in self._link_names:
                self._link_names.add(safe)
                self.rec.log(E.LINK_RATE.format(msg=safe), rr.SeriesLines(names=f"{safe} [Hz]"), static=True)
            self.rec.send_columns(E.LINK_RATE.format(msg=safe), self._indexes(a),
                                  rr.Scalars.columns(scalars=a[:, 2]))

    def _add_targets(self, targets) -> None:
        for t_s, n, e, d in targets:
            if t_s - self._target_last_t >= PATH_MIN_DT_S or t_s < self._target_last_t:
                self._target_path.append((n, e, d))
                self._target_last_t = t_s
                self._path_dirty = True

    def _send_poses(self, a: np.ndarray) -> None:
        # Missing or degenerate quaternions become identity (drawn level).
        q = np.nan_to_num(a[:, 8:12], nan=0.0, posinf=0.0, neginf=0.0)
        qn = np.linalg.norm(q, axis=1, keepdims=True)
        q = np.where(qn > 1e-9, q / np.maximum(qn, 1e-12), np.array([0.0, 0.0, 0.0, 1.0]))
        idx = self._indexes(a)
        self.rec.send_columns(E.VEHICLE, idx, rr.Transform3D.columns(translation=a[:, 2:5], quaternion=q))
        self.rec.send_columns(E.VELOCITY, idx, rr.Arrows3D.columns(origins=a[:, 2:5], vectors=a[:, 5:8]))
        for row in a:
            t_s = row[0] * 1e-6
            if t_s - self._path_last_t >= PATH_MIN_DT_S or t_s < self._path_last_t:
                self._path.append((row[2], row[3], row[4]))
                self._path_last_t = t_s
                self._path_dirty = True
        self._last_pose_t = (a[-1, 0], a[-1, 1])

    def _send_path(self, force: bool = False) -> None:
        if not self._path_dirty:
            return
        now = time.monotonic()
        if not force and now - self._path_sent_wall < PATH_SEND_PERIOD_S:
            return
        self._path_sent_wall = now
        self._path_dirty = False
        t_us, wall = self._last_pose_t or (0.0, time.time())
        self.rec.set_time(E.TIMELINE_FCU, duration=t_us * 1e-6)
        self.rec.set_time(E.TIMELINE_WALL, timestamp=wall)
        if len(self._path) >= 2:
            self.rec.log(E.PATH, rr.LineStrips3D([np.array(self._path)], colors=(60, 160, 255), radii=0.02))
        if len(self._target_path) >= 2:
            self.rec.log(E.TARGET_PATH, rr.LineStrips3D([np.array(self._target_path)], colors=(255, 160, 20),
                                                         radii=0.015))

    def finish(self) -> None:
        """Last path, flush, disconnect (finalizes an .rrd, closes gRPC connections)."""
        try:
            self._send_path(force=True)
            self.rec.flush(timeout_sec=1.0)
        except Exception as e:
            self._note_error(e)
        try:
            self.rec.disconnect()
        except Exception as e:
            self._note_error(e)


def _recv_into(sock: socket.socket, reader: Reader) -> bool:
    """Read what is there (waits at most the socket timeout); False on end of file."""
    try:
        data = sock.recv(1 << 20)
    except TimeoutError:
        return True
    if not data:
        return False
    reader.feed(data)
    return True


def _orphan_watchdog(ppid: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != ppid:
            time.sleep(ORPHAN_GRACE_S)  # the main loop normally exits on EOF well before this
            os._exit(3)


class _Term(BaseException):  # not an Exception: send_batch's error handling must not swallow it
    pass


def _on_term(signum, frame_):
    raise _Term()


def _step_aside() -> None:
    """Leave any realtime class inherited from a SCHED_FIFO daemon and nice down.

    Telemetry must never compete with the control loop for a core: as
    SCHED_FIFO (children inherit it) the worker would share the loop's
    priority, and as a normal process on a 2-core machine its CPU shows up
    as the loop's scheduling latency.
    """
    try:
        if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(WORKER_NICE)
    except OSError as e:
        log.warning("could not lower the worker's priority: %s", e)


def serve(sock: socket.socket) -> int:
    """The worker's main loop over ``sock``; returns the exit code. See the module docstring."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _step_aside()
    threading.Thread(target=_orphan_watchdog, args=(os.getppid(),), daemon=True).start()
    reader = Reader()
    msgs: list = []
    while not msgs:
        if not _recv_into(sock, reader):
            return 1
        msgs = reader.messages()
    init = msgs.pop(0)
    if not (isinstance(init, tuple) and init and init[0] == "init"):
        sock.sendall(frame(("error", f"telemetry worker: first message must be init, got {init!r:.80}")))
        return 2
    _, cfg_dict, application_id, recording_id = init
    try:
        kw = {"recording_id": recording_id} if recording_id else {}
        rec = rr.RecordingStream(application_id, **kw)
        handle = open_sink(TelemetryConfig(**cfg_dict), rec)
    except TelemetryError as e:
        sock.sendall(frame(("error", str(e))))
        return 2
    except Exception as e:  # rerun raising something unexpected: still a clear message
        sock.sendall(frame(("error", f"telemetry worker: opening the sink failed: {type(e).__name__}: {e}")))
        return 2
    sender = Sender(rec)
    try:
        sender.send_static()
    except Exception as e:
        sender._note_error(e)
    sock.sendall(frame(("ready", handle.description, dict(handle.urls))))
    sock.settimeout(REPORT_PERIOD_S)  # wake up to report even when no batch comes
    signal.signal(signal.SIGTERM, _on_term)
    last_report = time.monotonic()
    try:
        while True:
            for m in msgs:
                if m[0] == "batch":
                    sender.send_batch(m[1])
                elif m[0] == "close":
                    raise _Term()
            msgs = []
            now = time.monotonic()
            if now - last_report >= REPORT_PERIOD_S:
                last_report = now
                sock.settimeout(None)  # sendall must not half-send a frame on a timeout
                sock.sendall(frame(("report", sender.counters())))
                sock.settimeout(REPORT_PERIOD_S)
            if not _recv_into(sock, reader):
                break  # parent gone: finish the file and exit
            msgs = reader.messages()
    except _Term:
        pass
    except OSError:
        pass
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    sock.settimeout(None)
    sender.finish()
    handle.close()
    try:
        sock.sendall(frame(("closed", sender.counters())))
    except OSError:
        pass
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="dnacd telemetry worker (started by the daemon; not for people)")
    p.add_argument("--fd", type=int, required=True, help="socket file descriptor shared with the parent")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="dnacd-telemetry-worker: %(message)s")
    sock = socket.socket(fileno=args.fd)
    sock.setblocking(True)
    try:
        return serve(sock)
    finally:
        sock.close()


if __name__ == "__main__":
    sys.exit(main())
