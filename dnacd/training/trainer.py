"""Inner-layer batch training (slow timescale), off the fast path.

Contract of one training cycle (:meth:`TorchTrainerCore.train`, and the same
in numpy: :class:`~.train_numpy.NumpyTrainerCore`; :func:`make_core` picks
the backend): given the
fixed outer weights ``W`` (n_features x 2) and a replay buffer of M samples
``(inp_k, offset_k, target_k)``, minimise the smooth-L1 loss between
``pred_k = W^T Phi(inp_k) + offset_k`` and ``target_k`` over the inner layers
of ``Phi`` only (``W`` is held fixed): the buffer is shuffled into M / S_b
batches of S_b samples, and for N_e epochs every batch gets one Adam step,
(M / S_b) x N_e steps in all. DNAC uses ``inp = x``, ``offset = g_hat u_total``,
``target = x_dot`` (the paper's B_k); DMRAC uses ``inp = [x, x_dot]``,
``offset = 0``, ``target =`` the outer layer's estimate at collection time.

The core holds the canonical inner weights and the Adam state across cycles,
so the same sequence of jobs gives bit-identical weights whether the core runs
inline, in a thread or in a worker process (float64, one torch thread).
The numpy backend is the default: ~6x less CPU per cycle, and a worker that
never imports torch (~300 MB less memory); torch is the reference it is tested
against.

Runners (all share ``submit``/``poll``/``wait``/``health``/``close``):

- :class:`InlineTrainer`: trains inside ``submit`` (tests, offline evaluation).
- :class:`ProcessTrainer`: a spawned worker process (deployment). torch's
  Python-side work would hold the GIL for milliseconds, so a thread would stall
  the control loop; a process cannot.
- :class:`ThreadTrainer`: a thread (for machines where processes are not
  wanted; measured to stall the loop more than the process).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TrainConfig:
    """sizes/activations: the feature net; lr: Adam learning rate; beta:
    smooth-L1 beta; batch_size: S_b; epochs: N_e; seed: shuffle seed;
    backend: "numpy" (:mod:`.train_numpy`) or "torch" (:class:`TorchTrainerCore`,
    the reference), the same cycle to within rounding."""

    sizes: tuple = (2, 3, 4, 8)
    activations: tuple = ("tanh", "logsigmoid", "tanh")
    lr: float = 1e-3
    beta: float = 1.0
    batch_size: int = 20
    epochs: int = 5
    seed: int = 0
    backend: str = "numpy"


@dataclass
class TrainJob:
    """One buffer to train on. ``rows`` (M x k, any array-like: the fast path
    hands over its list of tuples as is, converting costs the worker, not the
    control step) and the column slices that make inp, offset and target."""

    cycle: int
    W: object              # (n_features, 2) outer weights, held fixed
    rows: object           # (M, k) samples
    inp_cols: tuple        # (start, stop) of the network input in a row
    offset_cols: tuple     # (start, stop) of the additive offset
    target_cols: tuple     # (start, stop) of the target
    debug: str = ""        # "crash" | "hang" (fault injection for tests), else ""

    def arrays(self):
        a = np.asarray(self.rows, dtype=float)
        return (np.asarray(self.W, dtype=float), a[:, slice(*self.inp_cols)],
                a[:, slice(*self.offset_cols)], a[:, slice(*self.target_cols)])


@dataclass
class TrainResult:
    cycle: int
    weights: list          # [W1, b1, W2, b2, ...] new inner weights
    losses: list           # loss per Adam step
    steps: int
    train_s: float         # wall time of the cycle [s]
    error: str = ""

    @property
    def mean_loss(self) -> float:
        return float(np.mean(self.losses)) if self.losses else float("nan")


def batch_plan(m: int, batch_size: int, epochs: int, seed: int, cycle: int) -> list:
    """The index batches of one cycle, in order: the M samples shuffled once
    into M/S_b batches, the batch order reshuffled every epoch (seeded by
    (seed, cycle): deterministic). len = (M/S_b) * N_e."""
    rng = np.random.default_rng([seed, cycle])
    n_batches = m // batch_size
    perm = rng.permutation(m)[: n_batches * batch_size].reshape(n_batches, batch_size)
    return [perm[bi] for _ in range(epochs) for bi in rng.permutation(n_batches)]


def smooth_l1(pred: np.ndarray, target: np.ndarray, beta: float) -> float:
    """The paper's loss (eqs. totalLoss, lossFunc), mean over all elements."""
    d = np.abs(pred - target)
    return float(np.mean(np.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta)))


