"""Telemetry overhead on the control path, side by side in one run.

Prints, for telemetry off / save / connect to a viewer that never answers
(a TCP listener that accepts and never replies: "blackhole") / connect to a
closed port ("refused"):

1. the per-call cost of ``tel.step()`` [ns] with the sender thread running,
   called at 250 Hz from a plain loop (p50, p99, max);
2. control loop figures of an asyncio UDP loop shaped like the daemon's: a
   separate *peer process* sends 250 Hz datagrams, the loop runs the
   ``dnac_outer`` controller (numpy, no trainer) plus ``tel.step()`` per
   datagram and replies; the peer measures the round trip [us] (p50, p99,
   max) and the reply rate [Hz]. GIL contention from the sender thread shows
   up here, since the peer times from outside the process.
3. what the sender did: rows sent, rows dropped (ring overwrote them while the
   sink was blocked), flushes.

Usage: python -m dnacd.tools.bench.telemetry_overhead [--seconds 8] [--rate-hz 250]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import sys
import tempfile
import time

import numpy as np


from dnacd.control import make_controller
from dnacd.telemetry import Telemetry

PEER = r"""
import socket, struct, sys, time, json
port, rate, secs = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); s.setblocking(False)
dest = ("127.0.0.1", port)
sent = {}; rtts = []; period = 1.0 / rate; n = int(secs * rate)
t0 = time.perf_counter(); nxt = t0
for k in range(n):
    now = time.perf_counter()
    while now < nxt:
        try:
            d = s.recv(64); seq, = struct.unpack("<I", d[:4]); ts = sent.pop(seq, None)
            if ts is not None: rtts.append(time.perf_counter() - ts)
        except BlockingIOError:
            time.sleep(min(0.0002, max(nxt - now, 0)))
        now = time.perf_counter()
    sent[k] = time.perf_counter(); s.sendto(struct.pack("<I", k) + b"x" * 28, dest); nxt += period
end = time.perf_counter() + 0.3
while time.perf_counter() < end:
    try:
        d = s.recv(64); seq, = struct.unpack("<I", d[:4]); ts = sent.pop(seq, None)
        if ts is not None: rtts.append(time.perf_counter() - ts)
    except BlockingIOError:
        time.sleep(0.0005)
print(json.dumps({"rtts_us": [r * 1e6 for r in rtts], "sent": n, "wall_s": time.perf_counter() - t0}))
"""


class _Loop(asyncio.DatagramProtocol):
    def __init__(self, tel, ctrl):
        self.tel, self.ctrl, self.k, self.cost = tel, ctrl, 0, []
        self.x = np.array([0.01, -0.02])
        self.z = np.zeros(2)

    def connection_made(self, transport):
        self.tr = transport

    def datagram_received(self, data, addr):
        k = self.k
        t_us = k * 4000
        th = k * 0.004
        x = np.array([0.1 * np.sin(th), 0.05 * np.cos(th)])
        xd = np.array([0.1 * np.sin(th - 0.1), 0.0])
        u = self.ctrl.update(t_us, x, self.z, xd, self.z, self.z)
        a = time.perf_counter_ns()
        self.tel.step(t_us, x, xd, u, u, (0.0, 0.0), 0.0, 1.0)
        self.cost.append(time.perf_counter_ns() - a)
        self.tr.sendto(data[:4], addr)
        self.k = k + 1


def _section(mode: str, tmp: str, hole_port: int, dead_port: int) -> dict:
    if mode == "off":
        return {"mode": "off"}
    if mode == "save":
        return {"mode": "save", "path": os.path.join(tmp, "bench.rrd")}
    if mode == "connect-blackhole":
        return {"mode": "connect", "url": f"rerun+http://127.0.0.1:{hole_port}/proxy"}
    if mode == "connect-refused":
        return {"mode": "connect", "url": f"rerun+http://127.0.0.1:{dead_port}/proxy"}
    raise ValueError(mode)


def step_cost(tel, n: int, rate_hz: float) -> np.ndarray:
    x = np.array([0.1, 0.2])
    out = np.empty(n)
    period = 1.0 / rate_hz
    nxt = time.perf_counter()
    for k in range(n):
        a = time.perf_counter_ns()
        tel.step(k * 4000, x, x, x, x, x, 1.0, 1.0)
        out[k] = time.perf_counter_ns() - a
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
    return out


async def loop_run(tel, secs: float, rate_hz: float) -> tuple[dict, np.ndarray]:
    ctrl = make_controller("dnac_outer", {}, authority=0.3)
    loop = asyncio.get_running_loop()
    tr, proto = await loop.create_datagram_endpoint(lambda: _Loop(tel, ctrl), local_addr=("127.0.0.1", 0))
    port = tr.get_extra_info("sockname")[1]
    peer = await asyncio.create_subprocess_exec(sys.executable, "-c", PEER, str(port), str(rate_hz), str(secs),
                                                stdout=asyncio.subprocess.PIPE)
    out, _ = await peer.communicate()
    tr.close()
    ctrl.close()
    return json.loads(out), np.array(proto.cost)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="loop run per mode [s]")
    ap.add_argument("--rate-hz", type=float, default=250.0, help="control rate [Hz]")
    ap.add_argument("--modes", default="off,save,connect-blackhole,connect-refused")
    args = ap.parse_args()

    hole = socket.socket()
    hole.bind(("127.0.0.1", 0))
    hole.listen(1)  # accepts handshakes (kernel backlog), never reads or answers
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = s.getsockname()[1]
    tmp = tempfile.mkdtemp(prefix="dnacd_telbench_")
    rows = []
    for mode in args.modes.split(","):
        tel = Telemetry.from_config(_section(mode, tmp, hole.getsockname()[1], dead), strict=True)
        sc = step_cost(tel, int(2 * args.rate_hz), args.rate_hz)  # 2 s paced
        res, lc = asyncio.run(loop_run(tel, args.seconds, args.rate_hz))
        st = tel.stats()
        c0 = time.monotonic()
        tel.close(timeout_s=3.0)
        close_s = time.monotonic() - c0
        r = np.array(res["rtts_us"])
        allc = np.concatenate([sc, lc])
        rows.append((mode, np.percentile(allc, 50), np.percentile(allc, 99), allc.max(),
                     np.percentile(r, 50), np.percentile(r, 99), r.max(), len(r) / res["wall_s"],
                     res["sent"] - len(r), st["sent_rows"], st["dropped_rows"], st["flushes"], close_s))
    hole.close()
    print(f"telemetry overhead: {args.rate_hz:.0f} Hz, {args.seconds:.0f} s loop per mode, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} CPUs")
    hdr = ("mode", "step p50 ns", "step p99 ns", "step max ns", "rtt p50 us", "rtt p99 us", "rtt max us",
           "reply Hz", "lost", "sent rows", "dropped", "flushes", "close s")
    print(" | ".join(hdr))
    for m, *v in rows:
        print(" | ".join([m, f"{v[0]:.0f}", f"{v[1]:.0f}", f"{v[2]:.0f}", f"{v[3]:.0f}", f"{v[4]:.0f}", f"{v[5]:.0f}",
                          f"{v[6]:.1f}", f"{v[7]}", f"{v[8]}", f"{v[9]}", f"{v[10]}", f"{v[11]:.2f}"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
