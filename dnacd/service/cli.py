"""The ``dnacd`` command line.

Built-in subcommands: ``run`` (the daemon in the foreground, what systemd runs),
``start`` (``run`` in the background, returns once it reported ready), ``stop``,
``status``, ``cut``, ``resume`` (clients of the control socket) and ``probe``
(pre-flight check of a vehicle). Further subcommands live in their own modules,
listed in :data:`EXTRA_COMMANDS`; each exposes ``add_arguments(parser)`` and
``main(args) -> int`` and is imported only when it is the one invoked, so
``dnacd --help`` and the control clients stay fast (no torch import).

Exit codes (:class:`Exit`): 0 ok, 1 error, 2 usage, 3 not running, 4 failed to
start, 5 already running, 6 probe verdict "cannot run".
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from enum import IntEnum
from typing import Any


class Exit(IntEnum):
    """Process exit codes of every ``dnacd`` subcommand."""

    OK = 0
    ERROR = 1
    USAGE = 2
    NOT_RUNNING = 3
    START_FAILED = 4
    ALREADY_RUNNING = 5
    CANNOT_RUN = 6


# name -> (module, one-line help). Modules that are not installed are not listed.
EXTRA_COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("dnacd.tools.demo", "fly sim_link with the daemon and watch it live"),
    "blackbox": ("dnacd.service.blackbox", "print the onboard flight record (cuts, status, offsets, weights)"),
    "bench": ("dnacd.tools.bench", "benchmarks that print their figures"),
    "eval": ("dnacd.tools.eval", "evaluation campaigns (controllers side by side)"),
    "tune": ("dnacd.tools.tune", "tune every controller on the same budget (Optuna on Ray)"),
    "fuzz": ("dnacd.tools.fuzz", "feed the daemon hostile MAVLink input"),
    "soak": ("dnacd.tools.soak", "long-running soak test"),
    "identify": ("dnacd.tools.identify", "measure the control effectiveness, check the offsets, write a "
                                         "starting config"),
}

SYSTEM_CONFIG = "/etc/dnacd/config.toml"
READY_TIMEOUT_S = 60.0


def _err(msg: str) -> None:
    print(f"dnacd: {msg}", file=sys.stderr)


# -- configuration and socket ---------------------------------------------------------------

def default_config_path() -> str | None:
    """/etc/dnacd/config.toml if it exists, else None (the embedded default)."""
    return SYSTEM_CONFIG if os.path.exists(SYSTEM_CONFIG) else None


def _config_path(args: argparse.Namespace) -> str | None:
    return args.config if getattr(args, "config", None) else default_config_path()


def run_overrides(args: argparse.Namespace) -> dict:
    """{dotted key: value} from the ``run`` flags that were given: the named
    flags (dnacd.config.COMMON_OVERRIDES) and each ``--set SECTION.KEY=VALUE``,
    parsed and checked by the schema (ConfigError naming the key)."""
    from dnacd.config import COMMON_OVERRIDES, parse_overrides

    overrides = parse_overrides(getattr(args, "set", None) or ())
    for flag, dotted in COMMON_OVERRIDES.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[dotted] = value
    if getattr(args, "allow_debug", False):
        overrides["control.allow_debug"] = True  # the hidden flag is [control] allow_debug
    return overrides


def resolve_socket(args: argparse.Namespace) -> str:
    """Control socket path: --socket, else config [control] socket_path, else paths rules."""
    from dnacd.service.paths import socket_path

    configured = getattr(args, "socket", None)
    if not configured:
        from dnacd.config import ConfigError, read_section

        # Only [control] is read: a status query works even when another
        # section would stop the daemon.
        try:
            configured = read_section(_config_path(args), "control").socket_path
        except ConfigError as exc:
            raise SystemExit(_fail(Exit.ERROR, str(exc)))
    return socket_path(configured)


def _fail(code: Exit, msg: str) -> int:
    _err(msg)
    return int(code)


def _request(path: str, payload: dict, timeout_s: float = 5.0) -> dict:
    from dnacd.service.ctlsock import request

    return request(path, payload, timeout_s=timeout_s)


def _client(args: argparse.Namespace, payload: dict) -> tuple[int, dict | None]:
    """One request; maps connection failures to exit codes with a message."""
    from dnacd.service.ctlsock import NotRunning

    path = resolve_socket(args)
    try:
        reply = _request(path, payload, timeout_s=args.timeout)
    except NotRunning as exc:
        return _fail(Exit.NOT_RUNNING, str(exc)), None
    except PermissionError:
        return _fail(Exit.ERROR, f"permission denied on {path}: run as the dnacd user or a "
                                 "member of the socket's group"), None
    except (TimeoutError, OSError, ValueError) as exc:
        return _fail(Exit.ERROR, f"control socket {path}: {exc}"), None
    if not reply.get("ok"):
        return _fail(Exit.ERROR, f"daemon refused {payload.get('cmd')}: {reply.get('error')}"), reply
    return int(Exit.OK), reply


# -- run ------------------------------------------------------------------------------------

def cmd_run(args: argparse.Namespace) -> int:
    """The daemon in the foreground until SIGTERM/SIGINT or a stop request."""
    import asyncio

    from dnacd.service.logs import setup_logging
    from dnacd.service.sdnotify import Notifier

    try:
        setup_logging(args.log_level or "info")
    except ValueError as exc:
        return _fail(Exit.USAGE, str(exc))
    import logging

    log = logging.getLogger("dnacd.service.cli")
    from dnacd import config as config_mod

    path = _config_path(args)
    try:
        cfg = config_mod.load_config(path, run_overrides(args))
    except config_mod.ConfigError as exc:
        log.error("invalid configuration: %s", exc)
        return int(Exit.ERROR)
    if cfg.control.allow_debug:
        log.warning("debug control commands enabled (debug_stall): never in flight")
    if not args.log_level:
        setup_logging(cfg.log.level)  # the schema allows only levels setup_logging knows
    from dnacd.service import eventloop
    from dnacd.service.daemon import Daemon

    notifier = Notifier.from_env()
    daemon = Daemon(cfg, notifier=notifier)

    async def main() -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, daemon.request_stop)
        return await daemon.run()

    log.info("dnacd %s starting (config %s)", _version(), path or "embedded default")
    try:
        code = eventloop.run(main)
    except KeyboardInterrupt:
        code = int(Exit.ERROR)
    except Exception:  # noqa: BLE001 - log the crash for the journal, exit non-zero
        log.exception("daemon crashed")
        code = int(Exit.ERROR)
    finally:
        notifier.close()
    return int(code)


def _version() -> str:
    from dnacd import __version__

    return __version__


# -- start ----------------------------------------------------------------------------------

def _run_argv(args: argparse.Namespace) -> list[str]:
    argv = [sys.executable, "-m", "dnacd.service.cli", "run"]
    for flag, value in (("--config", args.config), ("--endpoint", args.endpoint),
                        ("--controller", args.controller), ("--telemetry", args.telemetry),
                        ("--socket", args.socket), ("--log-level", args.log_level)):
        if value:
            argv += [flag, value]
    for item in args.set or ():
        argv += ["--set", item]
    return argv


def _tail(path: str, lines: int = 15) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 16384))
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


def cmd_start(args: argparse.Namespace) -> int:
    """Start ``dnacd run`` detached; wait for READY=1 on a private notify socket.

    The same sd_notify mechanism systemd uses tells us the daemon is ready (link
    up, config valid); we then confirm the control socket answers.
    """
    from dnacd.service.ctlsock import NotRunning

    sock_path = resolve_socket(args)
    try:
        reply = _request(sock_path, {"cmd": "ping"}, timeout_s=2.0)
        return _fail(Exit.ALREADY_RUNNING,
                     f"dnacd is already running (pid {reply.get('pid')}) on {sock_path}")
    except NotRunning:
        pass
    except (OSError, ValueError) as exc:
        return _fail(Exit.ERROR, f"control socket {sock_path}: {exc}")
    log_path = args.log_file or os.path.join(os.path.dirname(sock_path), "dnacd.log")
    notify_dir = tempfile.mkdtemp(prefix="dnacd-start-")
    notify_path = os.path.join(notify_dir, "notify")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(notify_path)
    env = dict(os.environ)
    env["NOTIFY_SOCKET"] = notify_path
    env["DNACD_NOTIFY_READY_ONLY"] = "1"  # the socket goes away once we saw READY=1
    for var in ("WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM", "LISTEN_FDS", "LISTEN_PID"):
        env.pop(var, None)
    argv = _run_argv(args)
    if not args.socket:
        argv += ["--socket", sock_path]  # child and we agree on the socket for sure
    try:
        with open(log_path, "ab") as log_fh:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log_fh, stderr=log_fh,
                                    env=env, start_new_session=True, close_fds=True)
        ready = _wait_ready(notify, proc, args.timeout)
    finally:
        notify.close()
        try:
            os.unlink(notify_path)
            os.rmdir(notify_dir)
        except OSError:
            pass
    if ready is not True:
        if proc.poll() is None:  # alive but not ready in time: do not leave it half up
            proc.terminate()
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        why = (f"exited with code {proc.returncode}" if ready is False
               else f"was not ready within {args.timeout:g} s (stopped it, exit code {proc.returncode})")
        tail = _tail(log_path)
        _err(f"dnacd failed to start: it {why}; log: {log_path}")
        if tail:
            print(tail, file=sys.stderr)
        return int(Exit.START_FAILED)
    deadline = time.monotonic() + 5.0
    while True:  # READY=1 may precede the socket by a moment
        try:
            _request(sock_path, {"cmd": "ping"}, timeout_s=2.0)
            break
        except (OSError, ValueError):
            if time.monotonic() > deadline or proc.poll() is not None:
                _err(f"dnacd reported ready but its control socket {sock_path} does not answer; "
                     f"log: {log_path}")
                return int(Exit.START_FAILED)
            time.sleep(0.05)
    print(f"dnacd started (pid {proc.pid}); socket {sock_path}; log {log_path}")
    return int(Exit.OK)


def _wait_ready(notify: socket.socket, proc: subprocess.Popen, timeout_s: float) -> bool | None:
    """True on READY=1, False if the process exited, None on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        notify.settimeout(min(0.2, remaining))
        try:
            data = notify.recv(4096)
        except socket.timeout:
            if proc.poll() is not None:
                return False
            continue
        if b"READY=1" in data.split(b"\n"):
            return True