TRAIN_BACKENDS = ("numpy", "torch")


def make_core(cfg: TrainConfig, init_weights: list):
    """The training core for cfg.backend (raises ValueError naming a bad one)."""
    if cfg.backend == "numpy":
        from dnacd.training.train_numpy import NumpyTrainerCore
        return NumpyTrainerCore(cfg, init_weights)
    if cfg.backend == "torch":
        return TorchTrainerCore(cfg, init_weights)
    raise ValueError(f"train_backend={cfg.backend!r}: must be one of {', '.join(TRAIN_BACKENDS)}")


class TorchTrainerCore:
    """The torch model of Phi plus its Adam optimizer. Pure computation."""

    def __init__(self, cfg: TrainConfig, init_weights: list):
        import torch

        torch.set_num_threads(1)
        self.torch = torch
        self.cfg = cfg
        acts = {"tanh": torch.nn.Tanh, "logsigmoid": torch.nn.LogSigmoid,
                "sigmoid": torch.nn.Sigmoid, "relu": torch.nn.ReLU, "linear": torch.nn.Identity}
        mods = []
        for n_in, n_out, a in zip(cfg.sizes[:-1], cfg.sizes[1:], cfg.activations):
            mods += [torch.nn.Linear(n_in, n_out, dtype=torch.float64), acts[a]()]
        self.net = torch.nn.Sequential(*mods)
        self.set_weights(init_weights)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)

    def linears(self):
        return [m for m in self.net if isinstance(m, self.torch.nn.Linear)]

    def set_weights(self, flat: list) -> None:
        with self.torch.no_grad():
            for i, lin in enumerate(self.linears()):
                lin.weight.copy_(self.torch.as_tensor(np.asarray(flat[2 * i]), dtype=self.torch.float64))
                lin.bias.copy_(self.torch.as_tensor(np.asarray(flat[2 * i + 1]), dtype=self.torch.float64))

    def get_weights(self) -> list:
        out = []
        for lin in self.linears():
            out += [lin.weight.detach().numpy().copy(), lin.bias.detach().numpy().copy()]
        return out

    def train(self, job: TrainJob) -> TrainResult:
        torch = self.torch
        t0 = time.perf_counter()
        cfg = self.cfg
        W, inp, off, tgt = (torch.as_tensor(a, dtype=torch.float64) for a in job.arrays())  # W: fixed, no grad
        losses = []
        for batch in batch_plan(inp.shape[0], cfg.batch_size, cfg.epochs, cfg.seed, job.cycle):
            idx = torch.as_tensor(batch)
            pred = self.net(inp[idx]) @ W + off[idx]
            loss = torch.nn.functional.smooth_l1_loss(pred, tgt[idx], beta=cfg.beta)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            losses.append(float(loss.detach()))
        return TrainResult(job.cycle, self.get_weights(), losses, len(losses), time.perf_counter() - t0)


class _TrainerBase:
    """Shared bookkeeping: one job in flight at a time."""

    def __init__(self):
        self.pending: TrainJob | None = None
        self.submitted_at: float | None = None
        self.cycles_done = 0

    def health(self) -> dict:
        busy = 0.0 if self.submitted_at is None else time.monotonic() - self.submitted_at
        return {"trainer_alive": self.alive(), "trainer_busy_s": busy, "trainer_cycles": self.cycles_done}

    def alive(self) -> bool:
        return True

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
        self.pending = job
        self.submitted_at = time.monotonic()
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
            try:
                self._results.put(self.core.train(job))
            except Exception as exc:  # reported, never raised into the fast path
                self._results.put(TrainResult(job.cycle, [], [], 0, 0.0, error=repr(exc)))

    def submit(self, job: TrainJob) -> None:
        self.pending = job
        self.submitted_at = time.monotonic()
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


