"""Fixtures for the CLI end-to-end tests: a real sim_link process on a free UDP port.

(tests/helpers/simproc.py is the project-wide helper; this small local one keeps
tests/cli independent of its timing.)
"""

from __future__ import annotations

import csv
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Sim:
    proc: subprocess.Popen
    endpoint: str  # what sim_link bound (udpin:...)
    rx_log: Path

    @property
    def dnacd_endpoint(self) -> str:
        """The endpoint dnacd (or probe) uses to reach it."""
        return self.endpoint.replace("udpin:", "udpout:", 1)

    def rx_rows(self) -> list[dict]:
        with open(self.rx_log, newline="") as fh:
            return list(csv.DictReader(fh))


def start_sim(tmp_path: Path, *extra: str, duration: float = 120.0, scenario: str = "hover") -> Sim:
    rx = tmp_path / f"rx-{time.monotonic_ns()}.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_link", "--scenario", scenario, "--link", "udpin:127.0.0.1:0",
         "--duration", str(duration), "--rx-log", str(rx), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready:
            line = proc.stdout.readline()
            if line.startswith("SIM_LINK READY "):
                return Sim(proc, line.split()[2], rx)
            if not line and proc.poll() is not None:
                break
    proc.kill()
    raise RuntimeError(f"sim_link did not get ready (exit {proc.poll()})")


def stop_proc(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.fixture
def windy_sim(tmp_path):
    """exp1_circle: a circle in wind with a hanging payload, so DNAC's offsets are non-zero."""
    s = start_sim(tmp_path, scenario="exp1_circle")
    yield s
    stop_proc(s.proc)


@pytest.fixture
def sim(tmp_path):
    s = start_sim(tmp_path)
    yield s
    stop_proc(s.proc)


def dnacd(*args: str, timeout: float = 90.0, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the CLI as a real process (python -m dnacd.service.cli, same as the console script)."""
    return subprocess.run([sys.executable, "-m", "dnacd.service.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=env)