# -- stop / status / cut / resume -------------------------------------------------------------

def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie child of ours counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def cmd_stop(args: argparse.Namespace) -> int:
    """Graceful stop: the daemon sends zero offsets, closes the link and exits 0."""
    code, reply = _client(args, {"cmd": "ping"})
    if code:
        return code
    pid = int(reply.get("pid", 0))
    code, _ = _client(args, {"cmd": "stop"})
    if code:
        return code
    deadline = time.monotonic() + args.timeout
    while pid and _pid_alive(pid):
        if time.monotonic() > deadline:
            return _fail(Exit.ERROR, f"dnacd (pid {pid}) did not exit within {args.timeout:g} s")
        time.sleep(0.05)
    print(f"dnacd stopped (pid {pid})")
    return int(Exit.OK)


def cmd_status(args: argparse.Namespace) -> int:
    code, reply = _client(args, {"cmd": "status"})
    if code:
        return code
    status = reply.get("status", {})
    if args.json:
        print(json.dumps(status, indent=2, sort_keys=True))
    else:
        print(format_status(status))
    return int(Exit.OK)


def _num(value: Any, fmt: str = "{:.1f}", missing: str = "-") -> str:
    if value is None:
        return missing
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def format_status(st: dict) -> str:
    """The human summary of a status document (missing keys shown as '-')."""
    wd = st.get("watchdog") or {}
    link = st.get("link") or {}
    loop = st.get("loop") or {}
    lat = loop.get("latency_us") or {}
    tr = st.get("trainer") or {}
    cuts = wd.get("cuts") or {}
    lines = [
        f"state:       {st.get('state', '-')}   uptime {_num(st.get('uptime_s'), '{:.0f}')} s   "
        f"controller {st.get('controller', '-')}",
        f"watchdog:    {wd.get('state', '-')}   authority {_num(wd.get('authority'), '{:.2f}')}   "
        f"last cut {wd.get('last_cut_reason') or 'none'}"
        + (f" ({wd['operator_note']})" if wd.get("operator_note") else "")
        + (f"   cuts {', '.join(f'{k}={v}' for k, v in sorted(cuts.items()))}" if cuts else ""),
    ]
    # The back-off (docs/watchdog.md): latched off until `dnacd resume`, or when it re-engages.
    backoff = wd.get("backoff") or {}
    if wd.get("latched"):
        lines.append(f"             LATCHED OFF after {backoff.get(wd['latched'], '-')} {wd['latched']} cuts: "
                     "`dnacd resume` to allow re-engagement")
    elif backoff or wd.get("reengage_in_s") is not None:
        lines.append("             "
                     + (f"back-off {', '.join(f'{k}={v}' for k, v in sorted(backoff.items()))}   " if backoff else "")
                     + f"hold {_num(wd.get('hold_s'), '{:g}')} s"
                     + (f"   re-engages in {wd['reengage_in_s']:g} s (FCU)" if wd.get("reengage_in_s") is not None
                        else ""))
    lines += [
        f"link:        {link.get('endpoint', '-')}   "
        f"{'connected' if link.get('connected') else 'NOT connected'}   "
        f"crc errors {_num(link.get('crc_errors'), '{}')}   "
        f"foreign frames {_num(link.get('foreign_frames'), '{}')}   "
        f"signing rejected {_num(link.get('signing_rejected'), '{}')}   "
        f"reconnects {_num(link.get('reconnects'), '{}')}",
    ]
    veh = st.get("vehicle") or {}
    fm = veh.get("fcu_mode")
    if fm:  # the autopilot's own report of who flies (ROSflight)
        lines.append("fcu mode:    " + ("status refused: who flies is unknown" if not fm.get("known") else
                                       f"pilot override {'YES' if fm.get('pilot_override') else 'no'}   "
                                       f"offboard {'yes' if fm.get('offboard') else 'NO'}   "
                                       f"angle mode {'yes' if fm.get('angle_mode') else 'NO'}   "
                                       f"failsafe {'YES' if fm.get('failsafe') else 'no'}"))
    rej = link.get("rejected") or {}
    if rej or link.get("catch_all"):
        lines.append(f"refused:     {', '.join(f'{k}={v}' for k, v in sorted(rej.items())) or 'none'}   "
                     f"catch-all {_num(link.get('catch_all'), '{}')}")
    msgs = link.get("messages") or {}
    if msgs:
        width = max(len(n) for n in msgs)
        lines.append(f"  {'message'.ljust(width)}  {'rate Hz':>8}  {'count':>9}  {'drops':>7}")
        for name in sorted(msgs):
            m = msgs[name] or {}
            lines.append(f"  {name.ljust(width)}  {_num(m.get('rate_hz')):>8}  "
                         f"{_num(m.get('count'), '{}'):>9}  {_num(m.get('drops'), '{}'):>7}")
    lines += [
        f"loop:        steps {_num(loop.get('steps'), '{}')}   latency p50 "
        f"{_num(lat.get('p50'), '{:.0f}')} us  p99 {_num(lat.get('p99'), '{:.0f}')} us  "
        f"max {_num(lat.get('max'), '{:.0f}')} us   overruns {_num(loop.get('overruns'), '{}')}",
        f"trainer:     cycles {_num(tr.get('cycles'), '{}')}   last loss "
        f"{_num(tr.get('last_loss'), '{:.4g}')}   alive {tr.get('alive', '-')}",
        f"offsets:     sent {_num(st.get('offsets_sent'), '{}')}   zero offsets sent "
        f"{_num(st.get('zero_offsets_sent'), '{}')}",
    ]
    kn = st.get("kernels")
    if kn:
        lines.append(f"kernels:     {kn.get('path', '-')} ({kn.get('reason', '-')})")
    fr = (st.get("link") or {}).get("framing")
    if fr:
        lines.append(f"framing:     {fr.get('path', '-')} ({fr.get('reason', '-')})")
    mem, wts, bb = st.get("memory"), st.get("weights"), st.get("blackbox")
    if mem or wts or bb:
        parts = []
        if mem:
            parts.append(f"memory {'locked' if mem.get('locked') else 'not locked'} (mlock {mem.get('mlock')})")
        if wts:
            parts.append(f"weights {wts.get('rule')} ({'restored' if wts.get('restored') else 'initial'}, "
                         f"flights {wts.get('flights')})")
        if bb:
            parts.append(f"blackbox {bb.get('records')} records, dropped {bb.get('dropped')}")
        lines.append("runtime:     " + "   ".join(parts))
    return "\n".join(lines)