def _worker_main(conn, cfg: TrainConfig, init_weights: list) -> None:
    """Worker process: receive jobs, send results, until the pipe closes."""
    # Ctrl-C in a terminal reaches the whole process group: the daemon shuts
    # down and closes the pipe, which ends this worker; no traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        # A realtime daemon's children inherit SCHED_FIFO; training must never
        # compete with the control loop, so drop to normal scheduling, then nice.
        if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(5)
    except OSError:
        pass
    core = make_core(cfg, init_weights)
    conn.send("ready")
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        if job.debug == "crash":
            os._exit(3)
        if job.debug == "hang":
            while True:
                time.sleep(3600)
        try:
            res = core.train(job)
        except Exception as exc:
            res = TrainResult(job.cycle, [], [], 0, 0.0, error=repr(exc))
        conn.send(res)


class ProcessTrainer(_TrainerBase):
    """Trains in a spawned worker process; submit/poll never block the caller
    for longer than a pipe write/read of a few kB."""

    def __init__(self, cfg: TrainConfig, init_weights: list, start_timeout_s: float = 60.0):
        super().__init__()
        ctx = mp.get_context("spawn")  # fork after torch/threads is unsafe
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_worker_main, args=(child, cfg, init_weights),
                                 name="dnacd-trainer", daemon=True)
        self._proc.start()
        child.close()
        # Wait for the worker to import torch, so the first cycle is not slow.
        if not self._conn.poll(start_timeout_s) or self._conn.recv() != "ready":
            raise RuntimeError("trainer worker did not start")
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
        self.pending = job
        self.submitted_at = time.monotonic()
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
        return self._recv(0.0)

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


TRAINER_MODES = ("inline", "thread", "process")


def make_trainer(mode: str, cfg: TrainConfig, init_weights: list):
    if mode == "inline":
        return InlineTrainer(cfg, init_weights)
    if mode == "thread":
        return ThreadTrainer(cfg, init_weights)
    if mode == "process":
        return ProcessTrainer(cfg, init_weights)
    raise ValueError(f"trainer={mode!r}: must be one of {', '.join(TRAINER_MODES)}")


@dataclass
class ApplyRule:
    """When new inner weights take effect (same rule in real time and lockstep).

    A buffer that filled at FCU time t_fill [us] gives weights that take effect
    at the first step with t >= t_fill + apply_delay_us *and* the training
    finished. With ``wait=True`` (lockstep/evaluation) the step at the deadline
    waits for the trainer (up to ``timeout_s``), so the step at which weights
    change never depends on wall-clock speed: runs are bit-identical.
    """

    apply_delay_us: int = 20_000
    wait: bool = False
    timeout_s: float = 5.0
    t_fill_us: int | None = None
    ready: TrainResult | None = field(default=None)
    gave_up: bool = False

    def start(self, t_fill_us: int) -> None:
        self.t_fill_us = t_fill_us
        self.ready = None
        self.gave_up = False

    def check(self, t_us: int, trainer) -> TrainResult | None:
        """Returns the result to apply at this step, or None."""
        if self.t_fill_us is None:
            return None
        if t_us < self.t_fill_us:
            self.t_fill_us = t_us  # FCU clock reset (reboot): the delay restarts
        if t_us - self.t_fill_us < self.apply_delay_us:
            return None  # not due: don't even look (a poll is a syscall)
        if self.ready is None:
            self.ready = trainer.poll()
        if self.ready is None and self.wait and not self.gave_up:
            self.ready = trainer.wait(self.timeout_s)
            if self.ready is None:
                self.gave_up = True  # a hung trainer: health() shows it; don't wait again
        if self.ready is None:
            return None
        res, self.ready, self.t_fill_us = self.ready, None, None
        return res


