"""The slow timescale of one controller: the learner it is given (see
:mod:`dnacd.control.learner` for the contract it implements).

:class:`InnerLayerTraining` = one :class:`~.supervisor.Supervisor` (the
runner and its restarts) + one :class:`~.apply.ApplyRule`. ``submit`` hands a
full buffer over unless a cycle is in flight or the trainer is down;
``poll(t_us)`` returns finite new inner weights at the step they are due;
``health()`` collects a finished result even when no control step runs (a
cut), so a long cut is never mistaken for a hung trainer, kills a worker hung
for longer than ``kill_after_s`` and restarts a dead one in the background
(the in-flight cycle is dropped; ``trainer_alive`` is False until the new
worker is ready; the watchdog has cut long before, at its own hang timeout).
"""

from __future__ import annotations

import math

import numpy as np

from dnacd.control.base import Health
from dnacd.control.learner import Replay
from dnacd.training.apply import ApplyRule
from dnacd.training.jobs import TrainConfig, TrainJob
from dnacd.training.supervisor import Supervisor

FAULTS = ("crash", "hang")  # the worker's test-fault hooks (see worker.py)


class InnerLayerTraining:
    """A :class:`dnacd.control.learner.Learner` (module docstring)."""

    def __init__(self, mode: str, cfg: TrainConfig, weights_fn, apply_delay_us: int, wait: bool,
                 timeout_s: float, max_restarts: int = 3, kill_after_s: float = 30.0):
        self.supervisor = Supervisor(mode, cfg, weights_fn, max_restarts=max_restarts, kill_after_s=kill_after_s)
        self.rule = ApplyRule(int(apply_delay_us), wait=wait, timeout_s=timeout_s)
        self.cycles = 0
        self.last_loss = float("nan")
        self.last_train_s = float("nan")  # [s]
        self.dropped = 0  # buffers not trained (trainer down or restarting)
        self._fault_next = ""

    @property
    def in_flight(self) -> bool:
        # ApplyRule.armed read directly (asked twice per control step: one property call less each)
        return self.rule.t_fill_us is not None

    def submit(self, t_us: int, replay: Replay) -> None:
        if self.in_flight:
            return
        if not self.supervisor.accepting():
            self.dropped += 1
            return
        job = TrainJob.of(self.cycles, replay, debug=self._fault_next)
        self._fault_next = ""
        self.supervisor.runner.submit(job)
        self.rule.start(t_us)

    def poll(self, t_us: int) -> list | None:
        res = self.rule.check(t_us, self.supervisor.runner)
        if res is None or res.error or not res.weights:
            return None
        cand = [np.asarray(w, dtype=float) for w in res.weights]
        if not all(np.isfinite(w).all() for w in cand):
            return None
        self.cycles += 1
        self.last_loss = res.mean_loss
        self.last_train_s = res.train_s
        return cand

    def health(self) -> Health:
        sup = self.supervisor
        tr = sup.runner
        tr_alive = tr.alive()
        if self.in_flight and self.rule.ready is None and tr_alive:
            self.rule.ready = tr.poll()  # collect it now: applied at the next due step
            if self.rule.ready is None and sup.kill_if_hung():
                tr_alive = tr.alive()
        if not tr_alive and tr is not sup.runner:  # replaced by a reseed while we looked
            tr = sup.runner
            tr_alive = tr.alive()
        alive = tr_alive and not sup.restarting
        if sup.restart_if_dead(tr_alive, tr):
            self.rule.drop()  # the cycle in flight died with the worker
        loss = self.last_loss
        return Health(trainer_alive=alive, cycles=self.cycles, restarts=sup.restarts,
                      busy_s=tr.busy_s() if alive else 0.0, in_flight=self.in_flight,
                      pid=sup.runner.pid, last_loss=None if math.isnan(loss) else loss)

    def reseed(self) -> None:
        """Train on from the controller's weights now (see the contract): the
        cycle in flight is dropped, its result never applied."""
        self.rule.drop()
        self.supervisor.reseed()

    def inject_fault(self, action: str) -> None:
        if action not in FAULTS:
            raise ValueError(f"debug_trainer action {action!r}: must be crash or hang")
        self._fault_next = action

    def close(self) -> None:
        self.supervisor.close()
