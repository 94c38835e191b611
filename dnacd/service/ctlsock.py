"""The control channel: a Unix domain socket speaking JSON lines.

Protocol: each request is one line holding a JSON object ``{"cmd": ...}``;
each gets exactly one reply line, ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}``. A connection may carry several requests.

Commands (mapped onto the daemon object):

- ``status`` -> ``{"ok": true, "status": daemon.status()}``
- ``cut`` (optional ``"reason"``: string) -> ``daemon.operator_cut(reason)``
- ``resume`` -> ``daemon.operator_resume()``
- ``stop`` -> ``daemon.request_stop()``
- ``ping`` -> ``{"ok": true, "pid": ...}`` (cheap liveness check)
- ``debug_stall`` (``"seconds"``: 0 < S <= 60) -> blocks the event loop for S
  seconds on purpose (to test the systemd watchdog). Refused unless the server
  was built with ``allow_debug=True`` (config ``[control] allow_debug``).

The server never disturbs the control loop: a request line is bounded
(``max_line`` bytes, 64 KiB), a connection that sends nothing useful for
``idle_timeout_s`` is closed, a client that does not read its replies is
dropped after ``write_timeout_s``, and at most ``max_clients`` connections are
served at once. Malformed, oversized and half-closed requests get an error
reply where the peer can still read it.
"""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import math
import os
import socket
import stat
import time
from typing import Any

log = logging.getLogger("dnacd.service.ctlsock")

MAX_LINE = 64 * 1024
MAX_STALL_S = 60.0
COMMANDS = ("status", "cut", "resume", "stop", "ping", "debug_stall")


class ControlSocketError(RuntimeError):
    """The control socket cannot be created (live daemon, wrong file type, ...)."""


class AlreadyRunning(ControlSocketError):
    """Another daemon answers on the socket path."""


def parse_mode(mode: "str | int") -> int:
    """Permission bits from ``"0660"``/``"660"``/``0o660``; ValueError names the bad value.

    Only owner and group bits are allowed: a control socket that any local user
    can connect to would let anyone cut the augmentation or stop the daemon.
    """
    if isinstance(mode, bool):
        raise ValueError(f"[control] socket_mode {mode!r} is not an octal string like \"0660\"")
    if isinstance(mode, int):
        bits = mode
    else:
        try:
            bits = int(str(mode).strip(), 8)
        except ValueError:
            raise ValueError(
                f"[control] socket_mode {mode!r} is not an octal string like \"0660\"") from None
    if bits & ~0o770 or (bits & 0o600) != 0o600:
        raise ValueError(
            f"[control] socket_mode {mode!r}: must give the owner rw (0600) and nothing to "
            "others; allowed: 0600, 0620, 0640, 0660 (group as needed)")
    return bits


def _json_default(obj: Any) -> Any:
    # numpy scalars/arrays and other odd values in status() must not break a reply.
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    return str(obj)


def _clean(obj: Any) -> Any:
    """Replace NaN/Inf (not valid JSON) by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def encode(reply: dict) -> bytes:
    """One reply line (UTF-8 JSON, strictly valid: no NaN), newline-terminated."""
    try:
        text = json.dumps(reply, default=_json_default, allow_nan=False)
    except ValueError:
        text = json.dumps(_clean(json.loads(json.dumps(reply, default=_json_default))),
                          allow_nan=False)
    return text.encode("utf-8") + b"\n"


def _socket_alive(path: str, timeout_s: float = 0.5) -> bool:
    """True if something accepts connections on the Unix socket ``path``."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(timeout_s)
    try:
        probe.connect(path)
    except (ConnectionRefusedError, FileNotFoundError):
        return False
    except socket.timeout:
        return True  # backlog full: somebody is there
    except OSError as exc:
        if exc.errno in (errno.ECONNREFUSED, errno.ENOENT):
            return False
        raise
    finally:
        probe.close()
    return True


def _config_allow_debug(daemon: Any) -> bool:
    """``[control] allow_debug`` of the daemon's validated config (``daemon.cfg``,
    a dnacd.config.Config); False for a daemon without one (a test's fake)."""
    control = getattr(getattr(daemon, "cfg", None), "control", None)
    return getattr(control, "allow_debug", False) is True


