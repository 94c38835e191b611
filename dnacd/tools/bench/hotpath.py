"""Where a control tick's CPU goes: the daemon's receive path, offline.

``dnacd bench hotpath [--ticks N] [--controller dnac]``

No sockets and no timing of the network: the bench vehicle's frames for N
ticks (ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET, ATTITUDE, as on the wire)
are fed straight into the daemon's receive path, a real
:class:`dnacd.service.pipeline.Pipeline` (real codec, translator, core,
controller; a send() that drops the bytes), and into the echo reference's parse-and-answer path. Prints

- CPU per tick [us] (thread CPU time of the loop, so preemption by other
  processes is not counted) of: the echo path, the daemon with ``none``, the
  daemon with the chosen controller;
- a cProfile of the daemon ticks grouped by module (shares of profiled
  time: the profiler inflates small calls, so read them as proportions).

Figures drift on a shared machine; compare the rows of one run.
"""

from __future__ import annotations

import cProfile
import pstats
import time

from pymavlink.dialects.v20 import common as mav

GROUPS = (("pymavlink", "pymavlink MAVLink parse/encode"), ("dnacd/control", "controller"),
          ("dnacd/core/watchdog", "watchdog"), ("dnacd/core/state", "state (FCU clock, Euler rates)"),
          ("dnacd/link", "link glue (codec, translator, stats)"), ("dnacd/core/core", "core (the step)"),
          ("dnacd/service", "shell (pipeline)"))


def vehicle_frames(ticks: int) -> tuple[list[bytes], bytes]:
    """The frames of `ticks` bench-vehicle ticks (3 per tick) and one HEARTBEAT."""
    from dnacd.tools.bench.vehicle import Vehicle

    v = Vehicle(1000.0, 1, 0.1)
    out: list[bytes] = []
    v.send = out.append  # keep the datagrams instead of sending them
    for _ in range(ticks):
        v.tick()
    v.sock.close()
    hb = v.frame(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                                mav.MAV_MODE_FLAG_SAFETY_ARMED, 0, mav.MAV_STATE_ACTIVE, 3))
    return out, hb


def make_pipeline(controller: str):
    """The daemon's receive path (dnacd.service.pipeline.Pipeline) with the
    default config at 1 kHz, sending into nothing."""
    from dnacd.config import load_config
    from dnacd.core.core import DaemonCore
    from dnacd.link.stats import LinkStats
    from dnacd.service.daemon import build_controller, build_messages
    from dnacd.service.pipeline import Pipeline

    cfg = load_config(None, {"controller": {"name": controller},
                             "streams": {"attitude_hz": 1000.0, "attitude_target_hz": 1000.0,
                                         "actuator_control_target_hz": 1000.0},
                             "watchdog": {"hold_s": 0.0, "ramp_s": 0.0}})
    core = DaemonCore(cfg, build_controller(cfg))
    messages = build_messages(cfg, LinkStats(), datagram=True, periods_ms=core.period_ms)
    return Pipeline(messages, core, _discard)


def _discard(data: bytes) -> None:
    pass


def _feed(p, frames: list[bytes], hb: bytes, lo: int, hi: int) -> None:
    on = p.on_data
    for j in range(lo, hi):
        if j % 250 == 0:  # what the control task does between ticks, now and then
            on(hb, time.perf_counter_ns())
            p.tick(time.monotonic())
        for b in frames[3 * j:3 * j + 3]:
            on(b, time.perf_counter_ns())


def daemon_cpu_per_tick_us(controller: str, frames, hb, ticks: int, profile: bool = False):
    d = make_pipeline(controller)
    try:
        warm = min(1000, ticks // 4)
        _feed(d, frames, hb, 0, warm)
        wd = d.core.wd
        if wd.state != "engaged":
            raise RuntimeError(f"watchdog {wd.state} after warm-up (active: {sorted(wd.active)})")
        c0 = time.thread_time_ns()
        _feed(d, frames, hb, warm, ticks)
        per_tick = (time.thread_time_ns() - c0) / (ticks - warm) / 1000.0
        prof = None
        if profile:
            prof = cProfile.Profile()
            d2 = make_pipeline(controller)
            try:
                _feed(d2, frames, hb, 0, warm)
                prof.enable()
                _feed(d2, frames, hb, warm, ticks)
                prof.disable()
            finally:
                d2.core.controller.close()
        return per_tick, d.core.offsets_sent, prof
    finally:
        d.core.controller.close()


def echo_cpu_per_tick_us(frames, ticks: int) -> float:
    """The echo reference's work per tick: parse 3 frames, answer the ATTITUDE."""
    from dnacd.tools.bench.echo_ref import Echo

    e = Echo()
    e.tr = type("T", (), {"sendto": lambda self, b: None})()
    c0 = time.thread_time_ns()
    for b in frames[:3 * ticks]:
        e.datagram_received(b, None)
    return (time.thread_time_ns() - c0) / ticks / 1000.0


def grouped(prof: cProfile.Profile) -> list[tuple[str, float]]:
    st = pstats.Stats(prof)
    total = 0.0
    acc = {label: 0.0 for _, label in GROUPS}
    acc["other (Python builtins, numpy, math)"] = 0.0
    for (filename, _line, _fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        total += tt
        for key, label in GROUPS:
            if key in filename.replace("\\", "/"):
                acc[label] += tt
                break
        else:
            acc["other (Python builtins, numpy, math)"] += tt
    return [(k, 100.0 * v / total) for k, v in sorted(acc.items(), key=lambda kv: -kv[1]) if total > 0]


def main(args) -> int:
    ticks = args.ticks
    if ticks < 1000:
        raise ValueError(f"--ticks {ticks}: must be >= 1000")
    frames, hb = vehicle_frames(ticks)
    echo = echo_cpu_per_tick_us(frames, ticks)
    none_us, _, _ = daemon_cpu_per_tick_us("none", frames, hb, ticks)
    ctrl_us, offsets, prof = daemon_cpu_per_tick_us(args.controller, frames, hb, ticks, profile=True)
    echo2 = echo_cpu_per_tick_us(frames, ticks)  # again: drift check
    print(f"dnacd bench hotpath: CPU per tick (3 frames in, 1 offset out), {ticks} ticks, thread CPU time")
    print(f"  echo reference path          {echo:7.1f} us   (again at the end: {echo2:.1f} us)")
    print(f"  daemon, controller none      {none_us:7.1f} us   x{none_us / echo:.2f} echo")
    print(f"  daemon, controller {args.controller:<10}{ctrl_us:7.1f} us   x{ctrl_us / echo:.2f} echo "
          f"({offsets} offsets sent)")
    print(f"daemon ticks with {args.controller} under cProfile, share of time by module:")
    for label, pct in grouped(prof):
        print(f"  {pct:5.1f}%  {label}")
    return 0
