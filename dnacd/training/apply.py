"""When new inner weights take effect: the apply rule, on FCU time.

A buffer that filled at FCU time t_fill [us] gives weights that take effect
at the first step with t >= t_fill + apply_delay_us *and* the training
finished. With ``wait=True`` (lockstep/evaluation) the step at the deadline
waits for the trainer (up to ``timeout_s`` [s]), so the step at which weights
change never depends on wall-clock speed: runs are bit-identical.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dnacd.training.jobs import TrainResult


@dataclass
class ApplyRule:
    """The rule above for one cycle at a time (the same in real time and lockstep).

    ``start(t_fill_us)`` arms it; ``check(t_us, runner)`` returns the result to
    apply at this step, or None; ``ready`` holds a result collected early
    (applied at the next due step); ``drop()`` forgets the cycle (lost with a
    dead worker). ``armed``: a cycle is in flight.
    """

    apply_delay_us: int = 20_000
    wait: bool = False
    timeout_s: float = 5.0
    t_fill_us: int | None = None
    ready: TrainResult | None = field(default=None)
    gave_up: bool = False

    @property
    def armed(self) -> bool:
        return self.t_fill_us is not None

    def start(self, t_fill_us: int) -> None:
        self.t_fill_us = t_fill_us
        self.ready = None
        self.gave_up = False

    def drop(self) -> None:
        self.t_fill_us = None
        self.ready = None

    def check(self, t_us: int, runner) -> TrainResult | None:
        """Returns the result to apply at this step, or None."""
        if self.t_fill_us is None:
            return None
        if t_us < self.t_fill_us:
            self.t_fill_us = t_us  # FCU clock reset (reboot): the delay restarts
        if t_us - self.t_fill_us < self.apply_delay_us:
            return None  # not due: don't even look (a poll is a syscall)
        if self.ready is None:
            self.ready = runner.poll()
        if self.ready is None and self.wait and not self.gave_up:
            self.ready = runner.wait(self.timeout_s)
            if self.ready is None:
                self.gave_up = True  # a hung trainer: health() shows it; don't wait again
        if self.ready is None:
            return None
        res, self.ready, self.t_fill_us = self.ready, None, None
        return res
