"""Which framing runs on the hot path: the C scanner or the pure-Python loop.

dnacd/link/fastcodec.py frames the hot messages twice: in Python (the
reference) and in C (dnacd/link/_frame_native.c, built by setup.py when a
compiler is there), which takes the same steps in the same order. The C path
runs only when

- the module imports (it was built for this Python and platform),
- the pure path is not forced (``DNACD_PURE_PYTHON=1``, the variable that also
  forces the pure step kernels: dnacd.control.kernels; or ``DNACD_PURE_FRAMING=1``,
  the framing alone, for measuring what it buys), and
- its start-up self-test gives the Python loop's results on fixed traffic:
  every hot message of the common dialect (and of the ROSflight one where it
  is generated) whole, zero-truncated, with NaN
  payloads, damaged, foreign, flagged signed, in MAVLink 1 framing, behind
  garbage, beside a message that is not hot and cut short, in datagrams and in
  a byte stream; and the encoder's bytes for the same messages.

Otherwise the pure loop runs. The choice is made once, at the first use, and
logged once with its reason; :func:`status` reports it (the daemon's status
document, ``dnacd status``). A link with a signing key always frames in
Python (fastcodec.py says why).
"""

from __future__ import annotations

import logging
import os
import struct

__all__ = ["ENV_PURE", "ENV_PURE_FRAMING", "FRAMINGS", "framing_env", "load", "module", "self_test", "status"]

ENV_PURE = "DNACD_PURE_PYTHON"  # "1": the pure-Python paths, whatever is built
ENV_PURE_FRAMING = "DNACD_PURE_FRAMING"  # "1": the pure framing only (the step kernels as chosen)
FRAMINGS = ("native", "pure")  # what a measurement asks of a daemon: the run-time choice, or the Python loop


def framing_env(framing: str) -> dict:
    """The environment that gives a daemon ``framing`` ("pure" forces the Python
    loop, "native" leaves the run-time choice); ValueError naming anything else."""
    if framing not in FRAMINGS:
        raise ValueError(f"framing {framing!r}: must be one of {', '.join(FRAMINGS)}")
    return {ENV_PURE_FRAMING: "1" if framing == "pure" else "0"}

_log = logging.getLogger("dnacd.link.native")
_choice: tuple | None = None  # (module or None, reason)


def load():
    """The C module (raises ImportError when it was not built here)."""
    from dnacd.link import _frame_native
    return _frame_native


