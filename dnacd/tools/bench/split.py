"""Where a live companion's CPU per answer goes (``dnacd bench split``).

``dnacd bench latency`` gives CPU per answer of the whole process; the
offline ``bench hotpath`` and ``bench ticks`` count one warm tick. Neither
says where the difference between them goes in a live run. This does, for
the pymavlink echo and the daemon, side by side against the bench vehicle:

- **thread CPU** (``time.thread_time_ns``, exact per thread, not sampled)
  of the main thread per answer, split into the time inside the receive
  callback (the socket reads and all that handles them: the daemon's
  ``UdpTransport._on_readable``, the echo's asyncio datagram transport's
  ``_read_ready``) and the rest (the event loop around it: epoll, timers,
  housekeeping); with ``--segments`` the daemon's callback further
  split into its parts (decode, the core per sample type, send, end_step);
- **instructions** (``--callgrind RATE,RATE``): each companion under
  callgrind at two low tick rates (valgrind runs code ~50x slower; the
  daemon's step budget is lifted for it), instructions of the whole process
  counted over the window; a line through the two rates separates what
  each answer costs from what each second costs (timers, heartbeats).

The companion runs as a child ``python -m dnacd.tools.bench.split --child
daemon|echo ARGS``: the real ``dnacd run`` / echo with the counting
wrappers installed, SIGUSR1 starts the window, SIGUSR2 writes the counts
as one JSON line to ``$DNACD_SPLIT_OUT``. The wrappers cost two thread-
clock reads per call (about 1 us each here), included in what they time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ENV_OUT = "DNACD_SPLIT_OUT"
ENV_SEGMENTS = "DNACD_SPLIT_SEGMENTS"


# -- the child: counting wrappers around the real code --------------------------------------------

class _Counts:
    """Thread CPU [ns] and calls per named part, since the last reset."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self.n: dict[str, int] = {}
        self.t0 = time.thread_time_ns()

    def reset(self) -> None:
        self.ns.clear()
        self.n.clear()
        self.t0 = time.thread_time_ns()

    def wrap(self, owner, attr: str, name: str | None = None, by_type: bool = False) -> None:
        """Count owner.attr's calls (owner a class: every instance); by_type: per
        type name of the first argument after self (the core's samples)."""
        fn = getattr(owner, attr)
        tt = time.thread_time_ns
        ns, n = self.ns, self.n
        label = name or attr

        def counted(*a, **kw):
            t = tt()
            try:
                return fn(*a, **kw)
            finally:
                k = label + ":" + type(a[1]).__name__ if by_type else label
                ns[k] = ns.get(k, 0) + tt() - t
                n[k] = n.get(k, 0) + 1

        setattr(owner, attr, counted)

    def dump(self, path: str) -> None:
        doc = {"thread_ns": time.thread_time_ns() - self.t0, "parts_ns": dict(self.ns), "calls": dict(self.n)}
        with open(path, "w") as fh:
            fh.write(json.dumps(doc) + "\n")


def _child(kind: str, argv: list[str]) -> int:
    c = _Counts()
    out = os.environ[ENV_OUT]
    if kind == "daemon":
        from dnacd.control.base import ControllerBase
        from dnacd.core.core import DaemonCore
        from dnacd.core.state import VehicleState
        from dnacd.core.watchdog import Watchdog
        from dnacd.link import codec, messages, rosflight, transport_udp
        from dnacd.service.pipeline import Pipeline

        c.wrap(transport_udp.UdpTransport, "_on_readable", "callback")
        if os.environ.get(ENV_SEGMENTS) == "1":
            # The callback's parts (together less than it) ...
            c.wrap(messages.CommonMessages, "decode")
            c.wrap(rosflight.RosflightMessages, "decode")
            c.wrap(DaemonCore, "on_sample", "core", by_type=True)
            c.wrap(Pipeline, "send_commands", "send")
            c.wrap(DaemonCore, "end_step")
            # ... and parts of those, "PARENT > part", also counted in their parent.
            c.wrap(codec.Codec, "decode", "decode > codec")
            c.wrap(VehicleState, "on_attitude", "core:Attitude > state")
            c.wrap(ControllerBase, "update_pair", "core:Attitude > controller")
            for rule in ("attitude", "tracking", "output"):
                c.wrap(Watchdog, rule, f"core:Attitude > watchdog.{rule}")
            # (evaluate also runs from the core's timers, outside the callback)
            c.wrap(Watchdog, "evaluate", "watchdog.evaluate, steps and timers")
    else:
        from asyncio import selector_events

        # asyncio's datagram transport reads one datagram per readiness callback and hands it to
        # Echo.datagram_received: wrapping the read keeps its recvfrom inside the callback, as the
        # daemon's own reader (recvfrom until EAGAIN, then on_data) has it.
        c.wrap(selector_events._SelectorDatagramTransport, "_read_ready", "callback")
    signal.signal(signal.SIGUSR1, lambda *_: c.reset())
    signal.signal(signal.SIGUSR2, lambda *_: c.dump(out))
    if kind == "daemon":
        from dnacd.service.cli import main
        return main(argv)
    from dnacd.tools.bench.echo_ref import main
    return main(argv)


