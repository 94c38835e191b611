"""The companion link model: when a frame crosses the link, and when an offset lands.

Pure (no I/O, no wall clock unless the live compute is chosen): the vehicle
links (sim_link.server, sim_link.backend_rosflight) hand every frame they send
or receive to a :class:`LinkModel` and get back the sim time [s] at which it
arrives at the other end. Times are sim seconds; sizes are the frames' actual
bytes.

One sample's chain (docs/sim_link_link.md, "Link model"):

1. the FCU's frames of tick k go on the uplink wire at t_k in the order they
   are sent, behind whatever is still queued from earlier ticks
   (:meth:`LinkModel.fcu_send`); the sample frame (ATTITUDE on sim_link's
   autopilot, CONTROL_REPORT on ROSflight) has crossed at ``a_k``;
2. the companion steps: it sends its answer at ``a_k + c_k``, c_k drawn from
   the compute model (:meth:`LinkModel.companion_send`);
3. the answer crosses the downlink wire, behind the companion's earlier frames:
   it arrives at ``r_k``;
4. the FCU applies it at its first control step at or after ``r_k`` (sim_link's
   autopilot: the tick at or after r_k; ROSflight reads it after its control
   step, so the step after: the backends do this part).

Transports (``--link-model``):

- ``ideal``: arrival = send time, no compute: today's contract, for comparison;
- ``serial[:BAUD]``: UART 8N1, 10 bits per byte at BAUD (default 921600), one
  FIFO per direction;
- ``usb``: USB CDC-ACM at full speed: bytes written go in the first 1 ms USB
  frame that starts at or after the write and are delivered at that frame's
  end, at most 1216 B per frame per direction (19 bulk packets of 64 B, the
  full-speed bulk maximum per frame);
- ``udp:LAT_MS:JITTER_MS``: one-way latency plus a seeded uniform jitter in
  [0, JITTER_MS] per frame, no queueing (the network is taken as much faster
  than the streams).

Options after the transport, comma-separated:
``companion=NAME`` (a class of :data:`COMPANIONS`, its ``slowdown`` scales the
recorded step time), ``compute=recorded|live|none|US`` (the recorded
distribution, default; the daemon's wall-clock time from sample sent to answer
received, opt-in; zero; or a fixed step [us]), ``added_ms=MS`` (a fixed
one-way delay [ms] added to every frame in both directions after its wire
time, e.g. an adapter's latency timer or a radio hop: the delay sweep's
added delay; not with ``ideal``), ``record=PATH`` (compute=recorded only: fly
this ``dnacd bench latency --record`` file instead of the companion class's
recording, still scaled by the class's slowdown; a name in linkdata/ or a
path without commas; the default stays the class's).

The FCU's transmit buffer is bounded (:data:`FCU_TX_BUFFER_BYTES`): a frame
that finds that many bytes still queued ahead of it is dropped, as a UART
driver drops when its ring is full (counted: ``tx_dropped_buffer``).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

BITS_PER_BYTE = 10  # UART 8N1: start bit + 8 data bits + stop bit
DEFAULT_BAUD = 921600
USB_FRAME_S = 1e-3  # USB full-speed frame [s]
USB_FRAME_BYTES = 19 * 64  # full-speed bulk: at most 19 packets of 64 B per frame [B]
# The FCU's serial/USB transmit ring [B] (an assumption of the model, not a
# measured figure: PX4's and ROSflight's drivers use rings of a few KB).
FCU_TX_BUFFER_BYTES = 4096
DEFAULT_SPEC = "serial:921600,companion=dev,compute=recorded"
DATA_DIR = Path(__file__).parent / "linkdata"

# Companion classes: the step-time recording each one scales and its slowdown
# against the recording machine. Each factor's source is in its note and in
# docs/sim_link_link.md ("Companion classes"): estimates, not measurements on
# that board.
# sysbench 1.0.20 `sysbench cpu --threads=1 --time=10 run` (prime limit 10000),
# events/s: the recording machine 3354.59 (measured, docs/sim_link_link.md);
# Raspberry Pi 4 (1.8 GHz) 812 and Pi 5 (2.4 GHz) 1847 (published: zbotic.in,
# "Raspberry Pi 5 benchmarks: real performance numbers vs Pi 4", 64-bit Pi OS).
SYSBENCH_EVENTS_S = {"dev": 3354.59, "rpi4": 812.0, "rpi5": 1847.0}
COMPANIONS: dict[str, dict] = {
    "dev": {"record": "companion_dev.json", "slowdown": 1.0,
            "note": "the machine the recording was made on (1.0 by definition)"},
    "rpi5": {"record": "companion_dev.json",
             "slowdown": round(SYSBENCH_EVENTS_S["dev"] / SYSBENCH_EVENTS_S["rpi5"], 2),
             "note": "Raspberry Pi 5: single-thread sysbench ratio, an ESTIMATE (not measured on a Pi)"},
    "rpi4": {"record": "companion_dev.json",
             "slowdown": round(SYSBENCH_EVENTS_S["dev"] / SYSBENCH_EVENTS_S["rpi4"], 2),
             "note": "Raspberry Pi 4: single-thread sysbench ratio, an ESTIMATE (not measured on a Pi)"},
}


EPS_S = 1e-9  # [s] time tolerance: sim times are sums of floats


def due(arrival_s: float, step_s: float, reads_after_control: bool = False) -> bool:
    """Whether a frame that arrived at the FCU at arrival_s [s] acts at the
    control step of step_s [s]: at or after its arrival (sim_link's autopilot
    reads its input when the tick starts), or strictly after it
    (``reads_after_control``: ROSflight reads its serial input in its main
    loop after the control step, so a frame arriving with a step waits for the next)."""
    if reads_after_control:
        return arrival_s < step_s - EPS_S
    return arrival_s <= step_s + EPS_S


def landing_step(arrival_s: float, period_s: float, reads_after_control: bool = False) -> int:
    """The index k of the first control step (at t_k = k period_s) where a
    frame arriving at arrival_s acts (the smallest k with due(...))."""
    k = max(0, math.floor(arrival_s / period_s) - 1)
    while not due(arrival_s, k * period_s, reads_after_control):
        k += 1
    return k


class LinkModelError(ValueError):
    """A bad --link-model spec (the message names the part and what is allowed)."""


# ------------------------------------------------------------------ wires

class IdealWire:
    """No delay: a frame arrives when it is sent."""

    queued_bytes = 0

    def arrival(self, t_s: float, nbytes: int) -> float:
        return t_s

    def solo(self, t_s: float, nbytes: int) -> float:
        return t_s

    def backlog_bytes(self, t_s: float) -> int:
        return 0


class _QueuedWire:
    """A wire whose frames queue: ``_q`` holds (arrival [s], bytes) in send order."""

    def backlog_bytes(self, t_s: float) -> int:
        """Bytes queued and not yet across at t_s (a frame partly across counts whole)."""
        q = self._q
        i = 0
        while i < len(q) and q[i][0] <= t_s:
            i += 1
        del q[:i]
        return sum(n for _, n in q)


class SerialWire(_QueuedWire):
    """One direction of a UART: frames cross one after the other at ``baud``
    (10 bits per byte); a frame sent while the wire is busy waits for it."""

    def __init__(self, baud: float) -> None:
        if not (baud > 0 and math.isfinite(baud)):
            raise LinkModelError(f"serial baud {baud!r}: must be a positive number [bit/s]")
        self.baud = float(baud)
        self.free_at = 0.0  # sim time the last queued byte has crossed [s]
        self._q: list = []  # (end_s, nbytes) still on the wire, for the backlog

    def serialization_s(self, nbytes: int) -> float:
        """Time one frame of nbytes occupies the wire [s]."""
        return nbytes * BITS_PER_BYTE / self.baud

    def solo(self, t_s: float, nbytes: int) -> float:
        """Arrival of a frame timed by its own size only: it neither waits for nor delays the queue."""
        return t_s + self.serialization_s(nbytes)

    def arrival(self, t_s: float, nbytes: int) -> float:
        start = max(t_s, self.free_at)
        self.free_at = start + self.serialization_s(nbytes)
        self._q.append((self.free_at, nbytes))
        return self.free_at


class UsbWire(_QueuedWire):
    """One direction of USB CDC-ACM at full speed: bytes go in the first 1 ms
    frame starting at or after their write, at most USB_FRAME_BYTES per frame,
    and arrive at the end of the frame that carries their last byte."""

    def __init__(self, frame_s: float = USB_FRAME_S, frame_bytes: int = USB_FRAME_BYTES) -> None:
        self.frame_s = frame_s
        self.frame_bytes = frame_bytes
        self.frame = -1  # index of the last frame holding queued bytes
        self.used = 0  # bytes already in that frame
        self._q: list = []

    def solo(self, t_s: float, nbytes: int) -> float:
        first = math.ceil(t_s / self.frame_s - 1e-9)
        return (first + max(1, math.ceil(nbytes / self.frame_bytes))) * self.frame_s

    def arrival(self, t_s: float, nbytes: int) -> float:
        first = math.ceil(t_s / self.frame_s - 1e-9)  # frame starting at or after t (1 ns tolerance)
        if first > self.frame:
            self.frame, self.used = first, 0
        left = nbytes
        while True:
            room = self.frame_bytes - self.used
            if left <= room:
                self.used += left
                break
            left -= room
            self.frame += 1
            self.used = 0
        end = (self.frame + 1) * self.frame_s
        self._q.append((end, nbytes))
        return end


class UdpWire:
    """One direction over a network: latency + uniform jitter in [0, jitter] per frame (seeded), no queue."""

    def __init__(self, latency_s: float, jitter_s: float, rng: np.random.Generator) -> None:
        self.latency_s, self.jitter_s, self.rng = latency_s, jitter_s, rng

    def arrival(self, t_s: float, nbytes: int) -> float:
        j = self.rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0 else 0.0
        return t_s + self.latency_s + j

    def solo(self, t_s: float, nbytes: int) -> float:
        return t_s + self.latency_s  # no draw: the jitter sequence stays the scheduled frames'.

    def backlog_bytes(self, t_s: float) -> int:
        return 0


# ------------------------------------------------------------------ compute

def check_record(name_or_path: str) -> None:
    """Raise LinkModelError unless the record loads and carries usable quantiles_us."""
    rec = load_record(name_or_path)
    if not isinstance(rec, dict):
        raise LinkModelError(f"compute record {name_or_path!r}: not a JSON object")
    RecordedCompute(rec.get("quantiles_us"), 1.0, np.random.default_rng(0), name_or_path)


class RecordedCompute:
    """Step times drawn from a recorded distribution (``dnacd bench latency
    --record``): inverse-CDF sampling of its quantiles, times ``slowdown``."""

    def __init__(self, quantiles_us, slowdown: float, rng: np.random.Generator, source: str = "") -> None:
        try:
            q = np.asarray(quantiles_us, dtype=float)
        except (TypeError, ValueError):
            q = np.zeros(0)
        if q.ndim != 1 or q.size < 2 or not np.all(np.isfinite(q)) or np.any(np.diff(q) < 0) or q[0] < 0:
            raise LinkModelError(f"compute record {source or '?'}: quantiles_us must be >= 2 sorted finite values >= 0")
        self.q_us = q
        self.u = np.linspace(0.0, 1.0, q.size)
        self.slowdown = float(slowdown)
        self.rng = rng
        self.source = source

    def draw_s(self, live_s: float | None = None) -> float:
        """One step time [s]."""
        return float(np.interp(self.rng.random(), self.u, self.q_us)) * self.slowdown * 1e-6


class FixedCompute:
    def __init__(self, step_us: float) -> None:
        self.step_us = float(step_us)

    def draw_s(self, live_s: float | None = None) -> float:
        return self.step_us * 1e-6


class LiveCompute:
    """The daemon's own wall-clock time from its sample leaving to its answer
    arriving (opt-in: it depends on this machine and its load)."""

    def draw_s(self, live_s: float | None = None) -> float:
        return max(0.0, live_s or 0.0)


def record_path(name_or_path: str) -> Path:
    """Where a step-time record is: a path, else a file name in sim_link/linkdata/."""
    p = Path(name_or_path)
    if not p.is_absolute() and not p.exists():
        p = DATA_DIR / name_or_path
    return p


def load_record(name_or_path: str) -> dict:
    """A step-time record: a file name in sim_link/linkdata/ or a path."""
    try:
        return json.loads(record_path(name_or_path).read_text())
    except (OSError, ValueError) as e:
        raise LinkModelError(f"compute record {name_or_path!r}: {e}") from None


def record_sha256(spec_text: str) -> str | None:
    """The first 16 hex digits of the sha256 of the step-time record a
    --link-model spec flies (None when it flies none: ideal, compute=live, a
    fixed step). The spec names the record, this says which content it had:
    an evaluation keeps a finished run only if the record is unchanged."""
    return spec_record_sha256(parse_spec(spec_text))


def spec_record_sha256(sp: "LinkSpec") -> str | None:
    """:func:`record_sha256` of a parsed spec."""
    if sp.transport == "ideal" or sp.compute != "recorded":
        return None
    name = sp.record or COMPANIONS[sp.companion]["record"]
    try:
        return hashlib.sha256(record_path(name).read_bytes()).hexdigest()[:16]
    except OSError as e:
        raise LinkModelError(f"compute record {name!r}: {e}") from None


# ------------------------------------------------------------------ the model

@dataclass(frozen=True)
class LinkSpec:
    """A parsed --link-model: transport, its parameters, companion class, compute."""

    transport: str  # ideal | serial | usb | udp
    baud: float = DEFAULT_BAUD
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    companion: str = "dev"
    compute: str = "recorded"  # recorded | live | none | a fixed step [us] as text
    record: str | None = None  # compute=recorded: this step-time record instead of the companion class's
    added_ms: float = 0.0  # fixed one-way delay added to every frame, both directions [ms]
    text: str = ""

    @property
    def ideal(self) -> bool:
        return self.transport == "ideal"


def parse_spec(text: str) -> LinkSpec:
    """``ideal`` | ``serial[:BAUD]`` | ``usb`` | ``udp:LAT_MS:JITTER_MS``, then
    optional ``,companion=NAME``, ``,compute=recorded|live|none|US``, ``,added_ms=MS`` and
    ``,record=PATH`` (a ``dnacd bench latency --record`` file flown instead of the
    companion class's recording, still scaled by its slowdown; PATH without commas).
    Raises LinkModelError naming the bad part (a record that does not load included)."""
    if not isinstance(text, str) or not text.strip():
        raise LinkModelError("--link-model: empty (allowed: ideal | serial[:BAUD] | usb | udp:LAT_MS:JITTER_MS)")
    head, *opts = [s.strip() for s in text.strip().split(",")]
    parts = head.split(":")
    kind = parts[0]
    kw: dict = {}
    try:
        if kind == "ideal" and len(parts) == 1:
            pass
        elif kind == "serial" and len(parts) in (1, 2):
            kw["baud"] = float(parts[1]) if len(parts) == 2 else float(DEFAULT_BAUD)
            if not (kw["baud"] > 0 and math.isfinite(kw["baud"])):
                raise ValueError
        elif kind == "usb" and len(parts) == 1:
            pass
        elif kind == "udp" and len(parts) == 3:
            kw["latency_ms"], kw["jitter_ms"] = float(parts[1]), float(parts[2])
            if not (0 <= kw["latency_ms"] < 1e4 and 0 <= kw["jitter_ms"] < 1e4):
                raise ValueError
        else:
            raise ValueError
    except ValueError:
        raise LinkModelError(f"--link-model {text!r}: transport {head!r} not allowed (ideal | serial[:BAUD>0] | usb | "
                             f"udp:LAT_MS:JITTER_MS with 0 <= ms < 10000)") from None
    for o in opts:
        k, eq, v = o.partition("=")
        if not eq:
            raise LinkModelError(f"--link-model {text!r}: option {o!r} is not KEY=VALUE")
        if k == "companion":
            if v not in COMPANIONS:
                raise LinkModelError(f"--link-model {text!r}: companion {v!r} not one of {', '.join(COMPANIONS)}")
            kw["companion"] = v
        elif k == "compute":
            if v not in ("recorded", "live", "none"):
                try:
                    us = float(v)
                except ValueError:
                    us = -1.0
                if not (0 <= us < 1e6):
                    raise LinkModelError(f"--link-model {text!r}: compute {v!r} not recorded | live | none | "
                                         f"a step time in [0, 1e6) us")
            kw["compute"] = v
        elif k == "added_ms":
            try:
                ms = float(v)
            except ValueError:
                ms = -1.0
            if not (0 <= ms < 1e4):
                raise LinkModelError(f"--link-model {text!r}: added_ms {v!r} not a delay in [0, 10000) ms")
            kw["added_ms"] = ms
        elif k == "record":
            if not v:
                raise LinkModelError(f"--link-model {text!r}: record needs a file (record=PATH)")
            check_record(v)
            kw["record"] = v
        else:
            raise LinkModelError(f"--link-model {text!r}: option {k!r} not one of companion, compute, added_ms, "
                                 "record")
    if kind == "ideal":
        if kw.get("added_ms"):
            raise LinkModelError(f"--link-model {text!r}: the ideal link has no delay to add to "
                                 "(added_ms needs serial, usb or udp)")
        kw["compute"] = "none"
    if kw.get("record") and kw.get("compute", "recorded") != "recorded":
        raise LinkModelError(f"--link-model {text!r}: record= is the step time of compute=recorded, "
                             f"not of compute={kw.get('compute')}")
    return LinkSpec(transport=kind, text=text.strip(), **kw)


@dataclass
class DelayStats:
    """Sample -> applied delays of one run [us of FCU time]; see summary()."""

    period_us: float
    delays_us: list = field(default_factory=list)

    def add(self, delay_us: float) -> None:
        self.delays_us.append(float(delay_us))

    def summary(self) -> dict:
        """{n, ms_p50, ms_p99, ms_max, periods_p50, periods_p99} (None when no offset was applied)."""
        n = len(self.delays_us)
        if not n:
            return {"n": 0, "ms_p50": None, "ms_p99": None, "ms_max": None, "periods_p50": None, "periods_p99": None}
        a = np.asarray(self.delays_us) / 1000.0
        p50, p99 = (float(np.percentile(a, q)) for q in (50, 99))
        per = self.period_us / 1000.0
        return {"n": n, "ms_p50": round(p50, 3), "ms_p99": round(p99, 3), "ms_max": round(float(a.max()), 3),
                "periods_p50": round(p50 / per, 2), "periods_p99": round(p99 / per, 2)}


class LinkModel:
    """Both directions of one companion link plus the companion's step time.

    ``fcu_send(t, frames)``: frames the FCU puts on the uplink at t (in order);
    returns their arrival times at the companion, and remembers the arrival of
    each sample frame by its FCU time (``sample_us``). ``companion_send(t,
    frame, answers_us)``: a frame the companion sent; ``answers_us`` is the FCU
    time of the sample it answers (an offset) or None; returns its arrival at
    the FCU. The companion's answers leave in the order they were received
    (its program order), never before an earlier one.

    Unscheduled frames (the FCU's answers to commands, the frames sent while
    waiting for a peer, and every companion frame that answers no sample:
    heartbeats, commands) are timed by their own size only (``solo``): they
    neither queue behind nor delay the streams and the answers. In lockstep
    the tick at which they are sent depends on the wall clock, so letting them
    share the queue would make a run depend on this machine's timing. At
    their rates (1 Hz heartbeats, a few commands at start-up) the wire time
    they would take is well under 1 % of it.
    """

    KEEP_SAMPLES = 256  # sample arrivals remembered (an answer older than this is late anyway)

    def __init__(self, spec: LinkSpec | str, seed: int, period_us: float) -> None:
        self.spec = parse_spec(spec) if isinstance(spec, str) else spec
        sp = self.spec
        # Own generators: the model never shifts the physics' or the faults' draws.
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x4C4E4B])  # "LNK"
        r_up, r_down, r_comp = (np.random.default_rng(s) for s in ss.spawn(3))
        if sp.transport == "ideal":
            self.up, self.down = IdealWire(), IdealWire()
        elif sp.transport == "serial":
            self.up, self.down = SerialWire(sp.baud), SerialWire(sp.baud)
        elif sp.transport == "usb":
            self.up, self.down = UsbWire(), UsbWire()
        else:
            self.up = UdpWire(sp.latency_ms / 1e3, sp.jitter_ms / 1e3, r_up)
            self.down = UdpWire(sp.latency_ms / 1e3, sp.jitter_ms / 1e3, r_down)
        self.companion = COMPANIONS[sp.companion]
        if sp.compute == "recorded":
            source = sp.record or self.companion["record"]
            rec = load_record(source)
            self.record = rec
            self.compute = RecordedCompute(rec.get("quantiles_us"), self.companion["slowdown"], r_comp, source)
        elif sp.compute == "live":
            self.record, self.compute = None, LiveCompute()
        else:
            self.record = None
            self.compute = FixedCompute(0.0 if sp.compute == "none" else float(sp.compute))
        self.delays = DelayStats(period_us)
        self.added_s = sp.added_ms / 1e3  # after the wire, both directions [s]
        self.compute_us: list = []  # the companion step times flown [us]
        self.uplink_us: list = []  # each sample frame's time on the uplink, queue included [us]
        self._sample_arrival: dict[int, float] = {}  # FCU time of a sample [us] -> its arrival [s]
        self._last_send = 0.0
        self.tx_dropped_buffer = 0
        # Real time (for_run): the companion's step is its own; an answer leaves when sim_link
        # receives it (t_s, sim time), never before its sample reached the companion.
        self.realtime = False

    @property
    def ideal(self) -> bool:
        return self.spec.ideal

    def fcu_send(self, t_s: float, frames: list, sample_us: list | None = None,
                 scheduled: list | None = None) -> list:
        """Arrival times [s] of frames (bytes) put on the uplink at t_s, None
        for a frame dropped because the FCU's buffer is full. sample_us[i]: the
        FCU time [us] of the sample frame i carries, or None; scheduled[i]
        False: an unscheduled frame (class docstring; default: all scheduled)."""
        out = []
        for i, fr in enumerate(frames):
            if scheduled is not None and not scheduled[i]:
                out.append(self.up.solo(t_s, len(fr)) + self.added_s)
                continue
            if self.up.backlog_bytes(t_s) + len(fr) > FCU_TX_BUFFER_BYTES:
                self.tx_dropped_buffer += 1
                out.append(None)
                continue
            a = self.up.arrival(t_s, len(fr)) + self.added_s
            out.append(a)
            su = sample_us[i] if sample_us is not None else None
            if su is not None:
                self.uplink_us.append((a - t_s) * 1e6)
                self._sample_arrival[int(su)] = a
                if len(self._sample_arrival) > self.KEEP_SAMPLES:
                    self._sample_arrival.pop(next(iter(self._sample_arrival)))
        return out

    def sample_arrival(self, sample_us: int) -> float | None:
        return self._sample_arrival.get(int(sample_us))

    def companion_send(self, t_s: float, frame: bytes, answers_us: int | None = None,
                       live_s: float | None = None) -> float:
        """Arrival time [s] at the FCU of a frame the companion sent.

        t_s: the sim time when it was received (the earliest it can have
        left); answers_us: the sample an offset answers; live_s: the wall time
        [s] from that sample leaving the FCU to the answer arriving (for the
        live compute)."""
        a = self._sample_arrival.get(int(answers_us)) if answers_us is not None and not self.ideal else None
        if a is None:
            return self.down.solo(t_s, len(frame)) + self.added_s  # answers no known sample: unscheduled
        c = max(0.0, t_s - a) if self.realtime else self.compute.draw_s(live_s)
        self.compute_us.append(c * 1e6)
        send = max(a + c, self._last_send)
        self._last_send = send
        return self.down.arrival(send, len(frame)) + self.added_s

    def applied(self, applied_us: float, sample_us: float) -> None:
        """An offset answering the sample of FCU time sample_us [us] was applied at the control step of applied_us."""
        d = applied_us - sample_us
        if 0 <= d < 10e6:  # a reboot or a companion inventing times: not a delay
            self.delays.add(d)

    def summary(self) -> dict:
        """What the run flew: the model and its delays (the summary's ``link_model``)."""
        cu = np.asarray(self.compute_us) if self.compute_us else None
        out = {
            "spec": self.spec.text, "transport": self.spec.transport, "companion": self.spec.companion,
            "compute": self.spec.compute, "slowdown": self.companion["slowdown"] if self.spec.compute == "recorded"
            else None,
            "record": (self.spec.record or self.companion["record"]) if self.spec.compute == "recorded" else None,
            "record_sha256": spec_record_sha256(self.spec),
            "delay": self.delays.summary(),
            "compute_us_p50": round(float(np.percentile(cu, 50)), 1) if cu is not None else None,
            "compute_us_p99": round(float(np.percentile(cu, 99)), 1) if cu is not None else None,
            **{f"sample_uplink_us_{k}": (round(float(f(self.uplink_us)), 1) if self.uplink_us else None)
               for k, f in (("p50", np.median), ("p99", lambda a: np.percentile(a, 99)), ("max", np.max))},
            "tx_dropped_buffer": self.tx_dropped_buffer,
            "added_ms": self.spec.added_ms,
        }
        if self.spec.transport == "serial":
            out["baud"] = self.spec.baud
        if self.spec.transport == "udp":
            out["latency_ms"], out["jitter_ms"] = self.spec.latency_ms, self.spec.jitter_ms
        return out


def for_run(spec: LinkSpec | str, lockstep: bool, seed: int, period_us: float) -> LinkModel:
    """A run's link model. In real time (not lockstep) the companion's step is
    its own, whatever the spec's compute: the sim cannot make a real companion
    faster or slower. Its answer leaves at the sim time sim_link receives it
    (the caller's t_s), never before its sample reached the companion."""
    sp = parse_spec(spec) if isinstance(spec, str) else spec
    if not lockstep and not sp.ideal and sp.compute != "live":
        sp = replace(sp, compute="live")
    m = LinkModel(sp, seed, period_us)
    m.realtime = not lockstep
    return m


# ------------------------------------------------------------------ figures

# Frame sizes [B] of one tick, as sim_link sends them (MAVLink 2, sim_link/streams.py):
# ATTITUDE_TARGET 48, ACTUATOR_CONTROL_TARGET 36, ATTITUDE 40 (the sample, last);
# the daemon's SET_ACTUATOR_CONTROL_TARGET 55. ROSflight's sample (CONTROL_REPORT)
# crossed at p50 in 1.3455 ms at 921600 baud = 124 B with the frames ahead of it
# (a rosflight run's summary sample_uplink_us_p50: SMALL_IMU 44 + ATTITUDE_QUATERNION
# 40 + CONTROL_REPORT 40), its TORQUE_OFFSET (MAVLink 1) 26 B.
PRESETS = {
    "python": {"rate_hz": 250.0, "burst": (48, 36, 40), "offset_bytes": 55, "reads_after_control": False},
    "rosflight": {"rate_hz": 400.0, "burst": (44, 40, 40), "offset_bytes": 26, "reads_after_control": True},
}


def chain_figures(spec: str, *, rate_hz: float, burst, offset_bytes: int, reads_after_control: bool,
                  samples: int = 20000, seed: int = 0, slowdown: float | None = None) -> dict:
    """Fly the model alone for ``samples`` control periods (one burst per
    period, its last frame the sample, one answer each) and return the
    sample -> arrival and sample -> applied figures (ms, periods).
    ``slowdown``: scale the recorded step by this factor instead of the
    companion class's (a what-if between the classes; compute=recorded only)."""
    period_us = 1e6 / rate_hz
    m = LinkModel(spec, seed, period_us)
    if slowdown is not None:
        if not isinstance(m.compute, RecordedCompute) or not (0 < slowdown < 1e3):
            raise LinkModelError(f"--slowdown {slowdown}: needs compute=recorded and 0 < slowdown < 1000")
        m.compute.slowdown = float(slowdown)
    h = period_us / 1e6
    arr, land = [], []
    for k in range(samples):
        t = k * h
        a = m.fcu_send(t, [b"\0" * n for n in burst], [None] * (len(burst) - 1) + [int(round(k * period_us))])
        if a[-1] is None:
            continue
        r = m.companion_send(t, b"\0" * offset_bytes, answers_us=int(round(k * period_us)))
        arr.append((r - t) * 1e3)
        # (ideal on ROSflight: r = t_k, read after step k, applied at k+1: the backend's ideal contract)
        land.append(landing_step(r, h, reads_after_control) - k)
    a, n = np.asarray(arr), np.asarray(land)
    return {"spec": spec, "rate_hz": rate_hz, "burst_bytes": int(sum(burst)), "answered": int(n.size),
            "uplink_ms_p50": round(float(np.median(m.uplink_us)) / 1e3, 3) if m.uplink_us else None,
            "compute_us_p50": round(float(np.median(m.compute_us)), 1) if m.compute_us else 0.0,
            "arrival_ms_p50": round(float(np.median(a)), 3), "arrival_ms_p99": round(float(np.percentile(a, 99)), 3),
            "periods_p50": float(np.median(n)), "periods_p99": float(np.percentile(n, 99)),
            "periods_max": int(n.max()),
            "share_pct": {int(v): round(100.0 * float(np.mean(n == v)), 1) for v in sorted(set(n.tolist()))[:6]}}


def main(argv=None) -> int:
    """``python -m sim_link.linkmodel [--backend python|rosflight] [SPEC ...]``: print each spec's chain figures."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m sim_link.linkmodel", description=main.__doc__)
    p.add_argument("specs", nargs="*", default=["ideal", DEFAULT_SPEC, "serial:921600,companion=rpi5",
                                                 "serial:921600,companion=rpi4", "usb", "udp:2:1"])
    p.add_argument("--backend", choices=tuple(PRESETS), default="python",
                   help="frame sizes and control rate of that backend (default python)")
    p.add_argument("--samples", type=int, default=20000, help="control periods flown (default 20000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slowdown", type=float, default=None,
                   help="scale the recorded step by this factor instead of the companion class's (a what-if)")
    a = p.parse_args(argv)
    pre = PRESETS[a.backend]
    print(f"{a.backend}: {pre['rate_hz']:g} Hz, burst {sum(pre['burst'])} B (sample last), offset frame "
          f"{pre['offset_bytes']} B, {'reads after its control step' if pre['reads_after_control'] else 'reads at the tick'}; "
          f"{a.samples} periods, seed {a.seed}" + ("" if a.slowdown is None else f", step x{a.slowdown:g}"))
    print(f"{'spec':46s} {'uplink':>7s} {'step':>7s} {'arr p50':>8s} {'arr p99':>8s} {'per p50':>7s} {'per p99':>7s} "
          f"{'max':>4s}  share of periods (%)")
    for sp in a.specs:
        try:
            f = chain_figures(sp, samples=a.samples, seed=a.seed, slowdown=a.slowdown, **pre)
        except LinkModelError as e:
            print(f"{sp}: {e}")
            return 2
        up = "-" if f["uplink_ms_p50"] is None else f"{f['uplink_ms_p50']:.3f}"
        print(f"{sp:46s} {up:>7s} {f['compute_us_p50'] / 1e3:7.3f} {f['arrival_ms_p50']:8.3f} "
              f"{f['arrival_ms_p99']:8.3f} {f['periods_p50']:7g} {f['periods_p99']:7g} {f['periods_max']:4d}  "
              + " ".join(f"{k}:{v:g}" for k, v in f["share_pct"].items()))
    print("uplink: sample across [ms, p50]; step: companion step [ms, p50]; arr: sample -> offset at the FCU [ms]; "
          "per: sample -> applied [control periods]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