class InnerLayerTraining:
    """The slow timescale of one controller: one trainer, one apply rule.

    Contract: ``offer(t_us, make_job)`` hands a full buffer over (``make_job(cycle)``
    builds the TrainJob) unless a cycle is in flight or the trainer is down;
    ``due(t_us)`` returns new inner weights to swap in at this step, or None
    (the :class:`ApplyRule`); ``health()`` collects a finished result even when
    no control step runs (a cut), so a long cut is never mistaken for a hung
    trainer, and restarts a dead worker process in the background (at most
    ``max_restarts`` times; the in-flight cycle is dropped, the watchdog sees
    ``trainer_alive = False`` until the new worker is ready). A worker busy on
    one cycle for longer than ``kill_after_s`` is hung: it is killed, then
    restarted the same way (the watchdog has cut long before, at its own
    hang timeout).
    """

    def __init__(self, mode: str, cfg: TrainConfig, weights_fn, apply_delay_us: int, wait: bool,
                 timeout_s: float, max_restarts: int = 3, kill_after_s: float = 30.0):
        self.mode = mode
        self.cfg = cfg
        self._weights_fn = weights_fn
        self.trainer = make_trainer(mode, cfg, weights_fn())
        self.rule = ApplyRule(int(apply_delay_us), wait=wait, timeout_s=timeout_s)
        self.cycles = 0
        self.last_loss = float("nan")
        self.last_train_s = float("nan")
        self.restarts = 0
        self.max_restarts = int(max_restarts)
        self.kill_after_s = float(kill_after_s)
        self.dropped = 0  # buffers not trained (trainer down or restarting)
        self._restarting: threading.Thread | None = None
        self._debug_next = ""

    @classmethod
    def for_params(cls, p, net, seed: int, lockstep: bool) -> "InnerLayerTraining":
        """From a controller's params (sizes, activations, lr, beta, batch_size,
        epochs, trainer, train_backend, apply_delay_ms, trainer_timeout_s) and its FeatureNet."""
        cfg = TrainConfig(sizes=tuple(p.sizes), activations=tuple(p.activations), lr=p.lr, beta=p.beta,
                          batch_size=p.batch_size, epochs=p.epochs, seed=seed, backend=p.train_backend)
        return cls(p.trainer, cfg, net.get_weights, int(p.apply_delay_ms * 1000), wait=lockstep,
                   timeout_s=p.trainer_timeout_s)

    @property
    def pending(self) -> bool:
        return self.rule.t_fill_us is not None

    @property
    def pid(self):
        return getattr(self.trainer, "pid", None)

    def offer(self, t_us: int, make_job) -> None:
        if self.pending:
            return
        if self._restarting is not None or not self.trainer.alive():
            self.dropped += 1
            return
        job = make_job(self.cycles)
        job.debug, self._debug_next = self._debug_next, ""
        self.trainer.submit(job)
        self.rule.start(t_us)

    def in_flight(self, t_us: int, net) -> bool:
        """True while a cycle is in flight (the caller collects no sample then);
        swaps the cycle's weights into ``net`` at the step they are due."""
        if not self.pending:
            return False
        weights = self.due(t_us)
        if weights is not None:
            net.set_weights(weights)
        return True

    def due(self, t_us: int) -> list | None:
        res = self.rule.check(t_us, self.trainer)
        if res is None or res.error or not res.weights:
            return None
        cand = [np.asarray(w, dtype=float) for w in res.weights]
        if not all(np.isfinite(w).all() for w in cand):
            return None
        self.cycles += 1
        self.last_loss = res.mean_loss
        self.last_train_s = res.train_s
        return cand

    def health(self) -> dict:
        tr = self.trainer
        if self.pending and self.rule.ready is None and tr.alive():
            self.rule.ready = tr.poll()  # collect it now: applied at the next due step
            if (self.rule.ready is None and self.mode == "process" and tr.submitted_at is not None
                    and time.monotonic() - tr.submitted_at > self.kill_after_s):
                tr.kill()  # hung: restarted below
        alive = tr.alive() and self._restarting is None
        if not tr.alive() and self._restarting is None and self.restarts < self.max_restarts and self.mode == "process":
            self._restart()
        h = tr.health()
        h.update(trainer_alive=alive, trainer_cycles=self.cycles, trainer_restarts=self.restarts)
        if not alive:
            h["trainer_busy_s"] = 0.0
        return h

    def _restart(self) -> None:
        self.restarts += 1
        self.rule.t_fill_us = None  # the cycle in flight died with the worker
        self.rule.ready = None
        weights = self._weights_fn()
        old = self.trainer

        def spawn() -> None:
            try:
                self.trainer = make_trainer(self.mode, self.cfg, weights)
            except Exception:  # stays dead; health() keeps reporting it
                pass
            finally:
                self._restarting = None
            try:
                old.close()
            except Exception:
                pass

        # Spawning imports torch in the child (seconds): never on the caller's thread.
        self._restarting = threading.Thread(target=spawn, name="dnacd-trainer-restart", daemon=True)
        self._restarting.start()

    def debug(self, action: str) -> None:
        if action not in ("crash", "hang"):
            raise ValueError(f"debug_trainer action {action!r}: must be crash or hang")
        self._debug_next = action

    def close(self) -> None:
        t = self._restarting
        if t is not None:
            t.join(timeout=30.0)
        self.trainer.close()