# -- the parent: one companion against the bench vehicle -------------------------------------------

def _vehicle(rate_hz: float, k_ms: int, wd: Path):
    from dnacd.tools.bench.latency import _Lines

    veh = subprocess.Popen([sys.executable, "-m", "dnacd.tools.bench.vehicle", "--rate", str(rate_hz),
                            "--fcu-step-ms", str(k_ms), "--out", str(wd / "vehicle.npz")],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=open(wd / "vehicle.stderr", "w"),
                           text=True, bufsize=1)
    lines = _Lines(veh)
    port = lines.wait_for("BENCH VEHICLE READY ", 30.0, veh, "bench vehicle").split()[-1].rsplit(":", 1)[1]
    return veh, lines, f"udpout:127.0.0.1:{port}"


def _companion_argv(target: str, link: str, wd: Path, k_ms: int, controller: str, lift_budget: bool) -> list[str]:
    from dnacd.tools.bench.latency import daemon_config, write_toml

    if target == "echo":
        return ["--link", link]
    sections = daemon_config(link, wd, controller=controller, telemetry="off", fcu_step_ms=k_ms)
    if lift_budget:  # under valgrind a step takes ~50x longer: no overrun or staleness cut for that
        sections["watchdog"].update(step_budget_us=1e6, attitude_timeout_ms=10_000.0)
    return ["run", "--config", str(write_toml(wd / "config.toml", sections))]


def _answered(wd: Path) -> int:
    import numpy as np

    return int((np.load(wd / "vehicle.npz")["latency_ns"] >= 0).sum())


def _tag(target: str, controller: str, framing: str = "native") -> str:
    """The companion's name in the figures (and its run directory's)."""
    return target if target == "echo" else f"dnacd-{controller}" + ("-pyframe" if framing == "pure" else "")


def _framing_env(target: str, framing: str) -> dict:
    """The companion's environment for its framing (dnacd.link.native.framing_env; the echo has none)."""
    from dnacd.link.native import framing_env

    return framing_env(framing) if target != "echo" else {}


def run_split(target: str, rate_hz: float, duration_s: float, workdir: Path, *, controller: str = "dnac",
              segments: bool = False, warmup_s: float = 2.0, framing: str = "native") -> dict:
    """One live run: the companion's thread CPU per answer, inside and around its receive callback.
    framing (dnacd only): "native", the run-time choice, or "pure", the Python loop forced."""
    from dnacd.tools.bench.latency import BenchError, _stop, cpu_snapshot
    from dnacd.tools.bench.vehicle import default_fcu_step_ms

    k = default_fcu_step_ms(rate_hz)
    tag = _tag(target, controller, framing)
    wd = workdir / tag
    wd.mkdir(parents=True, exist_ok=True)
    out = wd / "split.json"
    veh, lines, link = _vehicle(rate_hz, k, wd)
    comp = None
    try:
        env = dict(os.environ, **{ENV_OUT: str(out), ENV_SEGMENTS: "1" if segments else "0"},
                   **_framing_env(target, framing))
        kind = "echo" if target == "echo" else "daemon"
        comp = subprocess.Popen([sys.executable, "-m", "dnacd.tools.bench.split", "--child", kind]
                                + _companion_argv(target, link, wd, k, controller, False),
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=open(wd / "companion.stderr", "w"), env=env)
        lines.wait_for("BENCH VEHICLE ANSWERING", 120.0, veh, "bench vehicle")
        time.sleep(warmup_s)
        comp.send_signal(signal.SIGUSR1)
        c0 = cpu_snapshot(comp.pid)
        w0 = time.monotonic()
        veh.stdin.write(f"measure {duration_s}\n")
        veh.stdin.flush()
        time.sleep(duration_s)
        comp.send_signal(signal.SIGUSR2)
        c1 = cpu_snapshot(comp.pid)
        w1 = time.monotonic()
        lines.wait_for("BENCH VEHICLE DONE", duration_s + 30.0, veh, "bench vehicle")
        for _ in range(50):
            if out.exists() and out.read_text().endswith("\n"):
                break
            time.sleep(0.1)
        else:
            raise BenchError(f"{tag}: the companion wrote no counts ({out})")
    finally:
        _stop(comp)
        _stop(veh)
    doc = json.loads(out.read_text())
    n = _answered(wd)
    if n == 0:
        raise BenchError(f"{tag}: no sample answered in the window")
    per = 1e-3 / n  # ns per window -> us per answer
    cb = doc["parts_ns"].get("callback", 0)
    res = {"companion": tag, "rate_hz": rate_hz, "answered": n,
           "process_cpu_us_per_answer": round(1e6 * sum(c1[p] - c0.get(p, 0.0) for p in c1)
                                              * (duration_s / (w1 - w0)) / n, 1),
           "thread_cpu_us_per_answer": round(doc["thread_ns"] * per, 1),
           "callback_us_per_answer": round(cb * per, 1),
           "outside_us_per_answer": round((doc["thread_ns"] - cb) * per, 1),
           "callbacks_per_answer": round(doc["calls"].get("callback", 0) / n, 2)}
    if segments:
        res["segments_us_per_answer"] = {k: round(v * per, 1) for k, v in sorted(doc["parts_ns"].items())
                                         if k != "callback"}
    return res


