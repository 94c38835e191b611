"""CLI against a real daemon flying a real sim_link over UDP loopback.

start -> status (loop running, augmentation engaged) -> cut -> status (cut, reason)
-> resume -> stop (exit 0) -> the vehicle's rx log ends with zero offsets.
"""

from __future__ import annotations

import json
import os
import time

import pytest

from dnacd.service.ctlsock import request

from .conftest import dnacd

pytestmark = pytest.mark.e2e


def _status(sock: str) -> dict:
    res = dnacd("status", "--json", "--socket", sock, timeout=30)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _wait(sock: str, pred, timeout: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        st = _status(sock)
        if pred(st) or time.monotonic() > deadline:
            return st
        time.sleep(0.2)


def test_start_status_cut_resume_stop(windy_sim, tmp_path):
    sim = windy_sim
    sock = str(tmp_path / "run" / "dnacd.sock")
    log = str(tmp_path / "dnacd.log")
    started = dnacd("start", "--endpoint", sim.dnacd_endpoint, "--controller", "dnac",
                    "--socket", sock, "--log-file", log, "--timeout", "60")
    assert started.returncode == 0, started.stderr + open(log).read()
    assert "dnacd started" in started.stdout and log in started.stdout
    try:
        again = dnacd("start", "--endpoint", sim.dnacd_endpoint, "--socket", sock)
        assert again.returncode == 5 and "already running" in again.stderr

        st = _wait(sock, lambda s: s["watchdog"]["state"] == "engaged")
        assert st["state"] == "running"
        assert st["watchdog"]["state"] == "engaged", st["watchdog"]
        assert st["watchdog"]["authority"] == pytest.approx(1.0)
        steps0 = st["loop"]["steps"]
        time.sleep(1.0)
        st = _status(sock)
        assert st["loop"]["steps"] - steps0 > 150  # ~250 Hz ATTITUDE -> one step each
        assert st["link"]["connected"] is True
        human = dnacd("status", "--socket", sock)
        assert human.returncode == 0
        # (the human view is a second query: on a loaded machine the watchdog may
        # have moved on since, so it is checked for content, not for "engaged")
        for word in ("running", "watchdog:", "authority", "ATTITUDE_TARGET", "p50", "p99",
                     "controller dnac", "last cut"):
            assert word in human.stdout, (word, human.stdout)

        cut = dnacd("cut", "--reason", "field test", "--socket", sock)
        assert cut.returncode == 0, cut.stderr
        st = _status(sock)
        assert st["watchdog"]["state"] == "cut"
        assert st["watchdog"]["authority"] == 0.0
        assert st["watchdog"]["last_cut_reason"] == "operator"
        assert st["watchdog"]["cuts"].get("operator") == 1
        assert st["watchdog"]["operator_note"] == "field test"
        human = dnacd("status", "--socket", sock).stdout
        assert "cut" in human and "last cut operator (field test)" in human

        assert dnacd("resume", "--socket", sock).returncode == 0
        st = _wait(sock, lambda s: s["watchdog"]["state"] != "cut")
        assert st["watchdog"]["state"] in ("ramping", "engaged")
        assert st["watchdog"]["operator_note"] is None
    finally:
        stopped = dnacd("stop", "--socket", sock, "--timeout", "20")
    assert stopped.returncode == 0, stopped.stderr
    assert not os.path.exists(sock)
    assert dnacd("status", "--socket", sock).returncode == 3
    time.sleep(0.3)
    rows = sim.rx_rows()
    assert len(rows) > 100
    # DNAC flew with real (non-zero) offsets; the last ones the vehicle got are zero.
    assert any(float(r["control0"]) != 0.0 or float(r["control1"]) != 0.0 for r in rows)
    last = rows[-1]
    assert float(last["control0"]) == 0.0 and float(last["control1"]) == 0.0
    assert last["accepted"] == "1"
    assert all(r["target_system"] == "1" and r["group_mlx"] == "0" for r in rows[-10:])


def test_bad_requests_leave_the_real_loop_unaffected(sim, tmp_path):
    import socket as so

    sock = str(tmp_path / "d.sock")
    started = dnacd("start", "--endpoint", sim.dnacd_endpoint, "--controller", "none",
                    "--socket", sock, "--log-file", str(tmp_path / "d.log"))
    assert started.returncode == 0, started.stderr
    try:
        st0 = request(sock, {"cmd": "status"})["status"]
        t0 = time.monotonic()
        for payload, half in ((b"\xff\xfe garbage\n", True), (b"{" * (100 * 1024), False),
                              (b'{"cmd": "status"', True), (b'{"cmd": 5}\n', True)):
            c = so.socket(so.AF_UNIX)
            c.settimeout(5)
            c.connect(sock)
            c.sendall(payload)
            if half:
                c.shutdown(so.SHUT_WR)
            reply = c.recv(65536)
            c.close()
            assert reply.endswith(b"\n") and b'"ok"' in reply
        # one client connects and says nothing at all (idle), another half-closes empty
        idle = so.socket(so.AF_UNIX)
        idle.connect(sock)
        empty = so.socket(so.AF_UNIX)
        empty.connect(sock)
        empty.shutdown(so.SHUT_WR)
        time.sleep(1.0)
        st1 = request(sock, {"cmd": "status"})["status"]
        dt = time.monotonic() - t0
        idle.close()
        empty.close()
        rate = (st1["loop"]["steps"] - st0["loop"]["steps"]) / dt
        print(f"loop rate during bad requests: {rate:.1f} steps/s")
        assert rate > 200  # ATTITUDE is 250 Hz: the loop kept its pace
        print(f"overruns during bad requests: {st1['loop']['overruns'] - st0['loop']['overruns']}")
        assert st1["state"] == "running"
    finally:
        assert dnacd("stop", "--socket", sock).returncode == 0


def test_start_failure_reports_exit_code_and_log(tmp_path):
    sock = str(tmp_path / "d.sock")
    # an invalid config makes `dnacd run` exit 1 before READY: start says so, with the log tail
    res = dnacd("start", "--controller", "no_such_controller", "--socket", sock,
                "--log-file", str(tmp_path / "d.log"), "--timeout", "30")
    assert res.returncode == 4
    assert "failed to start: it exited with code 1" in res.stderr
    assert str(tmp_path / "d.log") in res.stderr
    assert "no_such_controller" in res.stderr  # the ConfigError line from the log tail


def test_client_commands_without_a_daemon(tmp_path):
    sock = str(tmp_path / "none.sock")
    for cmd in ("status", "stop", "cut", "resume"):
        res = dnacd(cmd, "--socket", sock)
        assert res.returncode == 3 and "no dnacd is running" in res.stderr, (cmd, res.stderr)
    assert dnacd("frobnicate").returncode == 2


def test_help_is_light_and_extras_are_lazy():
    import subprocess
    import sys

    code = ("import sys, contextlib, io\n"
            "from dnacd.service import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            "    rc = cli.main(['--help'])\n"
            "heavy = [m for m in ('torch', 'mavsdk', 'numpy', 'rerun') if m in sys.modules]\n"
            "print(rc, heavy, 'probe' in out.getvalue())\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.split("\n")[0] == "0 [] True", res.stdout + res.stderr
    from dnacd.service import cli

    for name in cli.available_extras():
        assert name in cli.EXTRA_COMMANDS
