"""The trainer worker process: receive jobs on a pipe, train, send results.

Contract of :func:`worker_main` (the target of a spawned process): it
sends "ready" once its core is built, then answers each TrainJob with one
TrainResult (a failed cycle as a result with ``error``), and returns when
the pipe closes or a None job arrives. It ignores SIGINT and drops any
realtime scheduling it inherited. A job's ``debug`` field is the test-fault
hook: "crash" exits at once (code 3), "hang" sleeps forever.
"""

from __future__ import annotations

import os
import signal
import time

from dnacd.training.backends import make_core, train_or_report
from dnacd.training.jobs import TrainConfig, TrainJob

WORKER_NICE = 5  # added to the inherited nice value (the telemetry worker adds 10)
CRASH_EXIT_CODE = 3


def worker_main(conn, cfg: TrainConfig, init_weights: list) -> None:
    """Worker process: receive jobs, send results, until the pipe closes."""
    # Ctrl-C in a terminal reaches the whole process group: the daemon shuts
    # down and closes the pipe, which ends this worker; no traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _demote()
    core = make_core(cfg, init_weights)
    conn.send("ready")
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        _fault_hook(job)
        conn.send(train_or_report(core, job))


def _demote() -> None:
    """A realtime daemon's children inherit SCHED_FIFO; training must never
    compete with the control loop, so drop to normal scheduling, then nice."""
    try:
        if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(WORKER_NICE)
    except OSError:
        pass


def _fault_hook(job: TrainJob) -> None:
    """Test faults: the worker dies, or stops answering."""
    if job.debug == "crash":
        os._exit(CRASH_EXIT_CODE)
    if job.debug == "hang":
        while True:
            time.sleep(3600)