def run_callgrind(target: str, rate_hz: float, duration_s: float, workdir: Path, *, controller: str = "dnac",
                  framing: str = "native") -> dict:
    """Instructions of the whole companion process over a window of duration_s at rate_hz, under callgrind
    (framing as run_split's)."""
    from dnacd.tools.bench.latency import BenchError, _stop
    from dnacd.tools.bench.vehicle import default_fcu_step_ms

    k = default_fcu_step_ms(rate_hz)
    tag = _tag(target, controller, framing)
    wd = workdir / f"{tag}-cg{rate_hz:g}"
    wd.mkdir(parents=True, exist_ok=True)
    veh, lines, link = _vehicle(rate_hz, k, wd)
    comp = None
    cg = wd / "callgrind.out"
    try:
        mod = ["-m", "dnacd.tools.bench.echo_ref"] if target == "echo" else ["-m", "dnacd"]
        comp = subprocess.Popen(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}", sys.executable] + mod
                                + _companion_argv(target, link, wd, k, controller, True),
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=open(wd / "companion.stderr", "w"),
                                env=dict(os.environ, PYTHONHASHSEED="0", **_framing_env(target, framing)))
        lines.wait_for("BENCH VEHICLE ANSWERING", 600.0, veh, "bench vehicle")
        time.sleep(2.0)
        subprocess.run(["callgrind_control", "-z", str(comp.pid)], capture_output=True, check=True, timeout=60)
        w0 = time.monotonic()
        veh.stdin.write(f"measure {duration_s}\n")
        veh.stdin.flush()
        lines.wait_for("BENCH VEHICLE DONE", duration_s + 60.0, veh, "bench vehicle")
        subprocess.run(["callgrind_control", "-d", str(comp.pid)], capture_output=True, check=True, timeout=60)
        w1 = time.monotonic()
    finally:
        _stop(comp)
        _stop(veh)
    ir = None
    for dump in sorted(wd.glob("callgrind.out.*")):  # the -d dump (the final one at exit is callgrind.out)
        for line in dump.read_text(errors="replace").splitlines():
            if line.startswith(("summary:", "totals:")):
                ir = int(line.split()[1])
    if ir is None:
        raise BenchError(f"{tag} at {rate_hz:g} Hz: no callgrind dump in {wd}")
    return {"companion": tag, "rate_hz": rate_hz, "window_s": round(w1 - w0, 2), "answered": _answered(wd),
            "instructions": ir, "instructions_per_s": round(ir / (w1 - w0))}


def fit_two_rates(a: dict, b: dict) -> dict:
    """Instructions per answer and per second from two callgrind runs at different rates:
    I/s = per_second + per_answer x answers/s (a line through the two points)."""
    xa, xb = a["answered"] / a["window_s"], b["answered"] / b["window_s"]
    ya, yb = a["instructions_per_s"], b["instructions_per_s"]
    if xb == xa:
        raise ValueError("two runs at the same answer rate: nothing to fit")
    per_answer = (yb - ya) / (xb - xa)
    return {"per_answer_k": round(per_answer / 1e3, 1), "per_second_M": round((ya - per_answer * xa) / 1e6, 2)}


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2], sys.argv[3:]))
    print("usage: dnacd bench split ... (this module's --child is the companion's own entry)", file=sys.stderr)
    sys.exit(2)
