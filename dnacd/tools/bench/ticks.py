"""The callgrind driver of docs/bench.md: N ticks of the bench vehicle's
frames through one receive path, after 500 warm-up ticks, nothing else.

    valgrind --tool=callgrind --callgrind-out-file=OUT python3 -m dnacd.tools.bench.ticks N TARGET [--pymavlink]
    valgrind --tool=callgrind --dump-before='os_getppid*' --callgrind-out-file=OUT python3 -m dnacd.tools.bench.ticks N TARGET [--set K=V]

TARGET: a controller name (the daemon's receive path, hotpath.make_pipeline:
real codec, translator, core, watchdog, controller, a send that drops the
bytes), ``echo`` (the echo reference's parse-and-answer) or ``frames`` (only
the frames' generation, to subtract). --pymavlink: the daemon's codec on
pymavlink alone (Codec fast=False), everything else the same. Per tick =
(I(N=1300) - I(N=300)) / 1000 - frames' own per tick; load-independent.

Or, in one run: the measured window (the N ticks after the warm-up) starts and
ends with one os.getppid() call (:func:`_mark`; nothing else on this path
calls it), so ``--dump-before='os_getppid*'`` writes it as its own part,
OUT.2: per tick = I(OUT.2) / N, with no start-up (whose count varied by up
to 0.4 % from run to run, with the address-space layout) and no frames'
generation (done before the warm-up) to subtract.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from dnacd.tools.bench import hotpath

WARMUP = 500


def pipeline(controller: str, sets: list[str] | None = None):
    """hotpath.make_pipeline's receive path with the wall-clock rules off: under
    valgrind a step runs ~50x slower, which the step budget would cut. sets:
    ``section.key=VALUE`` overrides on top (e.g. a controller's parts switched off)."""
    from dnacd.config import load_config, parse_overrides
    from dnacd.core.core import DaemonCore
    from dnacd.link.stats import LinkStats
    from dnacd.service.daemon import build_controller, build_messages
    from dnacd.service.pipeline import Pipeline

    cfg = load_config(None, {"controller": {"name": controller},
                             "streams": {"attitude_hz": 1000.0, "attitude_target_hz": 1000.0,
                                         "actuator_control_target_hz": 1000.0},
                             "watchdog": {"hold_s": 0.0, "ramp_s": 0.0, "step_budget_us": 1e6,
                                          "attitude_timeout_ms": 10000.0, "heartbeat_timeout_s": 60.0},
                             **parse_overrides(sets)})
    core = DaemonCore(cfg, build_controller(cfg))
    messages = build_messages(cfg, LinkStats(), datagram=True, periods_ms=core.period_ms)
    return Pipeline(messages, core, hotpath._discard)


def _mark() -> None:
    """A window edge for callgrind's --dump-before='os_getppid*' (module docstring)."""
    os.getppid()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dnacd.tools.bench.ticks")
    p.add_argument("n", type=int)
    p.add_argument("target")
    p.add_argument("--pymavlink", action="store_true", help="the daemon's codec without the hot path")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", default=[],
                   help="config override (repeatable), e.g. controller.dnac.train_inner=false")
    a = p.parse_args(argv)
    frames, hb = hotpath.vehicle_frames(a.n + WARMUP)
    if a.target == "frames":
        return 0
    if a.target == "echo":
        from dnacd.tools.bench.echo_ref import Echo

        e = Echo()
        e.tr = type("T", (), {"sendto": lambda self, b: None})()
        for b in frames[:3 * WARMUP]:
            e.datagram_received(b, None)
        _mark()
        for b in frames[3 * WARMUP:]:
            e.datagram_received(b, None)
        _mark()
        return 0
    pl = pipeline(a.target, a.set)
    if a.pymavlink:
        codec = pl.messages.codec
        if hasattr(codec, "_parser"):
            codec._parser = codec._encoder = None
    try:
        hotpath._feed(pl, frames, hb, 0, WARMUP)
        if pl.core.wd.state != "engaged":
            print(f"watchdog {pl.core.wd.state} after warm-up", file=sys.stderr)
            return 1
        _mark()
        hotpath._feed(pl, frames, hb, WARMUP, WARMUP + a.n)
        _mark()
        from dnacd.control import kernels
        print(f"{a.target}: {pl.core.offsets_sent} offsets, {time.process_time():.1f} s CPU, "
              f"step kernels {kernels.choice().path}", file=sys.stderr)
    finally:
        pl.core.controller.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