def _traffic(dialect) -> tuple[list[bytes], list]:
    """The self-test's frames (each hot message of ``dialect`` as the autopilot
    sends it, then altered) and the (class, arguments) of the messages sent."""
    from pymavlink.generator.mavcrc import x25crc

    from dnacd.link.codec import FrameSink
    from dnacd.link.fastcodec import compilable, hot_names

    nan = struct.unpack("<f", struct.pack("<I", 0x7FA12345))[0]  # a signalling NaN with a payload
    by = {c.msgname: c for c in dialect.mavlink_map.values()}
    hot = hot_names(dialect)
    # one message that is not hot (it goes back to pymavlink between two scans): the lowest id without char fields
    other = min((c for c in by.values() if c.msgname not in hot and compilable(c)), key=lambda c: c.id).msgname
    names = hot + (other,)
    frames = []
    sent = []
    for k, name in enumerate(names):
        cls = by[name]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        for fill in (0, 1, 2):
            args = []
            for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
                n = lengths[name]
                v = (0.0 if fill == 0 else (nan if fill == 1 else -1.5e38)) if ftype.startswith(("float", "double")) \
                    else (0 if fill == 0 else (1 if fill == 1 else (-100 if ftype.startswith("int") else 200)))
                if fill == 1 and name == cls.ordered_fieldnames[-1]:
                    v = 0  # the payload's last field zero: MAVLink 2 cuts it off the wire
                args.append([v] * n if n else v)
            sink = FrameSink()
            mav = dialect.MAVLink(sink, srcSystem=1, srcComponent=1 if fill != 2 or k % 2 else 7)
            mav.seq = (17 * k + fill) % 256
            mav.send(cls(*args), force_mavlink1=fill == 2 and k % 3 == 0)
            frames.append(bytes(sink.buf))
            sent.append((cls, tuple(args)))
    out = list(frames)
    for j, f in enumerate(frames):
        bad = bytearray(f)
        bad[-1] ^= 0x5A  # the CRC
        out.append(bytes(bad))
        if f[0] == 0xFD:  # flagged signed (a signature of zeros follows) or with an unknown flag, CRC made anew
            flagged = bytearray(f)
            flagged[2] = 0x01 if j % 2 else 0x04
            cls = by[names[j // 3]]
            c = x25crc(bytes(flagged[1:-2]))
            c.accumulate(bytes([cls.crc_extra]))
            flagged[-2:] = struct.pack("<H", c.crc)
            out.append(bytes(flagged) + bytes(13 if j % 2 else 0))
    out.append(b"\x00\x11garbage" + frames[0] + frames[1][:-3])
    out.append(b"".join(frames[:4]) + frames[5][:7])
    return out, sent


def self_test(mod) -> str | None:
    """None when the C framing gives the pure loop's results on the fixed traffic; else what differed."""
    from pymavlink.dialects.v20 import common

    from dnacd.link import dialects
    from dnacd.link.codec import Codec

    def view(m):
        fields = tuple(struct.pack("<d", v) if isinstance(v, float) else v
                       for v in (getattr(m, n) for n in m.get_fieldnames()))
        return (m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq(), m.get_signed(), repr(fields))

    dialect_list = [common]
    try:
        dialect_list.append(dialects.load("rosflight"))
    except dialects.DialectError:  # a common-dialect-only build: its links never frame ROSflight's messages
        pass
    for dialect in dialect_list:
        problem = _compare(mod, dialect, view, Codec)
        if problem is not None:
            return f"{dialect.__name__.rsplit('.', 1)[-1]}: {problem}"
    return None


def _compare(mod, dialect, view, Codec) -> str | None:
    """self_test's comparison in one dialect."""
    traffic, sent = _traffic(dialect)
    kw = dict(source_system=1, source_component=191, target_system=1, target_component=1, dialect=dialect)
    for datagram in (True, False):
        codecs = [Codec(datagram=datagram, native=flag, **kw) for flag in (False, mod)]
        stream = traffic if datagram else [b"".join(traffic)[k:k + 37] for k in range(0, sum(map(len, traffic)), 37)]
        for buf in stream:
            got = [[view(m) for m in c.decode(buf)] for c in codecs]
            if got[0] != got[1]:
                return f"decode of {buf.hex()} ({'datagram' if datagram else 'stream'}): {got[1]} != {got[0]}"
            st = [(c.stats.as_dict(), c.mav.signing.sig_count) for c in codecs]
            if st[0] != st[1]:
                return f"counts after {buf.hex()}: {st[1]} != {st[0]}"
    enc = [Codec(native=flag, **kw) for flag in (False, mod)]
    for cls, args in sent:
        frames = [c.pack(cls, args) for c in enc]
        if frames[0] != frames[1]:
            return f"encode of {cls.msgname}{args}: {frames[1].hex()} != {frames[0].hex()}"
    return None


def _choose() -> tuple:
    for var in (ENV_PURE, ENV_PURE_FRAMING):
        if os.environ.get(var, "") == "1":
            return None, f"pure path forced ({var}=1)"
    try:
        mod = load()
    except ImportError as exc:
        return None, f"native module not available ({exc})"
    try:
        problem = self_test(mod)
    except Exception as exc:  # a scanner that raises where Python does not is a failed self-test too
        problem = f"{type(exc).__name__}: {exc}"
    if problem is not None:
        return None, f"native self-test failed: {problem}"
    return mod, "native module built and identical to the pure loop on its self-test"


def module():
    """The C module when the native framing was chosen, else None (made and logged once)."""
    global _choice
    if _choice is None:
        c = _choose()
        _choice = c
        quiet = c[0] is not None or c[1].startswith("pure path forced")  # a fallback nobody asked for warns
        (_log.info if quiet else _log.warning)("hot-path framing: %s (%s)", "native" if c[0] else "pure", c[1])
    return _choice[0]


def status() -> dict:
    """{"path": "native" | "pure", "reason": why} for the status document."""
    mod = module()
    return {"path": "native" if mod is not None else "pure", "reason": _choice[1]}