class ControlServer:
    """JSON-lines control server bound to ``path`` with permissions ``mode``.

    daemon: object with status(), operator_cut(reason), operator_resume(),
    request_stop() (see dnacd.service.daemon.Daemon); an optional debug_stall(seconds)
    replaces the built-in blocking sleep.
    allow_debug: enables ``debug_stall``. None (the default) reads
    ``daemon.cfg.control.allow_debug`` (config ``[control] allow_debug``,
    bool, default false) so the daemon need not pass it; False/True force it.
    mode: ``[control] socket_mode`` ("0660" style string or int).
    """

    def __init__(self, path: str, mode: "str | int", daemon: Any, *, allow_debug: bool | None = None,
                 max_line: int = MAX_LINE, idle_timeout_s: float = 10.0,
                 write_timeout_s: float = 2.0, max_clients: int = 8) -> None:
        self.path = path
        self.mode = parse_mode(mode)
        self.daemon = daemon
        self.allow_debug = _config_allow_debug(daemon) if allow_debug is None else bool(allow_debug)
        self.max_line = int(max_line)
        self.idle_timeout_s = float(idle_timeout_s)
        self.write_timeout_s = float(write_timeout_s)
        self.max_clients = int(max_clients)
        self._server: asyncio.base_events.Server | None = None
        self._clients: set[asyncio.Task] = set()
        self._inode: tuple[int, int] | None = None
        self.stats = {"connections": 0, "requests": 0, "errors": 0, "refused": 0}

    # -- lifecycle -----------------------------------------------------------------
    def _prepare_path(self) -> None:
        directory = os.path.dirname(self.path) or "."
        if not os.path.isdir(directory):
            # Group-accessible socket needs a group-traversable directory.
            os.makedirs(directory, mode=0o750 if self.mode & 0o070 else 0o700, exist_ok=True)
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise ControlSocketError(
                f"control socket path {self.path} exists and is not a socket; refusing to replace it")
        if _socket_alive(self.path):
            raise AlreadyRunning(f"another dnacd is already answering on {self.path}")
        log.info("removing stale control socket %s (no process behind it)", self.path)
        os.unlink(self.path)

    async def start(self) -> None:
        """Bind and listen. Raises AlreadyRunning / ControlSocketError / OSError."""
        self._prepare_path()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        # umask around bind so the socket never exists with wider permissions,
        # even for an instant; chmod afterwards makes the bits exact.
        old = os.umask(0o777 & ~self.mode)
        try:
            sock.bind(self.path)
        except OSError:
            sock.close()
            raise
        finally:
            os.umask(old)
        os.chmod(self.path, self.mode)
        st = os.stat(self.path)
        self._inode = (st.st_dev, st.st_ino)
        sock.listen(16)
        sock.setblocking(False)
        self._server = await asyncio.start_unix_server(self._on_client, sock=sock,
                                                       limit=self.max_line + 2)
        log.info("control socket listening on %s (mode %04o)", self.path, self.mode)

    async def close(self) -> None:
        """Stop listening, drop clients, remove the socket file if it is still ours."""
        if self._server is not None:
            self._server.close()
        for task in list(self._clients):
            task.cancel()
        if self._clients:
            await asyncio.gather(*self._clients, return_exceptions=True)
        if self._server is not None:
            try:
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
            except (asyncio.TimeoutError, Exception):  # noqa: BLE001 - closing anyway
                pass
            self._server = None
        if self._inode is not None:
            try:
                st = os.stat(self.path)
                if (st.st_dev, st.st_ino) == self._inode:
                    os.unlink(self.path)
            except FileNotFoundError:
                pass
            self._inode = None

    # -- connections -----------------------------------------------------------------
    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self.stats["connections"] += 1
        if len(self._clients) >= self.max_clients:
            self.stats["refused"] += 1
            await self._send(writer, {"ok": False, "error":
                                      f"too many control connections (limit {self.max_clients})"})
            await self._close_writer(writer)
            return
        self._clients.add(task)
        try:
            await self._serve(reader, writer)
        except asyncio.CancelledError:
            pass
        except (ConnectionError, OSError) as exc:
            log.debug("control client gone: %s", exc)
        finally:
            self._clients.discard(task)
            await self._close_writer(writer)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        buf = bytearray()
        while True:
            nl = buf.find(b"\n")
            if nl >= 0:
                line = bytes(buf[:nl])
                del buf[:nl + 1]
                if line.strip():
                    reply = self.handle_line(line)
                    if not await self._send(writer, reply):
                        return
                continue
            if len(buf) > self.max_line:
                self.stats["errors"] += 1
                await self._send(writer, {"ok": False, "error":
                                          f"request line too long (> {self.max_line} bytes)"})
                await self._discard(reader, writer)
                return
            try:
                chunk = await asyncio.wait_for(reader.read(65536), self.idle_timeout_s)
            except asyncio.TimeoutError:
                if buf:
                    self.stats["errors"] += 1
                    await self._send(writer, {"ok": False, "error":
                                              f"incomplete request: no newline within "
                                              f"{self.idle_timeout_s:g} s"})
                return
            if not chunk:  # EOF: the peer closed (or half-closed) its side
                if buf.strip():
                    # A final request without newline is still answered: clients
                    # like `echo -n ... | socat` half-close after writing.
                    await self._send(writer, self.handle_line(bytes(buf)))
                return
            buf += chunk

    async def _discard(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Swallow what the peer is still sending (bounded), so that closing does
        not reset the connection before it has read our error reply."""
        try:
            if writer.can_write_eof():
                writer.write_eof()
            budget = 16 * self.max_line
            deadline = time.monotonic() + 1.0
            while budget > 0:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                chunk = await asyncio.wait_for(reader.read(65536), remaining)
                if not chunk:
                    return
                budget -= len(chunk)
        except (asyncio.TimeoutError, ConnectionError, OSError):
            return

    async def _send(self, writer: asyncio.StreamWriter, reply: dict) -> bool:
        try:
            writer.write(encode(reply))
            await asyncio.wait_for(writer.drain(), self.write_timeout_s)
        except (asyncio.TimeoutError, ConnectionError, OSError):
            return False
        return True

    @staticmethod
    async def _close_writer(writer: asyncio.StreamWriter) -> None:
        try:
            writer.close()
            await asyncio.wait_for(writer.wait_closed(), 1.0)
        except (asyncio.TimeoutError, ConnectionError, OSError):
            pass

    # -- requests ---------------------------------------------------------------------
    def handle_line(self, line: bytes) -> dict:
        """Parse one request line and run it; always returns a reply dict."""
        self.stats["requests"] += 1
        try:
            request = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            self.stats["errors"] += 1
            return {"ok": False, "error": f"malformed request (expected one JSON object per line): {exc}"}
        if not isinstance(request, dict):
            self.stats["errors"] += 1
            return {"ok": False, "error": f"request must be a JSON object, got {type(request).__name__}"}
        try:
            return self.handle(request)
        except Exception as exc:  # noqa: BLE001 - a daemon bug must not kill the server
            self.stats["errors"] += 1
            log.exception("control command %r failed", request.get("cmd"))
            return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}

    def handle(self, request: dict) -> dict:
        """Run one parsed request (see module docstring)."""
        cmd = request.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": self.daemon.status()}
        if cmd == "ping":
            return {"ok": True, "pid": os.getpid()}
        if cmd == "cut":
            reason = request.get("reason", "operator")
            if not isinstance(reason, str) or not reason.strip() or len(reason) > 200:
                return {"ok": False, "error": "cut: \"reason\" must be a non-empty string of at most 200 characters"}
            self.daemon.operator_cut(reason.strip())
            log.warning("operator cut via control socket: %s", reason.strip())
            return {"ok": True}
        if cmd == "resume":
            self.daemon.operator_resume()
            log.warning("operator resume via control socket")
            return {"ok": True}
        if cmd == "stop":
            log.info("stop requested via control socket")
            self.daemon.request_stop()
            return {"ok": True}
        if cmd == "debug_stall":
            return self._debug_stall(request)
        self.stats["errors"] += 1
        return {"ok": False, "error": f"unknown cmd {cmd!r}; allowed: status, cut, resume, stop, ping"}

    def _debug_stall(self, request: dict) -> dict:
        if not self.allow_debug:
            return {"ok": False, "error": "debug_stall is disabled; set [control] allow_debug = true"}
        seconds = request.get("seconds")
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) \
                or not 0 < seconds <= MAX_STALL_S:
            return {"ok": False, "error": f"debug_stall: \"seconds\" must be a number in (0, {MAX_STALL_S:g}]"}
        log.warning("debug_stall: blocking the event loop for %.3f s on purpose", seconds)
        stall = getattr(self.daemon, "debug_stall", None)
        t0 = time.monotonic()
        if callable(stall):
            stall(float(seconds))
        else:
            time.sleep(float(seconds))  # blocks the loop that runs the control task
        return {"ok": True, "stalled_s": round(time.monotonic() - t0, 3)}


# -- client side ------------------------------------------------------------------------

class NotRunning(ConnectionError):
    """Nothing answers on the control socket."""


def request(path: str, payload: dict, *, timeout_s: float = 5.0) -> dict:
    """Send one request to the daemon at ``path`` and return its reply dict.

    Raises NotRunning when no daemon listens there, TimeoutError when it does
    not answer within ``timeout_s``, PermissionError when the socket's mode
    keeps us out, ValueError on a reply that is not JSON.
    """
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        try:
            sock.connect(path)
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            raise NotRunning(f"no dnacd is running on {path} ({exc.strerror})") from None
        try:
            sock.sendall(json.dumps(payload).encode("utf-8") + b"\n")
        except (BrokenPipeError, ConnectionResetError):
            # The daemon may have answered and closed before our request went
            # out (it refuses a connection beyond max_clients at once): its
            # reply is still in our receive buffer, so read it below.
            pass
        data = bytearray()
        deadline = time.monotonic() + timeout_s
        while b"\n" not in data:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"dnacd on {path} did not answer within {timeout_s:g} s")
            sock.settimeout(remaining)
            try:
                chunk = sock.recv(65536)
            except socket.timeout:
                raise TimeoutError(f"dnacd on {path} did not answer within {timeout_s:g} s") from None
            except ConnectionResetError:
                chunk = b""
            if not chunk:
                break
            data += chunk
        line = bytes(data).split(b"\n", 1)[0]
        if not line:
            raise NotRunning(f"dnacd on {path} closed the connection without a reply")
        return json.loads(line.decode("utf-8"))
    finally:
        sock.close()
