"""Control socket server against a small fake daemon (in-process, real Unix socket)."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import stat
import time

import pytest

from dnacd.service import ctlsock
from dnacd.service.ctlsock import AlreadyRunning, ControlServer, ControlSocketError, NotRunning, parse_mode, request


class FakeDaemon:
    """Records calls; status() counts up like a control loop would."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.steps = 0

    def status(self) -> dict:
        self.calls.append(("status",))
        return {"state": "running", "loop": {"steps": self.steps}, "bad": float("nan")}

    def operator_cut(self, reason: str = "operator") -> None:
        self.calls.append(("cut", reason))

    def operator_resume(self) -> None:
        self.calls.append(("resume",))

    def request_stop(self) -> None:
        self.calls.append(("stop",))


def raw_exchange(path: str, data: bytes, *, half_close: bool = True, timeout: float = 5.0) -> bytes:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(path)
    try:
        s.sendall(data)
        if half_close:
            s.shutdown(socket.SHUT_WR)
    except BrokenPipeError:
        pass  # the server answered and closed first (a refused connection): read its reply
    out = b""
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            out += chunk
    finally:
        s.close()
    return out


def replies(raw: bytes) -> list[dict]:
    return [json.loads(line) for line in raw.splitlines() if line]


async def _with_server(tmp_path, body, **kw):
    daemon = FakeDaemon()
    path = str(tmp_path / "run" / "dnacd.sock")
    server = ControlServer(path, kw.pop("mode", "0660"), daemon, **kw)
    await server.start()

    async def ticker():  # stands in for the control loop sharing the event loop
        while True:
            daemon.steps += 1
            await asyncio.sleep(0.001)

    tick = asyncio.create_task(ticker())
    loop = asyncio.get_running_loop()
    try:
        return await loop.run_in_executor(None, body, path, daemon, server)
    finally:
        tick.cancel()
        await server.close()


def run(tmp_path, body, **kw):
    return asyncio.run(_with_server(tmp_path, body, **kw))


def test_commands_map_onto_the_daemon(tmp_path):
    def body(path, daemon, server):
        st = request(path, {"cmd": "status"})
        assert st["ok"] and st["status"]["state"] == "running"
        assert st["status"]["bad"] is None  # NaN is not valid JSON: sent as null
        assert request(path, {"cmd": "cut", "reason": "gusty"}) == {"ok": True}
        assert request(path, {"cmd": "resume"}) == {"ok": True}
        assert request(path, {"cmd": "stop"}) == {"ok": True}
        assert request(path, {"cmd": "ping"})["pid"] == os.getpid()
        return daemon.calls

    calls = run(tmp_path, body)
    assert calls == [("status",), ("cut", "gusty"), ("resume",), ("stop",)]


def test_bad_requests_get_error_replies_and_the_loop_keeps_running(tmp_path):
    def body(path, daemon, server):
        out = {}
        out["garbage"] = replies(raw_exchange(path, b"\x00\xffnot json\n"))
        out["array"] = replies(raw_exchange(path, b"[1,2]\n"))
        out["unknown"] = replies(raw_exchange(path, b'{"cmd":"selfdestruct"}\n'))
        out["badreason"] = replies(raw_exchange(path, b'{"cmd":"cut","reason":7}\n'))
        out["oversized"] = replies(raw_exchange(path, b"x" * (200 * 1024), half_close=False))
        # half-closed after a partial request without newline: still answered
        out["half"] = replies(raw_exchange(path, b'{"cmd":"ping"}'))
        out["half_bad"] = replies(raw_exchange(path, b'{"cmd":'))
        # several requests on one connection, one of them bad
        out["multi"] = replies(raw_exchange(path, b'{"cmd":"ping"}\nzzz\n{"cmd":"status"}\n'))
        s0 = daemon.steps
        time.sleep(0.3)
        out["steps"] = daemon.steps - s0
        out["status"] = request(path, {"cmd": "status"})
        return out

    out = run(tmp_path, body)
    assert out["garbage"][0]["ok"] is False and "malformed" in out["garbage"][0]["error"]
    assert "JSON object" in out["array"][0]["error"]
    assert "selfdestruct" in out["unknown"][0]["error"]
    assert "reason" in out["badreason"][0]["error"]
    assert out["oversized"] == [{"ok": False, "error": "request line too long (> 65536 bytes)"}]
    assert out["half"][0]["ok"] is True
    assert out["half_bad"][0]["ok"] is False
    assert [r["ok"] for r in out["multi"]] == [True, False, True]
    assert out["steps"] > 50  # the fake loop ran ~1 kHz meanwhile
    assert out["status"]["ok"] is True


