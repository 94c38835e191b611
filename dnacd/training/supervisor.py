"""Where a training core runs, and keeping its worker alive.

Runners (all share ``submit``/``poll``/``wait``/``alive``/``busy_s``/``close``;
one job in flight at a time; :func:`make_trainer` picks one by name):

- :class:`InlineTrainer`: trains inside ``submit`` (tests, offline evaluation).
- :class:`ProcessTrainer`: a spawned worker process (:mod:`.worker`;
  deployment). torch's Python-side work would hold the GIL for milliseconds,
  so a thread would stall the control loop; a process cannot.
- :class:`ThreadTrainer`: a thread (for machines where processes are not
  wanted; measured to stall the loop more than the process).

:class:`Supervisor` owns one runner: it kills a process worker busy on one
cycle for longer than ``kill_after_s`` (hung) and restarts a dead one in the
background, at most ``max_restarts`` times, from the controller's current
inner weights.
"""

from __future__ import annotations

from dnacd.control.learner import TRAINER_MODES

import multiprocessing as mp
import queue
import select
import threading
import time

from dnacd.training.backends import make_core, train_or_report
from dnacd.training.jobs import TrainConfig, TrainJob, TrainResult
from dnacd.training.worker import worker_main



class _TrainerBase:
    """Shared bookkeeping: one job in flight at a time."""

    pid: int | None = None  # the worker process id (process runner only)

    def __init__(self):
        self.pending: TrainJob | None = None
        self.submitted_at: float | None = None  # [s, monotonic]
        self.cycles_done = 0

    def busy_s(self) -> float:
        """Wall time the job in flight has been running [s] (0.0 when idle)."""
        return 0.0 if self.submitted_at is None else time.monotonic() - self.submitted_at

    def alive(self) -> bool:
        return True

    def _submitted(self, job: TrainJob) -> None:
        self.pending = job
        self.submitted_at = time.monotonic()

    def _done(self, res: TrainResult) -> TrainResult:
        self.pending = None
        self.submitted_at = None
        if not res.error:
            self.cycles_done += 1
        return res

    def close(self) -> None:
        pass


class InlineTrainer(_TrainerBase):
    """Trains synchronously inside submit(); the result is ready at once."""

    def __init__(self, cfg: TrainConfig, init_weights: list):
        super().__init__()
        self.core = make_core(cfg, init_weights)
        self._result: TrainResult | None = None

    def submit(self, job: TrainJob) -> None:
        self._submitted(job)
        self._result = self.core.train(job)

    def poll(self) -> TrainResult | None:
        if self._result is None:
            return None
        res, self._result = self._result, None
        return self._done(res)

    def wait(self, timeout_s: float) -> TrainResult | None:
        return self.poll()


class ThreadTrainer(_TrainerBase):
    """Trains in a background thread."""

    def __init__(self, cfg: TrainConfig, init_weights: list):
        super().__init__()
        self.core = make_core(cfg, init_weights)
        self._jobs: queue.Queue = queue.Queue()
        self._results: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="dnacd-trainer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            self._results.put(train_or_report(self.core, job))

    def submit(self, job: TrainJob) -> None:
        self._submitted(job)
        self._jobs.put(job)

    def poll(self) -> TrainResult | None:
        try:
            return self._done(self._results.get_nowait())
        except queue.Empty:
            return None

    def wait(self, timeout_s: float) -> TrainResult | None:
        try:
            return self._done(self._results.get(timeout=timeout_s))
        except queue.Empty:
            return None

    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._jobs.put(None)


class ProcessTrainer(_TrainerBase):
    """Trains in a spawned worker process; submit/poll never block the caller
    for longer than a pipe write/read of a few kB."""

    def __init__(self, cfg: TrainConfig, init_weights: list, start_timeout_s: float = 60.0):
        super().__init__()
        ctx = mp.get_context("spawn")  # fork after torch/threads is unsafe
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=worker_main, args=(child, cfg, init_weights),
                                 name="dnacd-trainer", daemon=True)
        self._proc.start()
        child.close()
        # Wait for the worker to build its core, so the first cycle is not slow.
        if not self._conn.poll(start_timeout_s) or self._conn.recv() != "ready":
            raise RuntimeError("trainer worker did not start")
        # The non-blocking check of each step while a cycle is due: one poll(2) on a
        # poller made once. Connection.poll(0) builds and tears down a selector per
        # call (measured 7x to 11x the cost, docs/bench.md "Issue 21, third pass").
        self._ready = select.poll()
        self._ready.register(self._conn.fileno(), select.POLLIN)
        # Pickling and writing a job (~1 ms under load) happens in this thread,
        # between control steps, not inside the step that filled the buffer.
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_loop, name="dnacd-trainer-send", daemon=True)
        self._sender.start()

    def _send_loop(self) -> None:
        while True:
            job = self._outbox.get()
            try:
                self._conn.send(job)
            except (OSError, BrokenPipeError, ValueError):
                pass  # the worker is dead (health() reports it) or closing
            if job is None:
                return

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def submit(self, job: TrainJob) -> None:
        self._submitted(job)
        self._outbox.put(job)

    def _recv(self, timeout_s: float) -> TrainResult | None:
        try:
            if self._conn.poll(timeout_s):
                return self._done(self._conn.recv())
        except (EOFError, OSError):
            pass
        return None

    def poll(self) -> TrainResult | None:
        if self.pending is None:
            return None
        try:
            # Readable, or POLLHUP/POLLERR (a dead worker): recv() then raises, as
            # after Connection.poll(0). A closed connection raises OSError here.
            if self._conn.closed or not self._ready.poll(0):
                return None
            return self._done(self._conn.recv())
        except (EOFError, OSError):
            return None

    def wait(self, timeout_s: float) -> TrainResult | None:
        if self.pending is None:
            return None
        return self._recv(timeout_s)

    def alive(self) -> bool:
        return self._proc.is_alive()

    def kill(self) -> None:
        """End a hung worker (the supervisor then restarts it)."""
        self._proc.kill()
        self._proc.join(timeout=2.0)

    def close(self) -> None:
        self._outbox.put(None)
        self._sender.join(timeout=2.0)
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)
        self._conn.close()


