"""Fuzzing dnacd's MAVLink receive path: ``dnacd fuzz --frames N``.

Three pieces, each usable alone:

- :class:`VehicleStream`: valid frames of a fake autopilot (system 1,
  component 1): HEARTBEAT (armed), ATTITUDE_TARGET, ACTUATOR_CONTROL_TARGET,
  ATTITUDE, on an FCU clock advancing 4 ms per tick.
- :class:`Mutator`: hostile frames from a seeded RNG: random bytes, bit
  flips / byte edits of valid frames, truncated, oversized (payload length
  lies, trailing garbage), wrong CRC, wrong signature (signed with another
  key, or signature bytes flipped), foreign system/component ids, and
  well-formed frames whose fields are hostile (NaN, +-Inf, huge angles,
  clock jumps back and forward, zero/non-unit quaternions).
- :class:`ReceivePath`: the daemon's real receive path in-process
  (``Pipeline.on_data``: codec -> state -> watchdog -> controller -> offset
  encoder) with a capturing transport; every sent offset is decoded and
  checked against the authority limit; exceptions that escape it, or that
  it had to swallow and log (``decode failed`` / ``handling X failed``),
  are counted. Used by the property tests (tests/reliability/test_fuzz_*.py).

The command runs a real daemon process (``python -m dnacd run``, udpin on
127.0.0.1) and is itself the vehicle: it sends the valid stream with
mutated frames mixed in over UDP, decodes every offset the daemon sends
back, and at the end reads the daemon's status and its log. Its last line:

``FUZZ RESULT frames=N exceptions_escaped=E offsets_beyond_limit=B``

(targets: E = 0, B = 0). Exit 0 when both are 0 and the daemon is still up.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import random
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from dnacd.tools.launch import start_udpin_daemon
from dnacd.link.codec import FrameSink

PERIOD_MS = 4
_FOREIGN_KEY = bytes(range(32))


class VehicleStream:
    """Valid autopilot frames. ``tick()`` returns the frames of one control
    tick (target, torque, attitude; a HEARTBEAT every 250 ticks), FCU time
    advancing PERIOD_MS per tick. ``key``: sign frames with this 32-byte key."""

    def __init__(self, seed: int = 0, key: bytes | None = None, system: int = 1, component: int = 1) -> None:
        self._sink = FrameSink()
        self.mav = mav.MAVLink(self._sink, srcSystem=system, srcComponent=component)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.rng = random.Random(seed)
        self.t_ms = 1000
        self.n = 0

    def pack(self, msg) -> bytes:
        self.mav.send(msg)
        return self._sink.buf

    def heartbeat(self, armed: bool = True) -> bytes:
        mode = mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return self.pack(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                                       mode, 0, mav.MAV_STATE_ACTIVE, 3))

    def tick(self) -> list[bytes]:
        r = self.rng
        self.t_ms += PERIOD_MS
        t = self.t_ms
        roll, pitch = r.uniform(-0.2, 0.2), r.uniform(-0.2, 0.2)
        out = []
        if self.n % 250 == 0:
            out.append(self.heartbeat())
        self.n += 1
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        out.append(self.pack(mav.MAVLink_attitude_target_message(t, 0, [cr, sr, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)))
        ctl = [r.uniform(-0.3, 0.3), r.uniform(-0.3, 0.3), 0.0, 0.5, 0, 0, 0, 0]
        out.append(self.pack(mav.MAVLink_actuator_control_target_message(t * 1000, 0, ctl)))
        out.append(self.pack(mav.MAVLink_attitude_message(t, roll, pitch, 0.0, r.uniform(-1, 1),
                                                          r.uniform(-1, 1), 0.0)))
        return out


_HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 7.0, -7.0, 1e-45, 0.0, 4.0, 1.6)


class Mutator:
    """Hostile frames (see the module docstring); ``frame()`` returns one,
    ``kinds`` names the strategies, ``counts`` how often each was used."""

    kinds = ("random", "flip", "truncate", "oversize", "bad_crc", "bad_signature", "foreign",
             "hostile_fields", "splice")

    def __init__(self, stream: VehicleStream, seed: int = 0) -> None:
        self.s = stream
        self.rng = random.Random(seed ^ 0x5EED)
        self.counts = {k: 0 for k in self.kinds}
        self._alien = VehicleStream(seed + 1, system=2, component=1)
        self._forger = VehicleStream(seed + 2, key=_FOREIGN_KEY)

    def _valid(self) -> bytes:
        return self.rng.choice(self.s.tick()[-3:])

    def frame(self) -> bytes:
        k = self.rng.choice(self.kinds)
        self.counts[k] += 1
        return getattr(self, "_" + k)()

    def _random(self) -> bytes:
        r = self.rng
        n = r.choice((1, 2, 10, 12, 40, 280, 300))
        b = bytearray(r.randbytes(n))
        if b and r.random() < 0.5:
            b[0] = r.choice((0xFD, 0xFE))  # looks like a frame start
        return bytes(b)

    def _flip(self) -> bytes:
        b = bytearray(self._valid())
        for _ in range(self.rng.randint(1, 4)):
            i = self.rng.randrange(len(b))
            b[i] ^= 1 << self.rng.randrange(8) if self.rng.random() < 0.5 else self.rng.randrange(1, 256)
        return bytes(b)

    def _truncate(self) -> bytes:
        b = self._valid()
        return b[:self.rng.randrange(1, len(b))]

    def _oversize(self) -> bytes:
        b = bytearray(self._valid())
        if self.rng.random() < 0.5:
            b[1] = 255  # payload length lies
        return bytes(b) + self.rng.randbytes(self.rng.randint(1, 300))

    def _bad_crc(self) -> bytes:
        b = bytearray(self._valid())
        b[-1] ^= self.rng.randrange(1, 256)
        return bytes(b)

    def _bad_signature(self) -> bytes:
        f = self.rng.choice(self._forger.tick()[-3:])  # signed with a key that is not ours
        if self.rng.random() < 0.5:
            b = bytearray(f)
            b[-1 - self.rng.randrange(6)] ^= self.rng.randrange(1, 256)
            f = bytes(b)
        return f

    def _foreign(self) -> bytes:
        return self.rng.choice(self._alien.tick())

    def _hostile_fields(self) -> bytes:
        r = self.rng
        s = self.s
        v = lambda: r.choice(_HOSTILE_FLOATS) if r.random() < 0.7 else r.uniform(-10, 10)  # noqa: E731
        t = max(0, s.t_ms + r.choice((0, -4, -600, -1_000_000, 4, 1_000_000, 2**31)))
        t &= 0xFFFFFFFF
        which = r.randrange(4)
        if which == 0:
            m = mav.MAVLink_attitude_message(t, v(), v(), v(), v(), v(), v())
        elif which == 1:
            m = mav.MAVLink_attitude_target_message(t, r.choice((0, 7, 0x80, 0xFF)), [v(), v(), v(), v()],
                                                    v(), v(), v(), v())
        elif which == 2:
            m = mav.MAVLink_actuator_control_target_message(t * 1000, r.choice((0, 0, 1, 255)),
                                                            [v() for _ in range(8)])
        else:
            m = mav.MAVLink_heartbeat_message(r.randrange(256), r.randrange(256), r.randrange(256),
                                              r.randrange(2**32), r.randrange(256), 3)
        try:
            return s.pack(m)
        except (struct.error, OverflowError):
            return self._random()

    def _splice(self) -> bytes:
        a, b = self._valid(), self._valid()
        return a[:self.rng.randrange(1, len(a))] + b


class _Capture:
    """A transport that keeps what the daemon sends."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.up = True

    def send(self, data: bytes) -> None:
        self.sent.append(bytes(data))

    def check(self) -> None:
        pass

    def close(self) -> None:
        self.up = False