def test_idle_connection_times_out_and_connection_limit(tmp_path):
    def body(path, daemon, server):
        idle = socket.socket(socket.AF_UNIX)
        idle.connect(path)
        idle.sendall(b'{"cmd":')  # never finishes the line
        hogs = []
        for _ in range(3):
            h = socket.socket(socket.AF_UNIX)
            h.connect(path)
            hogs.append(h)
        time.sleep(0.2)
        extra = replies(raw_exchange(path, b'{"cmd":"ping"}\n'))
        idle.settimeout(5)
        t0 = time.monotonic()
        timed_out = replies(idle.recv(4096))
        waited = time.monotonic() - t0
        for h in hogs:
            h.close()
        idle.close()
        time.sleep(0.2)
        after = request(path, {"cmd": "ping"})
        return extra, timed_out, waited, after

    extra, timed_out, waited, after = run(tmp_path, body, idle_timeout_s=0.8, max_clients=4)
    assert extra[0]["ok"] is False and "too many" in extra[0]["error"]
    assert timed_out[0]["ok"] is False and "no newline" in timed_out[0]["error"]
    assert waited < 3.0
    assert after["ok"] is True


def test_a_refused_client_gets_the_reason_even_if_the_daemon_closed_before_it_sent(tmp_path, monkeypatch):
    """Beyond max_clients the daemon answers and closes at once; a client whose
    request goes out after that (EPIPE) must still report the daemon's reason."""
    import dnacd.service.ctlsock as ctl

    class SlowSocket(socket.socket):
        def connect(self, address):
            super().connect(address)
            time.sleep(0.3)  # the daemon refuses and closes meanwhile

    def body(path, daemon, server):
        hog = socket.socket(socket.AF_UNIX)
        hog.connect(path)
        time.sleep(0.2)
        monkeypatch.setattr(ctl.socket, "socket", SlowSocket)
        try:
            return request(path, {"cmd": "ping"})
        finally:
            monkeypatch.undo()
            hog.close()

    reply = run(tmp_path, body, max_clients=1)
    assert reply["ok"] is False and "too many control connections" in reply["error"], reply


def test_socket_mode_and_stale_and_live_sockets(tmp_path):
    path = str(tmp_path / "s.sock")
    # a stale socket file left by a dead process is replaced
    dead = socket.socket(socket.AF_UNIX)
    dead.bind(path)
    dead.close()

    async def main():
        daemon = FakeDaemon()
        server = ControlServer(path, "0600", daemon)
        await server.start()
        mode = stat.S_IMODE(os.stat(path).st_mode)
        second = ControlServer(path, "0600", daemon)
        with pytest.raises(AlreadyRunning):
            await second.start()
        await server.close()
        return mode

    assert asyncio.run(main()) == 0o600
    assert not os.path.exists(path)
    # a regular file at the path is never deleted
    with open(path, "w") as fh:
        fh.write("precious")

    async def refuse():
        with pytest.raises(ControlSocketError, match="not a socket"):
            await ControlServer(path, "0660", FakeDaemon()).start()

    asyncio.run(refuse())
    assert open(path).read() == "precious"


def test_parse_mode():
    assert parse_mode("0660") == 0o660
    assert parse_mode("600") == 0o600
    for bad in ("0666", "0777", "abc", "0400", True):
        with pytest.raises(ValueError, match="socket_mode"):
            parse_mode(bad)


def test_debug_stall_is_gated_and_blocks_the_loop(tmp_path):
    def body(path, daemon, server):
        s0 = daemon.steps
        reply = request(path, {"cmd": "debug_stall", "seconds": 0.5})
        # measured around the stall: the fake loop could not tick while blocked
        return reply, daemon.steps - s0

    reply, _ = run(tmp_path, body)
    assert reply["ok"] is False and "allow_debug" in reply["error"]

    def body2(path, daemon, server):
        out = []
        t_steps = []
        for _ in range(2):
            s0 = daemon.steps
            t0 = time.monotonic()
            out.append(request(path, {"cmd": "debug_stall", "seconds": 0.4}))
            t_steps.append((daemon.steps - s0, time.monotonic() - t0))
        bad = request(path, {"cmd": "debug_stall", "seconds": 1000})
        return out, t_steps, bad

    out, t_steps, bad = run(tmp_path, body2, allow_debug=True)
    assert all(r["ok"] and r["stalled_s"] >= 0.4 for r in out)
    for steps, elapsed in t_steps:
        assert elapsed >= 0.4
        assert steps < 40  # ~1 kHz ticker: a free loop would have done ~400
    assert bad["ok"] is False and "seconds" in bad["error"]


def test_client_reports_not_running(tmp_path):
    with pytest.raises(NotRunning):
        request(str(tmp_path / "nothing.sock"), {"cmd": "ping"})


def test_allow_debug_read_from_daemon_config():
    from dnacd.config import load_config, parse_overrides

    d = FakeDaemon()
    d.cfg = load_config(None, parse_overrides(["control.allow_debug=true"]))
    assert ControlServer("/tmp/x.sock", "0600", d).allow_debug is True
    assert ControlServer("/tmp/x.sock", "0600", FakeDaemon()).allow_debug is False
    assert ctlsock.ControlServer("/tmp/x.sock", "0600", d, allow_debug=False).allow_debug is False