def make_trainer(mode: str, cfg: TrainConfig, init_weights: list):
    if mode == "inline":
        return InlineTrainer(cfg, init_weights)
    if mode == "thread":
        return ThreadTrainer(cfg, init_weights)
    if mode == "process":
        return ProcessTrainer(cfg, init_weights)
    raise ValueError(f"trainer={mode!r}: must be one of {', '.join(TRAINER_MODES)}")


class Supervisor:
    """One runner, killed when hung and restarted when dead (process mode, bounded).

    ``runner`` is the current runner (replaced by a restart); ``accepting()``:
    it can take a job now; ``kill_if_hung()``: a process worker busy longer
    than ``kill_after_s`` [s] is killed (``restart_if_dead()`` then restarts
    it); ``restart_if_dead()``: True when it started a restart (the job in
    flight is lost; the new worker starts from ``weights_fn()``).
    """

    def __init__(self, mode: str, cfg: TrainConfig, weights_fn, max_restarts: int = 3,
                 kill_after_s: float = 30.0):
        self.mode = mode
        self.cfg = cfg
        self._weights_fn = weights_fn
        self.runner = make_trainer(mode, cfg, weights_fn())
        self.restarts = 0
        self.max_restarts = int(max_restarts)
        self.kill_after_s = float(kill_after_s)
        self._restarting: threading.Thread | None = None
        # A reseed (learned weights restored) replacing a live runner: not a failure,
        # so health() keeps reporting the old runner alive meanwhile.
        self._reseeding: threading.Thread | None = None
        self._reseed_lock = threading.Lock()
        self._reseed_weights: list | None = None

    @property
    def restarting(self) -> bool:
        return self._restarting is not None

    def accepting(self) -> bool:
        return self._restarting is None and self._reseeding is None and self.runner.alive()

    def kill_if_hung(self) -> bool:
        """True when it killed the worker."""
        tr = self.runner
        if (self.mode == "process" and tr.submitted_at is not None
                and time.monotonic() - tr.submitted_at > self.kill_after_s):
            tr.kill()
            return True
        return False

    def restart_if_dead(self, runner_alive: bool, runner=None) -> bool:
        """runner_alive: the current runner's alive(), as the caller just read it
        (runner: the one it read it from; a runner replaced meanwhile is not restarted)."""
        if runner_alive or self._restarting is not None or self._reseeding is not None \
                or self.restarts >= self.max_restarts:
            return False
        if runner is not None and runner is not self.runner:
            return False
        if self.mode != "process":
            return False
        self.restarts += 1
        weights = self._weights_fn()
        old = self.runner

        def spawn() -> None:
            try:
                self.runner = make_trainer(self.mode, self.cfg, weights)
            except Exception:  # stays dead; health() keeps reporting it
                pass
            finally:
                self._restarting = None
            try:
                old.close()
            except Exception:
                pass

        # Spawning imports numpy (or torch) in the child (seconds): never on the caller's thread.
        self._restarting = threading.Thread(target=spawn, name="dnacd-trainer-restart", daemon=True)
        self._restarting.start()
        return True

    def reseed(self) -> None:
        """A new runner starting from ``weights_fn()`` (the controller's weights
        were replaced); not a failure, so not counted in restarts. A process
        worker is spawned in the background (accepting() is False until it is
        ready; the old one counts as alive meanwhile); an inline or thread
        runner is replaced at once. Never waits for a spawn: a reseed asked for
        while one is under way is done after it, from the newest weights."""
        weights = self._weights_fn()  # on the caller's thread: the controller is not shared
        if self.mode != "process":
            old = self.runner
            self.runner = make_trainer(self.mode, self.cfg, weights)
            old.close()
            return
        with self._reseed_lock:
            self._reseed_weights = weights
            if self._reseeding is not None:
                return
            prior = self._restarting

            def spawn() -> None:
                if prior is not None:
                    prior.join()
                while True:
                    with self._reseed_lock:
                        w, self._reseed_weights = self._reseed_weights, None
                        if w is None:
                            self._reseeding = None
                            return
                    old = self.runner
                    try:
                        self.runner = make_trainer(self.mode, self.cfg, w)
                    except Exception:  # the old runner stays (it trains from the old weights)
                        continue
                    try:
                        old.close()
                    except Exception:
                        pass

            # Spawning imports numpy (or torch) in the child: never on the caller's thread.
            self._reseeding = threading.Thread(target=spawn, name="dnacd-trainer-reseed", daemon=True)
            self._reseeding.start()

    def close(self) -> None:
        for t in (self._restarting, self._reseeding):
            if t is not None:
                t.join(timeout=30.0)
        self.runner.close()
