"""The one typed health record a controller reports (no numpy: the watchdog and
the configuration import it without the controllers)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Health:
    """The trainer's state, as the watchdog and the status read it.

    trainer_alive: False while the worker is dead or restarting (the watchdog cuts).
    cycles: training cycles whose weights were applied.
    restarts: worker restarts so far.
    busy_s: wall time the current cycle has been running [s] (0.0 when idle;
    None when unknown, e.g. health() itself failed).
    in_flight: a full buffer was handed over and its weights are not applied yet.
    pid: the worker process id (None without a worker process).
    last_loss: mean smooth-L1 loss of the last applied cycle (None before one).
    error: why the record is degraded (None when it is not).
    """

    trainer_alive: bool = True
    cycles: int = 0
    restarts: int = 0
    busy_s: float | None = 0.0
    in_flight: bool = False
    pid: int | None = None
    last_loss: float | None = None
    error: str | None = None


IDLE = Health()  # what a controller without a trainer reports
