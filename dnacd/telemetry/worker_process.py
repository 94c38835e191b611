"""The telemetry worker's lifecycle, seen from the daemon: start it, feed it, watch it, close it.

:class:`WorkerProcess` starts ``python -m dnacd.telemetry.worker`` (see
:mod:`.worker` for its side of the protocol) on a socket pair, sends it the
config and waits (at most WORKER_START_TIMEOUT_S) for ``ready`` or
``error``; a failure raises :class:`~.config.TelemetryError`. After that no
call blocks: :meth:`offer` queues a batch in a bounded out-buffer (a batch
that does not fit, because the worker is behind, is dropped whole),
:meth:`pump` writes what the socket takes now, :meth:`poll` reads the
worker's reports and notices its death (socket closed, exited, corrupt
stream, stopped on its own before close), which is reported once, with the
reason and exit code, through ``note_error``; from then on every row counts
as lost. :meth:`finish` (at close) sends ``close`` and waits for the final
report until a deadline; :meth:`stop` waits for the exit, kills the worker
at the deadline and closes the socket.

Row accounting: ``shipped_rows`` went into the out-buffer, ``lost_rows``
left the rings and will never be logged, :meth:`in_flight` were shipped and
not yet confirmed (sent or failed) by a worker report.

Threads: the sender thread makes every call but :meth:`stop`, which the
daemon's thread makes in close() after setting ``closing`` and joining
(or giving up on) the sender thread.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import subprocess
import sys
import time

from dnacd.telemetry.config import TelemetryConfig, TelemetryError
from dnacd.telemetry.wire import Reader, WireError, frame

log = logging.getLogger("dnacd.telemetry")

WORKER_START_TIMEOUT_S = 30.0  # import rerun + open the sink (serve waits for its web child) [s]
MAX_OUTBUF_BYTES = 16 * 1024 * 1024  # bytes queued for a slow worker before flushes are dropped
_PKG_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    try:
        proc.wait(2.0)
    except subprocess.TimeoutExpired:
        log.error("telemetry: worker pid %d did not exit after SIGKILL", proc.pid)


class WorkerProcess:
    """One telemetry worker child; see the module docstring."""

    def __init__(self, cfg: TelemetryConfig, application_id: str, recording_id: str | None, note_error) -> None:
        """note_error(reason: str): how a failure is counted and logged by the owner."""
        self._note_error = note_error
        self.report: dict = {}  # the worker's last report (see worker.Sender.counters)
        self.done = False  # no more reports will come: the final one arrived, or stop() gave up on it
        self.dead: str | None = None  # why the worker is gone, once it is
        self.closing = False  # close() was called: a "closed" from the worker is the expected answer
        self.shipped_rows = 0
        self.lost_rows = 0
        self.dropped_batches = 0
        self._outbuf = bytearray()
        self._reader = Reader()
        self._proc, self._sock, self.description, self.urls = self._start(cfg, application_id, recording_id)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def exit_code(self) -> int | None:
        """The worker's exit code, None while it runs."""
        return self._proc.poll()

    def _start(self, cfg: TelemetryConfig, application_id: str, recording_id: str | None):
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
        cfg_dict = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
        try:
            mine.sendall(frame(("init", cfg_dict, application_id, recording_id)))
            deadline = time.monotonic() + WORKER_START_TIMEOUT_S
            reply = None
            while reply is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TelemetryError(f"telemetry: the worker process did not open the {cfg.mode} sink "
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
            _kill(proc)
            if isinstance(e, TelemetryError):
                raise
            raise TelemetryError(f"telemetry: talking to the worker process failed: {e}") from e
        mine.setblocking(False)
        return proc, mine, reply[1], reply[2]

    def in_flight(self) -> int:
        """Rows shipped and not yet confirmed by a worker report (0 once the worker is gone or done)."""
        if self.dead is not None or self.done:
            return 0
        w = self.report
        return max(self.shipped_rows - w.get("sent_rows", 0) - w.get("failed_rows", 0), 0)

    def failed(self, why: str) -> None:
        """The worker is gone: say so once; rows in flight and from now on count as lost."""
        if self.dead is not None:
            return
        try:
            rc = self._proc.wait(0.5)
        except subprocess.TimeoutExpired:
            rc = None
            _kill(self._proc)
        reason = f"telemetry worker pid {self._proc.pid} {why} (exit code {rc}); telemetry rows are now dropped"
        self.lost_rows += self.in_flight()
        self.dead = reason
        self._outbuf.clear()
        log.error("%s", reason)
        self._note_error(reason)

    def poll(self) -> None:
        """Read the worker's reports without blocking; notice its death."""
        if self.dead is not None or self.done:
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
                    self.report = m[1]
                    if m[0] == "closed":
                        if not self.closing:  # it stopped on its own (SIGTERM): a failure to report
                            self.failed("stopped before close() (terminated?)")
                            return
                        self.done = True
        except Exception as e:  # a corrupt stream (WireError, bad pickle) means a broken worker
            self.failed(f"sent a corrupt message ({e})")
            return
        if self.done:
            return
        if eof is not None:
            self.failed(eof)
        elif self._proc.poll() is not None:
            self.failed("exited")

    def offer(self, batch: dict, n: int) -> None:
        """Queue a batch of n rows for the worker; lost if the worker is gone or too far behind (never waits)."""
        if self.dead is not None or self.done:
            self.lost_rows += n
            return
        data = frame(("batch", batch))
        if len(self._outbuf) + len(data) > MAX_OUTBUF_BYTES:
            self.lost_rows += n  # the worker is behind: drop this flush, never wait
            self.dropped_batches += 1
        else:
            self._outbuf += data
            self.shipped_rows += n

    def pump(self) -> None:
        """Write as much of the out-buffer as the socket takes now (never blocks)."""
        while self._outbuf and self.dead is None:
            try:
                k = self._sock.send(self._outbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self.failed(f"socket error {e}")
                return
            del self._outbuf[:k]

    def finish(self, deadline: float) -> None:
        """At close: send what is left and ``close``, wait for the final report until deadline [s, monotonic]."""
        if self.dead is not None:
            return
        self._outbuf += frame(("close",))
        while time.monotonic() < deadline and self.dead is None and not self.done:
            want_w = [self._sock] if self._outbuf else []
            try:
                r, w, _ = select.select([self._sock], want_w, [], max(min(deadline - time.monotonic(), 0.1), 0))
            except (OSError, ValueError):
                return
            if w:
                self.pump()
            if r:
                self.poll()

    def stop(self, deadline: float, timeout_s: float) -> None:
        """Wait for the worker to exit until deadline [s, monotonic], else kill it; close the socket."""
        if self._proc.poll() is None:
            try:
                self._proc.wait(max(deadline - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                log.warning("telemetry: worker pid %d did not finish within %.1f s; killing it",
                            self._proc.pid, timeout_s)
                _kill(self._proc)
        if not self.done:  # no final report: what it had not confirmed is lost
            self.lost_rows += self.in_flight()
            self.done = True
        try:
            self._sock.close()
        except OSError:
            pass