def cmd_cut(args: argparse.Namespace) -> int:
    code, _ = _client(args, {"cmd": "cut", "reason": args.reason})
    if code:
        return code
    print(f"augmentation cut ({args.reason})")
    return int(Exit.OK)


def cmd_resume(args: argparse.Namespace) -> int:
    code, _ = _client(args, {"cmd": "resume"})
    if code:
        return code
    print("operator cut released (the watchdog ramps the authority back up if all is well)")
    return int(Exit.OK)


def cmd_probe(args: argparse.Namespace) -> int:
    from dnacd.extras import require

    require("probe", "dnacd probe")  # before probe.py, which imports MAVSDK
    from dnacd.service import probe

    return probe.main(args)


# -- parser ---------------------------------------------------------------------------------

def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="PATH",
                   help=f"config file (default {SYSTEM_CONFIG} if it exists, else the embedded config.toml)")


def _add_socket(p: argparse.ArgumentParser, timeout: float = 5.0) -> None:
    _add_config(p)
    p.add_argument("--socket", metavar="PATH", help="control socket (default: from the config)")
    p.add_argument("--timeout", type=float, default=timeout, metavar="S",
                   help=f"seconds to wait for the daemon (default {timeout:g})")


def _add_run_flags(p: argparse.ArgumentParser) -> None:
    _add_config(p)
    p.add_argument("--endpoint", metavar="EP",
                   help="MAVLink link: udpin:HOST:PORT | udpout:HOST:PORT | serial:DEVICE:BAUD")
    p.add_argument("--controller", metavar="NAME", help="controller: none, mrac, dmrac, dnac, ...")
    p.add_argument("--telemetry", metavar="MODE", help="telemetry mode: off|spawn|connect|serve|save")
    p.add_argument("--socket", metavar="PATH", help="control socket path")
    p.add_argument("--log-level", metavar="LEVEL", help="debug|info|warning|error|critical")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="any other config key, e.g. watchdog.hold_s=0.5 or controller.dnac.gamma_w=30 "
                        "(repeatable; docs/config.md)")


