"""`dnacd run` under a fake systemd: READY=1, periodic WATCHDOG=1 from the control
loop, and no pings while the loop is stalled on purpose (debug_stall)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from dnacd.service.ctlsock import request

from .conftest import ROOT

pytestmark = pytest.mark.e2e

WATCHDOG_USEC = 400_000  # -> a ping every 0.2 s


def test_ready_watchdog_and_stall(sim, tmp_path):
    notify_path = str(tmp_path / "notify")
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(notify_path)
    ns.settimeout(0.1)
    sock = str(tmp_path / "ctl.sock")
    env = dict(os.environ, NOTIFY_SOCKET=notify_path, WATCHDOG_USEC=str(WATCHDOG_USEC))
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "dnacd.service.cli", "run", "--endpoint", sim.dnacd_endpoint,
                             "--controller", "none", "--socket", sock, "--allow-debug"],
                            env=env, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    got: list[tuple[float, bytes]] = []

    def collect(until: float) -> None:
        while time.monotonic() < until:
            try:
                got.append((time.monotonic(), ns.recv(4096)))
            except socket.timeout:
                pass

    try:
        deadline = time.monotonic() + 60
        while not any(b"READY=1" in m for _, m in got) and time.monotonic() < deadline:
            collect(time.monotonic() + 0.2)
            assert proc.poll() is None, proc.stderr.read()
        t_ready = next(t for t, m in got if b"READY=1" in m.split(b"\n"))

        collect(time.monotonic() + 2.0)
        pings = [t for t, m in got if m == b"WATCHDOG=1" and t > t_ready]
        assert len(pings) >= 8, len(pings)  # 2 s / 0.2 s = 10
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        assert max(gaps) < 0.35, gaps

        # Stall the event loop that runs the control task for 2.0 s. The reply
        # leaves the daemon when the stall ends: no ping may fall inside it.
        reply: dict = {}
        t_reply: list[float] = []

        def stall() -> None:
            reply.update(request(sock, {"cmd": "debug_stall", "seconds": 2.0}, timeout_s=10))
            t_reply.append(time.monotonic())

        th = threading.Thread(target=stall)
        th.start()
        collect(time.monotonic() + 3.0)
        th.join(10)
        assert reply.get("ok") is True and reply["stalled_s"] >= 2.0, reply
        pings = [t for t, m in got if m == b"WATCHDOG=1" and t > t_ready]
        gaps = [(b - a, b) for a, b in zip(pings, pings[1:])]
        gap, gap_end = max(gaps)
        print(f"longest WATCHDOG gap: {gap:.3f} s across a 2.0 s stall (normal spacing 0.2 s)")
        assert gap >= 1.6  # the pings stopped while the loop was blocked ...
        assert abs(gap_end - t_reply[0]) < 0.5  # ... exactly during the stall ...
        assert max(pings) > t_reply[0] + 0.5  # ... and came back after it

        # The stall is refused without the debug switch (checked in unit tests) and
        # the daemon is still healthy: status answers, the loop runs.
        st = request(sock, {"cmd": "status"})["status"]
        assert st["state"] == "running"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        collect(time.monotonic() + 0.3)
        ns.close()
    assert code == 0
    assert any(m == b"STOPPING=1" for _, m in got)
