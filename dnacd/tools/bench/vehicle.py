"""The benchmark's vehicle side: a minimal MAVLink autopilot that times replies.

``python -m dnacd.tools.bench.vehicle --rate HZ [--fcu-step-ms K] --out FILE.npz``

It binds ``udpin:127.0.0.1:0`` and prints ``BENCH VEHICLE READY udpin:127.0.0.1:PORT``
(flushed). Once a companion's first datagram arrives it serves that peer:

- every 1/HZ s (wall, absolute schedule) one tick: ATTITUDE_TARGET, then
  ACTUATOR_CONTROL_TARGET, then ATTITUDE, one UDP datagram each (the tick order
  of sim_link); HEARTBEAT (quadrotor, armed) every wall second;
- COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL is answered with COMMAND_ACK
  ACCEPTED (the rate stays HZ: the benchmark sets it);
- each SET_ACTUATOR_CONTROL_TARGET is matched to its ATTITUDE by time_usec; its
  latency [ns] is perf_counter_ns at the datagram's arrival minus
  perf_counter_ns taken just before the ATTITUDE's sendto.

FCU clock (why synthetic): ATTITUDE.time_boot_ms has 1 ms resolution, so above
1 kHz consecutive samples would share a timestamp and could not be matched.
Sample n (n = 1, 2, ...) therefore carries time_boot_ms = n * K with
K = ``--fcu-step-ms`` (default max(1, round(1000 / HZ)) ms): at 200, 500 and
1000 Hz the FCU clock runs at wall speed, at 2000 Hz it runs twice as fast
(the controller then sees dt = 1 ms per sample). The daemon only needs a
monotonic FCU clock; its stream-rate and dt settings are set to 1000/K Hz.

Commands on stdin (one per line): ``measure S``: the window is the next
round(S * HZ) ticks; after its last tick the vehicle keeps ticking for
``--grace-s`` (late replies still count), writes FILE.npz (arrays t_fcu_us,
send_ns, latency_ns [-1 = unanswered], dup) plus FILE.json (counters), prints
``BENCH VEHICLE DONE`` and exits 0. ``quit``: exit at once. Progress:
``BENCH VEHICLE ANSWERING`` once max(50, HZ/4) consecutive samples were
answered (the companion is warm). SIGTERM exits cleanly.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from dnacd.core.attitude import euler_to_quat
from dnacd.link.codec import FrameSink

_MAX_WARMUP_S = 120.0  # ticks stored before a window is asked for


def default_fcu_step_ms(rate_hz: float) -> int:
    """FCU clock step per sample [ms]: the real period, but at least 1 ms."""
    return max(1, int(round(1000.0 / rate_hz)))


class Vehicle:
    """The tick generator and reply matcher (see the module docstring)."""

    def __init__(self, rate_hz: float, fcu_step_ms: int, grace_s: float) -> None:
        self.rate_hz = rate_hz
        self.period_ns = int(round(1e9 / rate_hz))
        self.k_ms = fcu_step_ms
        self.grace_s = grace_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer = None
        self._sink = FrameSink()
        self.mav = mav.MAVLink(self._sink, srcSystem=1, srcComponent=1)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        cap = int(rate_hz * _MAX_WARMUP_S) + 16
        self.cap = cap
        self.send_ns = np.zeros(cap, dtype=np.int64)
        self.lat_ns = np.full(cap, -1, dtype=np.int64)
        self.dup = np.zeros(cap, dtype=np.int32)
        self.n = 0                 # ticks sent (sample n has index n-1)
        self.win: tuple[int, int] | None = None  # [first, last) sample indices
        self.streak = 0
        self._last_ans = -2
        self.answering_printed = False
        self.acks = 0
        self.foreign_replies = 0
        self.late_ticks = 0         # ticks sent more than half a period after schedule
        self.slips = 0              # schedule resets after falling > 2 periods behind
        self.stop = False

    # -- sending ----------------------------------------------------------------
    def frame(self, msg) -> bytes:
        self.mav.send(msg)
        return self._sink.buf

    def send(self, b: bytes) -> None:
        try:
            self.sock.sendto(b, self.peer)
        except OSError:
            pass  # companion gone (ICMP unreachable): keep the schedule

    def heartbeat(self) -> None:
        self.send(self.frame(mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
            mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
            mav.MAV_STATE_ACTIVE, 3)))

    def tick(self) -> None:
        """One control tick: ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET, ATTITUDE."""
        i = self.n
        if i >= self.cap:
            self.stop = True
            return
        t_ms = (i + 1) * self.k_ms
        t = t_ms * 1e-3
        w = 2 * math.pi * 0.5  # a gentle 0.5 Hz roll/pitch wave [rad/s]
        roll, pitch = 0.1 * math.sin(w * t), 0.05 * math.cos(w * t)
        droll, dpitch = 0.1 * w * math.cos(w * t), -0.05 * w * math.sin(w * t)
        rd, pd = 0.1 * math.sin(w * t + 0.2), 0.05 * math.cos(w * t + 0.2)
        drd, dpd = 0.1 * w * math.cos(w * t + 0.2), -0.05 * w * math.sin(w * t + 0.2)
        att_t = self.frame(mav.MAVLink_attitude_target_message(
            t_ms, 0, euler_to_quat(rd, pd, 0.0), drd, dpd, 0.0, 0.5))
        act = self.frame(mav.MAVLink_actuator_control_target_message(
            t_ms * 1000, 0, [0.02 * math.sin(w * t), -0.01 * math.cos(w * t), 0.0, 0.5, 0, 0, 0, 0]))
        att = self.frame(mav.MAVLink_attitude_message(t_ms, roll, pitch, 0.0, droll, dpitch, 0.0))
        self.send(att_t)
        self.send(act)
        self.send_ns[i] = time.perf_counter_ns()
        self.send(att)
        self.n = i + 1

    # -- receiving --------------------------------------------------------------
    def receive(self) -> None:
        """Drain the socket; time and match every reply."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            t_rx = time.perf_counter_ns()
            if self.peer is None:
                self.peer = addr
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:
                msgs = []
            for m in msgs:
                mid = m.get_msgId()
                if mid == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                    self._reply(m.time_usec, t_rx)
                elif mid == mav.MAVLINK_MSG_ID_COMMAND_LONG and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.acks += 1
                    self.send(self.frame(mav.MAVLink_command_ack_message(
                        m.command, mav.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(), m.get_srcComponent())))

    def _reply(self, time_usec: int, t_rx: int) -> None:
        step_us = self.k_ms * 1000
        if time_usec <= 0 or time_usec % step_us:
            self.foreign_replies += 1
            return
        i = time_usec // step_us - 1
        if i >= self.n:
            self.foreign_replies += 1
            return
        if self.lat_ns[i] >= 0:
            self.dup[i] += 1
            return
        self.lat_ns[i] = t_rx - self.send_ns[i]
        self.streak = self.streak + 1 if i == self._last_ans + 1 else 1
        self._last_ans = i
        if not self.answering_printed and self.streak >= max(50, self.rate_hz / 4):
            self.answering_printed = True
            print("BENCH VEHICLE ANSWERING", flush=True)

    # -- commands ---------------------------------------------------------------
    def command(self, line: str) -> None:
        parts = line.split()
        if not parts:
            return
        if parts[0] == "measure" and len(parts) == 2:
            n = max(1, int(round(float(parts[1]) * self.rate_hz)))
            first = self.n
            if first + n > self.cap:
                n = self.cap - first
            self.win = (first, first + n)
        elif parts[0] == "quit":
            self.stop = True
        else:
            print(f"bench vehicle: unknown command {line.strip()!r}", file=sys.stderr, flush=True)

    # -- main loop ----------------------------------------------------------------
    def run(self, out: str) -> int:
        fd = self.sock.fileno()
        stdin = sys.stdin.fileno()
        watch = [fd, stdin]
        # Wait for the companion (udpin semantics: we answer who talks to us).
        while self.peer is None and not self.stop:
            r, _, _ = select.select(watch, [], [], 0.5)
            if stdin in r:
                self._stdin(watch, stdin)
            if fd in r:
                self.receive()
        next_ns = time.perf_counter_ns()
        next_hb = 0.0
        done_at = None
        while not self.stop:
            now = time.perf_counter_ns()
            if now >= next_ns:
                if now - next_ns > self.period_ns // 2:
                    self.late_ticks += 1
                self.tick()
                next_ns += self.period_ns
                if now - next_ns > 2 * self.period_ns:  # far behind: do not burst to catch up
                    self.slips += 1
                    next_ns = now + self.period_ns
                if self.win is not None and done_at is None and self.n >= self.win[1]:
                    done_at = time.monotonic() + self.grace_s
            mono = time.monotonic()
            if mono >= next_hb:
                next_hb = mono + 1.0
                self.heartbeat()
            if done_at is not None and mono >= done_at:
                self.receive()
                self._write(out)
                print("BENCH VEHICLE DONE", flush=True)
                return 0
            wait_s = max(0.0, (next_ns - time.perf_counter_ns()) / 1e9)
            r, _, _ = select.select(watch, [], [], wait_s)
            if fd in r:
                self.receive()
            if stdin in r:
                self._stdin(watch, stdin)
        return 0

    def _stdin(self, watch: list, stdin: int) -> None:
        line = sys.stdin.readline()
        if not line:  # orchestrator gone
            watch.remove(stdin)
            self.stop = True
            return
        self.command(line)

    def _write(self, out: str) -> None:
        a, b = self.win
        np.savez(out, t_fcu_us=(np.arange(a, b, dtype=np.int64) + 1) * self.k_ms * 1000,
                 send_ns=self.send_ns[a:b], latency_ns=self.lat_ns[a:b], dup=self.dup[a:b])
        sends = self.send_ns[a:b]
        span_s = (sends[-1] - sends[0]) / 1e9 if b - a > 1 else 0.0
        meta = {"rate_hz": self.rate_hz, "fcu_step_ms": self.k_ms, "sent": int(b - a),
                "achieved_rate_hz": (b - a - 1) / span_s if span_s > 0 else 0.0,
                "late_ticks": self.late_ticks, "slips": self.slips, "acks": self.acks,
                "foreign_replies": self.foreign_replies}
        base = out[:-4] if out.endswith(".npz") else out
        with open(base + ".json", "w") as fh:
            json.dump(meta, fh)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dnacd.tools.bench.vehicle", description=__doc__.split("\n\n")[0])
    p.add_argument("--rate", type=float, required=True, help="tick rate [Hz]")
    p.add_argument("--fcu-step-ms", type=int, default=None, help="FCU clock step per sample [ms]")
    p.add_argument("--grace-s", type=float, default=0.3, help="wait for late replies after the window [s]")
    p.add_argument("--out", required=True, help="results file (.npz; counters in the .json beside it)")
    args = p.parse_args(argv)
    if not (1.0 <= args.rate <= 20000.0):
        print(f"bench vehicle: --rate {args.rate}: must be in [1, 20000] Hz", file=sys.stderr)
        return 2
    k = args.fcu_step_ms or default_fcu_step_ms(args.rate)
    v = Vehicle(args.rate, k, args.grace_s)
    signal.signal(signal.SIGTERM, lambda *_: setattr(v, "stop", True))
    host, port = v.sock.getsockname()[:2]
    print(f"BENCH VEHICLE READY udpin:{host}:{port}", flush=True)
    return v.run(args.out if args.out.endswith(".npz") else args.out + ".npz")


if __name__ == "__main__":
    sys.exit(main())