def available_extras() -> dict[str, tuple[str, str]]:
    """The EXTRA_COMMANDS whose module exists (found without importing it)."""
    out = {}
    for name, (module, help_text) in EXTRA_COMMANDS.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if found:
            out[name] = (module, help_text)
    return out


def build_parser(load_extra: str | None = None) -> argparse.ArgumentParser:
    """The full parser; ``load_extra`` names the one extra module to import."""
    parser = argparse.ArgumentParser(
        prog="dnacd", description="DNAC attitude augmentation daemon for MAVLink autopilots.",
        epilog="exit codes: 0 ok, 1 error, 2 usage, 3 not running, 4 failed to start, "
               "5 already running, 6 probe verdict: cannot run")
    parser.add_argument("--version", action="version", version=f"dnacd {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("run", help="run the daemon in the foreground (what systemd runs)")
    _add_run_flags(p)
    p.add_argument("--allow-debug", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("start", help="start the daemon in the background, return once ready")
    _add_run_flags(p)
    p.add_argument("--log-file", metavar="PATH",
                   help="where the daemon's stderr goes (default: dnacd.log beside the socket)")
    p.add_argument("--timeout", type=float, default=READY_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for READY (default {READY_TIMEOUT_S:g})")
    p.set_defaults(func=cmd_start)

    p = sub.add_parser("stop", help="stop the daemon gracefully (zero offsets, link closed)")
    _add_socket(p, timeout=15.0)
    p.set_defaults(func=cmd_stop)

    p = sub.add_parser("status", help="show the daemon's state")
    _add_socket(p)
    p.add_argument("--json", action="store_true", help="the full status document as JSON")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("cut", help="operator cut: take the augmentation away now")
    _add_socket(p)
    p.add_argument("--reason", default="operator", help="recorded as the cut reason")
    p.set_defaults(func=cmd_cut)

    p = sub.add_parser("resume", help="release the operator cut")
    _add_socket(p)
    p.set_defaults(func=cmd_resume)

    p = sub.add_parser("probe", help="pre-flight check of a vehicle through MAVSDK")
    _add_probe_arguments(p)
    p.set_defaults(func=cmd_probe)

    for name, (module, help_text) in available_extras().items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(func=None, load_error=None)
        if name == load_extra:
            try:
                mod = importlib.import_module(module)
                add, run = mod.add_arguments, mod.main
            except (ImportError, AttributeError) as exc:
                # A half-installed or unfinished module must not break the CLI.
                p.set_defaults(load_error=f"{module} cannot be used ({type(exc).__name__}: {exc}); "
                                          "it must define add_arguments(parser) and main(args)")
                p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            else:
                add(p)
                p.set_defaults(func=run)
    return parser


def _add_probe_arguments(p: argparse.ArgumentParser) -> None:
    # Defined here (not in probe.py) so that `dnacd probe --help` does not load MAVSDK.
    p.add_argument("endpoint", metavar="ENDPOINT",
                   help="udpin:HOST:PORT | udpout:HOST:PORT | serial:DEVICE:BAUD")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="seconds to measure stream rates after requesting them (default 3)")
    p.add_argument("--connect-timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the vehicle's first heartbeat (default 5)")
    p.add_argument("--rate", type=float, default=250.0, metavar="HZ",
                   help="rate to request for ATTITUDE, ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET "
                        "(default 250)")
    p.add_argument("--min-rate", type=float, default=100.0, metavar="HZ",
                   help="lowest rate of those streams dnacd can run on (default 100)")
    p.add_argument("--no-request", action="store_true",
                   help="only listen; do not send SET_MESSAGE_INTERVAL")
    p.add_argument("--json", action="store_true", help="the report as JSON")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    extra = first if first in EXTRA_COMMANDS else None
    parser = build_parser(load_extra=extra)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help/--version, 2 for usage errors
        return int(exc.code or 0)
    if args.func is None:
        return _fail(Exit.ERROR, getattr(args, "load_error", None)
                     or f"subcommand {args.command} could not be loaded")
    from dnacd.extras import MissingExtra

    try:
        return int(args.func(args))
    except MissingExtra as exc:  # a feature whose extra is not installed: say which, no traceback
        return _fail(Exit.ERROR, str(exc))
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:
        return int(Exit.ERROR)
    except BrokenPipeError:
        return int(Exit.OK)


if __name__ == "__main__":
    sys.exit(main())