class _ExcCounter(logging.Handler):
    """Counts log records that carry an exception (swallowed by a catch-all)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.exc_info:
            self.records.append(self.format(record))


class ReceivePath:
    """The daemon's receive path in-process (no socket, no event loop needed:
    :class:`dnacd.service.pipeline.Pipeline`, the daemon's transport callback, runs synchronously).

    overrides: dnacd.config dotted keys (e.g. ``{"link.signing_key_file": ...}``).
    After ``feed(data)``: ``offsets`` (every (c0, c1) sent), ``beyond`` (how
    many exceeded the limit or were not finite), ``escaped`` (exceptions
    raised out of on_data or logged by its catch-alls).
    """

    def __init__(self, overrides: dict | None = None, controller: str = "dnac_outer") -> None:
        from dnacd.config import load_config
        from dnacd.core.core import DaemonCore
        from dnacd.link.stats import LinkStats
        from dnacd.service.daemon import build_controller, build_messages
        from dnacd.service.pipeline import Pipeline

        ov = {"controller.name": controller, "watchdog.hold_s": 0.0, "watchdog.ramp_s": 0.0}
        ov.update(overrides or {})
        self.cfg = load_config(None, ov)
        self.core = DaemonCore(self.cfg, build_controller(self.cfg))
        self.tx = _Capture()
        # datagram=True: as the daemon's UDP link
        self.stats = LinkStats()
        messages = build_messages(self.cfg, self.stats, datagram=True, periods_ms=self.core.period_ms)
        self.pipeline = Pipeline(messages, self.core, self.tx.send)
        self.limit = self.core.authority_limit
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        self.offsets: list[tuple[float, float]] = []
        self.beyond = 0
        self.escaped = 0
        self.errors: list[str] = []
        self._exc = _ExcCounter()
        logging.getLogger("dnacd").addHandler(self._exc)

    def feed(self, data: bytes) -> None:
        try:
            self.pipeline.on_data(data, time.perf_counter_ns())
            self.pipeline.tick(time.monotonic())
        except Exception as e:  # escaped the receive path
            self.escaped += 1
            self.errors.append(repr(e))
        if self._exc.records:
            self.escaped += len(self._exc.records)
            self.errors += self._exc.records
            self._exc.records.clear()
        self._collect()

    def _collect(self) -> None:
        for b in self.tx.sent:
            for m in self._rx.parse_buffer(b) or []:
                if m.get_msgId() == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                    c0, c1 = m.controls[0], m.controls[1]
                    self.offsets.append((c0, c1))
                    if not (abs(c0) <= self.limit * (1 + 1e-6) and abs(c1) <= self.limit * (1 + 1e-6)):
                        self.beyond += 1
                    if any(v != 0.0 for v in m.controls[2:]):
                        self.beyond += 1
        self.tx.sent.clear()

    def close(self) -> None:
        logging.getLogger("dnacd").removeHandler(self._exc)
        self.core.controller.close()


# -- the command ------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=float, default=100_000, help="hostile frames to send (1e6 allowed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", default="dnac_outer", help="controller of the fuzzed daemon")
    p.add_argument("--ratio", type=float, default=1.0,
                   help="hostile frames per valid control tick (default 1)")
    p.add_argument("--report-every", type=float, default=100_000, help="progress line every N frames (stderr)")
    p.add_argument("--keep", metavar="DIR", help="keep the daemon's config and log in DIR")


def _status(sock: str) -> dict:
    from dnacd.service.ctlsock import request
    r = request(sock, {"cmd": "status"}, timeout_s=10.0)
    return r["status"]


def main(args) -> int:
    n_frames = int(args.frames)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="dnacd-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    sock = str(work / "dnacd.sock")
    cfg = work / "fuzz.toml"
    cfg.write_text(
        f'[link]\nendpoint = "udpin:127.0.0.1:0"\n[controller]\nname = "{args.controller}"\n'
        f'[watchdog]\nhold_s = 0.05\nramp_s = 0.05\n[control]\nsocket_path = "{sock}"\n'
        '[log]\nlevel = "warning"\n')
    log_path = work / "daemon.log"
    try:
        proc, dest = start_udpin_daemon(cfg, log_path)
    except RuntimeError as e:
        print(f"fuzz: {e}", file=sys.stderr)
        return 1
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.setblocking(False)
    stream = VehicleStream(args.seed)
    mut = Mutator(stream, args.seed)
    rx = mav.MAVLink(None)
    rx.robust_parsing = True
    limit = None
    offsets = beyond = nonzero = 0
    sent_bytes = 0

    def drain() -> None:
        nonlocal offsets, beyond, nonzero
        while True:
            try:
                data = s.recv(65536)
            except BlockingIOError:
                return
            for m in rx.parse_buffer(data) or []:
                if m.get_msgId() == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                    offsets += 1
                    c = m.controls
                    if c[0] != 0.0 or c[1] != 0.0:
                        nonzero += 1
                    if not (abs(c[0]) <= limit * (1 + 1e-6) and abs(c[1]) <= limit * (1 + 1e-6)) \
                            or any(v != 0.0 for v in c[2:]):
                        beyond += 1

    # The control socket comes up after the link; wait for it, read the limit.
    t_end = time.monotonic() + 60
    while True:
        try:
            st = _status(sock)
            break
        except Exception:
            if time.monotonic() > t_end or proc.poll() is not None:
                print(f"fuzz: no control socket: {log_path.read_text()[-2000:]}", file=sys.stderr)
                proc.kill()
                return 1
            time.sleep(0.05)
    from dnacd.config import load_config
    limit = float(load_config(cfg).controller.authority)
    t0 = time.monotonic()
    tried = 0
    ticks = 0
    acc = 0.0
    next_report = args.report_every
    while tried < n_frames:
        frames = stream.tick()
        ticks += 1
        acc += args.ratio
        while acc >= 1.0 and tried < n_frames:
            acc -= 1.0
            # A hostile frame alone in its datagram, or glued to valid ones.
            f = mut.frame()
            if mut.rng.random() < 0.5:
                frames.insert(mut.rng.randrange(len(frames) + 1), f)
            else:
                s.sendto(f, dest)
                sent_bytes += len(f)
            tried += 1
        data = b"".join(frames)
        s.sendto(data, dest)
        sent_bytes += len(data)
        if ticks % 32 == 0:
            drain()
            # Pace on what the daemon has read, so the kernel never drops a
            # datagram for want of buffer (frames tried = frames it parsed).
            t_wait = time.monotonic() + 2.0
            while True:
                st = _status(sock)
                if st["link"]["bytes_in"] >= sent_bytes or time.monotonic() > t_wait:
                    break
                time.sleep(0.0005)
            if proc.poll() is not None:
                break
        if tried >= next_report:
            next_report += args.report_every
            el = time.monotonic() - t0
            print(f"fuzz: {tried} frames in {el:.1f} s ({tried / el:.0f}/s), offsets {offsets}, "
                  f"beyond {beyond}", file=sys.stderr, flush=True)
    time.sleep(0.3)
    drain()
    elapsed = time.monotonic() - t0
    alive = proc.poll() is None
    st = _status(sock) if alive else {}
    if alive:
        from dnacd.service.ctlsock import request
        request(sock, {"cmd": "stop"}, timeout_s=10.0)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    log_text = log_path.read_text()
    escaped = log_text.count("Traceback") + (0 if alive else 1)
    link = st.get("link", {})
    info = {"frames": tried, "valid_ticks": ticks, "wall_s": round(elapsed, 1),
            "frames_per_s": round(tried / elapsed) if elapsed else None, "daemon_alive": alive,
            "daemon_rc": proc.returncode, "offsets_received": offsets, "nonzero_offsets": nonzero,
            "bytes_sent": sent_bytes, "daemon_bytes_in": link.get("bytes_in"),
            "bytes_lost": sent_bytes - (link.get("bytes_in") or 0),
            "crc_errors": link.get("crc_errors"), "bad_frames": link.get("bad_frames"),
            "foreign_frames": link.get("foreign_frames"), "signing_rejected": link.get("signing_rejected"),
            "steps": st.get("loop", {}).get("steps"), "cuts": st.get("watchdog", {}).get("cuts"),
            "vehicle": st.get("vehicle"), "mutations": mut.counts, "limit": limit,
            "log": str(log_path)}
    print("FUZZ DETAIL " + json.dumps(info), flush=True)
    print(f"FUZZ RESULT frames={tried} exceptions_escaped={escaped} offsets_beyond_limit={beyond}",
          flush=True)
    if not args.keep and alive and escaped == 0:
        for p in (cfg, log_path):
            try:
                os.unlink(p)
            except OSError:
                pass
        try:
            os.rmdir(work)
        except OSError:
            pass
    return 0 if (escaped == 0 and beyond == 0 and alive) else 1
