"""Which asyncio event loop the daemon runs on.

``DNACD_EVENT_LOOP`` (environment) = ``asyncio`` (default: the standard
library's selector loop), ``uvloop`` (libuv's loop, the ``uvloop`` package;
falls back to asyncio with a warning when it is not installed) or ``auto``
(uvloop when importable, else asyncio). An environment variable, not a
config key, because it is a deployment choice measured by ``dnacd bench
latency --variant NAME:event_loop=uvloop`` (docs/bench.md), not part of the
control configuration.

Note for uvloop: libuv's timers have 1 ms resolution, so a staleness
deadline (core.next_wake) can fire up to 1 ms later than on asyncio's loop.
"""

from __future__ import annotations

import asyncio
import logging
import os

log = logging.getLogger("dnacd.daemon")

ENV = "DNACD_EVENT_LOOP"
CHOICES = ("asyncio", "uvloop", "auto")
DEFAULT = "asyncio"


def loop_factory(choice: str | None = None):
    """(name, factory) for asyncio.Runner: factory is None for asyncio's own loop.
    choice: one of CHOICES, default the environment's (ValueError if unknown)."""
    choice = (os.environ.get(ENV) or DEFAULT) if choice is None else choice
    if choice not in CHOICES:
        raise ValueError(f"{ENV}={choice!r}: expected one of {', '.join(CHOICES)}")
    if choice == "asyncio":
        return "asyncio", None
    try:
        import uvloop
    except ImportError:
        if choice == "uvloop":
            log.warning("%s=uvloop but uvloop is not installed (pip install uvloop): using asyncio", ENV)
        return "asyncio", None
    return "uvloop", uvloop.new_event_loop


def run(main, choice: str | None = None):
    """Run the coroutine function ``main`` to completion on the chosen loop; its result."""
    name, factory = loop_factory(choice)
    log.debug("event loop: %s", name)
    with asyncio.Runner(loop_factory=factory) as runner:
        return runner.run(main())
