"""Opening the rerun sink a mode asks for, on a dedicated RecordingStream (worker process only).

Contract: :func:`open_sink` takes a validated :class:`TelemetryConfig` whose
mode is not "off" and a fresh ``rerun.RecordingStream``, attaches the sink and
returns a :class:`SinkHandle` (what was opened, URLs to give people, and a
``close()`` that stops any child process). It raises :class:`TelemetryError`
with a message saying what failed and what to do; it never leaves a child
process behind on failure.

serve: rerun's in-process servers bind all interfaces by default
(``GrpcServerSink(bind_ip="0.0.0.0")``, and ``rr.serve_web_viewer`` has no
bind argument at all). So the gRPC server is a ``GrpcServerSink`` bound to
``bind``, and the web viewer's static files are served by a child
``rerun --serve-web --bind BIND --web-viewer-port PORT <grpc url>`` process
(with a URL it only serves the viewer, no second gRPC server), which also
keeps that HTTP work out of the daemon's process.
"""

from __future__ import annotations

import ctypes
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import rerun as rr

from dnacd.link.ports import free_port
from dnacd.telemetry.config import TelemetryConfig, TelemetryError

log = logging.getLogger("dnacd.telemetry")

# The gRPC server keeps this much for viewers that connect late, then drops the oldest.
SERVER_MEMORY_LIMIT = "256MiB"
WEB_CHILD_START_TIMEOUT_S = 15.0


@dataclass
class SinkHandle:
    """What :func:`open_sink` opened."""

    mode: str
    description: str
    urls: dict = field(default_factory=dict)
    child: subprocess.Popen | None = None

    def close(self, timeout_s: float = 3.0) -> None:
        """Stop the child process (serve mode), if any; bounded time."""
        p = self.child
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.error("telemetry: web viewer child pid %d did not exit", p.pid)


def rerun_binary() -> str | None:
    """Path of the rerun CLI/viewer binary shipped with rerun-sdk, or on PATH."""
    try:
        import rerun_cli

        p = Path(rerun_cli.__file__).parent / "rerun"
        if p.is_file() and os.access(p, os.X_OK):
            return str(p)
    except ImportError:
        pass
    return shutil.which("rerun")




def _url_host(bind: str) -> str:
    """The host to put in URLs for a server bound to ``bind``."""
    if bind in ("0.0.0.0", "::"):
        return "127.0.0.1"
    return f"[{bind}]" if ":" in bind else bind


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _wait_listening(host: str, port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise TelemetryError(f"telemetry serve: web viewer process exited with code {proc.returncode}")
        try:
            with socket.create_connection((host.strip("[]"), port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise TelemetryError(f"telemetry serve: web viewer did not listen on {host}:{port} within {timeout_s} s")


def open_sink(cfg: TelemetryConfig, rec: rr.RecordingStream) -> SinkHandle:
    """Attach the sink for ``cfg.mode`` to ``rec``; see the module docstring."""
    mode = cfg.mode
    if mode == "save":
        path = Path(cfg.path).expanduser()
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise TelemetryError(f"telemetry.path={cfg.path!r}: directory {str(parent)!r} does not exist")
        if not os.access(parent, os.W_OK):
            raise TelemetryError(f"telemetry.path={cfg.path!r}: directory {str(parent)!r} is not writable")
        try:
            rec.save(str(path))
        except Exception as e:  # rerun raises plain exceptions from Rust
            raise TelemetryError(f"telemetry.path={cfg.path!r}: cannot write: {e}") from e
        return SinkHandle(mode, f"saving to {path}", {"file": str(path)})

    if mode == "connect":
        try:
            rec.connect_grpc(cfg.url)
        except Exception as e:
            raise TelemetryError(f"telemetry.url={cfg.url!r}: {e}") from e
        # connect_grpc returns at once; an absent viewer shows up as dropped rows, not as an error.
        return SinkHandle(mode, f"streaming to {cfg.url}", {"viewer": cfg.url})

    if mode == "serve":
        return _open_serve(cfg, rec)

    if mode == "spawn":
        return _open_spawn(cfg, rec)

    raise TelemetryError(f"telemetry.mode={mode!r}: no sink for this mode")


def _open_serve(cfg: TelemetryConfig, rec: rr.RecordingStream) -> SinkHandle:
    exe = rerun_binary()
    if exe is None:
        raise TelemetryError("telemetry serve: the rerun binary (from rerun-sdk) was not found; reinstall rerun-sdk")
    host = _url_host(cfg.bind)
    try:
        grpc_port = cfg.grpc_port or free_port(cfg.bind)
        web_port = cfg.web_port or free_port(cfg.bind)
    except OSError as e:
        raise TelemetryError(f"telemetry.bind={cfg.bind!r}: cannot bind: {e}") from e
    for key, port in (("grpc_port", grpc_port), ("web_port", web_port)):
        fam = socket.AF_INET6 if ":" in cfg.bind else socket.AF_INET
        with socket.socket(fam, socket.SOCK_STREAM) as s:
            try:
                s.bind((cfg.bind, port))
            except OSError as e:
                raise TelemetryError(f"telemetry.{key}={port}: cannot listen on {cfg.bind}:{port}: {e}") from e
    grpc_url = f"rerun+http://{host}:{grpc_port}/proxy"
    origins = [f"http://{host}:{web_port}", f"http://localhost:{web_port}"]
    try:
        sink = rr.GrpcServerSink(bind_ip=cfg.bind, port=grpc_port, server_memory_limit=SERVER_MEMORY_LIMIT,
                                 cors_allow_origin=origins)
        rec.set_sinks(sink)
    except Exception as e:
        raise TelemetryError(f"telemetry serve: gRPC server on {cfg.bind}:{grpc_port} failed: {e}") from e
    env = dict(os.environ)
    env.pop("DISPLAY", None)  # the child serves files; it must never open a window
    try:
        child = subprocess.Popen(
            [exe, "--serve-web", "--bind", cfg.bind, "--web-viewer-port", str(web_port), grpc_url],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=env, preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
    except OSError as e:
        raise TelemetryError(f"telemetry serve: cannot start {exe}: {e}") from e
    handle = SinkHandle("serve", "", child=child)
    try:
        _wait_listening(host, web_port, child, WEB_CHILD_START_TIMEOUT_S)
    except TelemetryError:
        handle.close()
        raise
    web_url = f"http://{host}:{web_port}/?url={quote(grpc_url, safe='')}"
    handle.urls = {"grpc": grpc_url, "web": web_url}
    handle.description = f"serving gRPC {grpc_url} and web viewer {web_url} (bound to {cfg.bind})"
    return handle


def _open_spawn(cfg: TelemetryConfig, rec: rr.RecordingStream) -> SinkHandle:
    exe = rerun_binary()
    if exe is None:
        raise TelemetryError("telemetry spawn: no rerun viewer binary found; reinstall rerun-sdk or use mode=serve")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise TelemetryError(
            "telemetry spawn: no display (DISPLAY and WAYLAND_DISPLAY are unset), a native viewer cannot open here; "
            "use mode=serve and open the printed web URL, or mode=connect to a ground-station viewer"
        )
    port = cfg.grpc_port or free_port("127.0.0.1")
    try:
        rr.spawn(port=port, connect=True, hide_welcome_screen=True, executable_path=exe, recording=rec)
    except Exception as e:
        raise TelemetryError(f"telemetry spawn: starting the viewer failed: {e}") from e
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    return SinkHandle("spawn", f"spawned a viewer on {url}", {"viewer": url})
