"""sd_notify datagrams, journald log format, socket path rules."""

from __future__ import annotations

import io
import logging
import os
import socket
import stat

import pytest

from dnacd.service import logs, paths
from dnacd.service.sdnotify import Notifier


def _bound(tmp_path, abstract: bool = False):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"dnacd-test-{os.getpid()}-{id(s)}"
        s.bind("\0" + name)
        addr = "@" + name
    else:
        addr = str(tmp_path / "notify")
        s.bind(addr)
    s.settimeout(1.0)
    return s, addr


@pytest.mark.parametrize("abstract", [False, True])
def test_notifier_sends_ready_status_stopping(tmp_path, abstract):
    sock, addr = _bound(tmp_path, abstract)
    n = Notifier.from_env({"NOTIFY_SOCKET": addr})
    assert n.ready("link up")
    assert sock.recv(1024) == b"READY=1\nSTATUS=link up"
    assert n.status("a\nb")
    assert sock.recv(1024) == b"STATUS=a b"
    assert n.stopping()
    assert sock.recv(1024) == b"STOPPING=1"
    assert not n.watchdog()  # no WATCHDOG_USEC: no pings
    n.close()
    sock.close()


def test_watchdog_rate_limited_to_half_the_timeout(tmp_path):
    sock, addr = _bound(tmp_path)
    now = [100.0]
    n = Notifier(addr, 2_000_000, clock=lambda: now[0])  # 2 s -> ping every 1 s
    sent = []
    for i in range(300):  # 3 s of a 100 Hz loop
        sent.append(n.watchdog())
        now[0] += 0.01
    assert sum(sent) == 3 and sent[0] and sent[100] and sent[200]
    sock.settimeout(0.2)
    got = [sock.recv(64) for _ in range(3)]
    assert got == [b"WATCHDOG=1"] * 3
    sock.close()


def test_notifier_without_socket_is_a_noop_and_survives_a_vanished_socket(tmp_path):
    n = Notifier.from_env({})
    assert not n.enabled and not n.ready() and not n.watchdog()
    gone = Notifier(str(tmp_path / "missing"), 1000)
    assert gone.ready() is False and gone.watchdog() is False  # no exception


def test_watchdog_pid_for_another_process_disables_pings():
    n = Notifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "1000000",
                           "WATCHDOG_PID": str(os.getpid() + 1)})
    assert n.watchdog_usec is None
    n = Notifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "nonsense"})
    assert n.watchdog_usec is None
    n = Notifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "1000000",
                           "WATCHDOG_PID": str(os.getpid())})
    assert n.watchdog_interval_s == 0.5


def test_journal_format_has_priority_prefix_and_no_timestamp():
    buf = io.StringIO()
    logs.setup_logging("debug", stream=buf, journal=True)
    lg = logging.getLogger("dnacd.testmod")
    lg.debug("d")
    lg.info("i")
    lg.warning("w")
    lg.error("two\nlines")
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        lg.critical("crash", exc_info=True)
    lines = buf.getvalue().splitlines()
    assert lines[:5] == ["<7>dnacd.testmod: d", "<6>dnacd.testmod: i", "<4>dnacd.testmod: w",
                         "<3>dnacd.testmod: two", "<3>lines"]
    assert lines[5] == "<2>dnacd.testmod: crash"
    assert all(line.startswith("<2>") for line in lines[5:])  # traceback lines keep priority
    assert any("RuntimeError: boom" in line for line in lines)


def test_human_format_has_timestamp_and_setup_replaces_its_handler():
    buf = io.StringIO()
    logs.setup_logging("info", stream=buf, journal=False)
    logs.setup_logging("info", stream=buf, journal=False)  # no duplicate lines
    logging.getLogger("dnacd.x").info("hello")
    logging.getLogger("dnacd.x").debug("hidden")
    out = buf.getvalue().splitlines()
    assert len(out) == 1
    assert out[0].endswith("INFO    dnacd.x: hello") and out[0][:4].isdigit()
    with pytest.raises(ValueError, match="'loud'"):
        logs.setup_logging("loud")


def test_journal_detection_matches_stderr_inode(tmp_path):
    f = open(tmp_path / "err", "w")
    st = os.fstat(f.fileno())
    assert logs.stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}, f)
    assert not logs.stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"}, f)
    assert not logs.stderr_is_journal({"JOURNAL_STREAM": "garbage"}, f)
    assert not logs.stderr_is_journal({}, f)
    f.close()


def test_socket_path_order(tmp_path):
    sysdir = tmp_path / "run-dnacd"
    assert paths.socket_path("~/x.sock") == os.path.expanduser("~/x.sock")
    assert paths.socket_path("", environ={"RUNTIME_DIRECTORY": "/r/a:/r/b"}) == "/r/a/dnacd.sock"
    sysdir.mkdir()
    assert paths.socket_path("", environ={}, system_dir=str(sysdir)) == str(sysdir / "dnacd.sock")
    nodir = str(tmp_path / "absent")
    assert paths.socket_path("", environ={"XDG_RUNTIME_DIR": "/x"}, system_dir=nodir) == "/x/dnacd.sock"
    got = paths.socket_path("", environ={}, system_dir=nodir, tmp_root=str(tmp_path), uid=os.getuid())
    d = tmp_path / f"dnacd-{os.getuid()}"
    assert got == str(d / "dnacd.sock")
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    # a directory another user owns (here: we own it, it is asked for as uid+1) is refused
    (tmp_path / f"dnacd-{os.getuid() + 1}").mkdir(mode=0o700)
    with pytest.raises(paths.SocketPathError, match="not a directory owned"):
        paths.socket_path("", environ={}, system_dir=nodir, tmp_root=str(tmp_path), uid=os.getuid() + 1)


def test_ready_only_notifier_goes_quiet_after_ready(tmp_path):
    sock, addr = _bound(tmp_path)
    n = Notifier.from_env({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "1000",
                           "DNACD_NOTIFY_READY_ONLY": "1"})
    assert n.ready()
    assert sock.recv(64) == b"READY=1"
    assert not n.watchdog() and not n.stopping() and not n.enabled
    sock.close()


def test_socket_path_uses_existing_system_socket_even_if_dir_not_writable(tmp_path, monkeypatch):
    # A client in the socket's group can enter /run/dnacd (0750) but not write it.
    sysdir = tmp_path / "run-dnacd"
    sysdir.mkdir()
    monkeypatch.setattr(paths.os, "access", lambda p, mode: False)  # root would pass os.access
    env = {"XDG_RUNTIME_DIR": "/x"}
    assert paths.socket_path("", environ=env, system_dir=str(sysdir)) == "/x/dnacd.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sysdir / "dnacd.sock"))
    try:
        assert paths.socket_path("", environ=env, system_dir=str(sysdir)) == str(sysdir / "dnacd.sock")
    finally:
        s.close()
