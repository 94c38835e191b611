"""Fixtures for the telemetry end-to-end tests: sim_link + the real daemon as processes."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.simproc import REPO, SimProc

ARTIFACTS = REPO / "artifacts"




class Daemon:
    """``python -m dnacd run`` against a sim_link endpoint, with a [telemetry] section."""

    def __init__(self, tmp: Path, endpoint: str, telemetry: dict, controller: str = "dnac") -> None:
        lines = ["[telemetry]"]
        for k, v in telemetry.items():
            lines.append(f"{k} = {json.dumps(v)}")
        self.cfg = tmp / "dnacd.toml"
        self.cfg.write_text("\n".join(lines) + "\n")
        self.sock = str(tmp / "dnacd.sock")
        self.log = tmp / "dnacd.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dnacd", "run", "--config", str(self.cfg), "--endpoint",
             endpoint.replace("udpin:", "udpout:", 1), "--controller", controller, "--socket", self.sock],
            stdout=subprocess.DEVNULL, stderr=open(self.log, "w"), cwd=str(REPO))

    def status(self, timeout: float = 2.0) -> dict | None:
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(timeout)
                s.connect(self.sock)
                s.sendall(b'{"cmd": "status"}\n')
                buf = b""
                while not buf.endswith(b"\n"):
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
            reply = json.loads(buf)
            return reply.get("status") if reply.get("ok") else None
        except (OSError, ValueError, AttributeError):
            return None

    def wait_status(self, pred, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"dnacd exited {self.proc.returncode}: {self.log.read_text()[-3000:]}")
            last = self.status()
            if last is not None and pred(last):
                return last
            time.sleep(0.2)
        raise TimeoutError(f"dnacd status never matched; last {last}; log {self.log.read_text()[-2000:]}")

    def stop(self, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise


@pytest.fixture
def run_pair(tmp_path):
    """Yields a starter(scenario, duration, telemetry) -> (sim, daemon); both killed at the end."""
    made = []

    def start(scenario: str, duration: float, telemetry: dict, **sim_kw):
        sim = SimProc(scenario, duration=duration, truth=str(tmp_path / "truth.csv"), **sim_kw)
        d = Daemon(tmp_path, sim.endpoint, telemetry)
        made.append((sim, d))
        return sim, d

    yield start
    for sim, d in made:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
        sim.kill()
