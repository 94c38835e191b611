"""The hot-path codec (dnacd/link/fastcodec.py) against pymavlink, in both dialects.

Two codecs of the same link, one on the hot path (fast=True, what the daemon
runs) and one on pymavlink alone (fast=False, the reference), are fed the
same random, hostile, truncated, spliced and signed frames, in UDP datagrams
and in a serial byte stream cut at random points. After every buffer they
must agree on: the accepted frames (type, id, source, sequence, signed, and
every field bit-exact, NaN payloads included), every LinkStats counter and
the sequence state, and the signing state (per-stream timestamps, our
timestamp, the signature counters). The encoder must write the same bytes as
pymavlink's send, signed or not, and advance the same sequence number.
Every comparison runs on both framings of the hot path: the pure-Python loop
and the C scanner (dnacd/link/_frame_native.c; those cases skip, with the
reason, only where it was not built, and CI fails without it:
tests/daemon/test_native_framing.py). Two last tests break the hot path's CRC
check on purpose, one per framing, and show that this comparison catches it."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from dnacd.link import dialects, fastcodec, native
from dnacd.link.codec import Codec, FrameSink
from dnacd.link.signing import setup_signing

try:
    ROSFLIGHT = dialects.load("rosflight")
except dialects.DialectError:  # the set-up generates it; without it only common is proved
    ROSFLIGHT = None

try:
    NATIVE, WHY_NOT = native.load(), None
except ImportError as exc:  # not built here: the native cases skip and say why
    NATIVE, WHY_NOT = None, f"dnacd.link._frame_native not built ({exc})"
PATHS = [pytest.param(False, id="pure"),
         pytest.param(True, id="native", marks=pytest.mark.skipif(NATIVE is None, reason=WHY_NOT or "built"))]

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
KEY = bytes(range(7, 39))
OTHER_KEY = bytes(range(50, 82))
TS, TC = 1, 1  # the autopilot's ids, the only sender accepted

COMMON_MSGS = ("ATTITUDE", "ATTITUDE_TARGET", "ACTUATOR_CONTROL_TARGET", "HEARTBEAT", "SET_ACTUATOR_CONTROL_TARGET",
               "COMMAND_ACK", "LOCAL_POSITION_NED", "STATUSTEXT", "SYS_STATUS", "ATTITUDE_QUATERNION")
ROSFLIGHT_MSGS = ("ATTITUDE_QUATERNION", "HEARTBEAT", "ROSFLIGHT_STATUS", "STATUSTEXT") + fastcodec.contract_names()

DIALECTS = [pytest.param(common, COMMON_MSGS, id="common")]
if ROSFLIGHT is not None:
    DIALECTS.append(pytest.param(ROSFLIGHT, ROSFLIGHT_MSGS, id="rosflight"))
else:
    DIALECTS.append(pytest.param(None, (), id="rosflight",
                                 marks=pytest.mark.skip(reason="rosflight dialect not generated")))

_INT = {"uint8_t": (0, 0xFF), "int8_t": (-128, 127), "uint16_t": (0, 0xFFFF), "int16_t": (-32768, 32767),
        "uint32_t": (0, 0xFFFFFFFF), "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint64_t": (0, 2 ** 64 - 1),
        "int64_t": (-2 ** 63, 2 ** 63 - 1)}


def _value(draw, ftype: str):
    base = ftype.split("[")[0]
    if base == "float":  # any float32 bit pattern: NaN payloads, infinities, subnormals, -0.0
        bits = draw(st.one_of(st.just(0), st.integers(0, 0xFFFFFFFF)))
        return struct.unpack("<f", struct.pack("<I", bits))[0]
    if base == "double":
        bits = draw(st.one_of(st.just(0), st.integers(0, 2 ** 64 - 1)))
        return struct.unpack("<d", struct.pack("<Q", bits))[0]
    lo, hi = _INT[base]
    return draw(st.one_of(st.just(0), st.integers(lo, hi)))  # zeros: MAVLink 2 truncates trailing ones


@st.composite
def message_args(draw, cls):
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if ftype.startswith("char"):
            args.append(draw(st.binary(max_size=max(n, 1))).replace(b"\x00", b"a"))
        elif n:
            args.append([_value(draw, ftype) for _ in range(n)])
        else:
            args.append(_value(draw, ftype))
    return args


def classes(dialect, names):
    by = {c.msgname: c for c in dialect.mavlink_map.values()}
    return [by[n] for n in names if n in by]


@st.composite
def frame(draw, dialect, names):
    """One frame as a sender would write it, then maybe damaged."""
    cls = draw(st.sampled_from(classes(dialect, names)))
    args = draw(message_args(cls))
    src = draw(st.sampled_from([TS, TS, TS, 2]))
    comp = draw(st.sampled_from([TC, TC, TC, 0, 190]))
    sink = FrameSink()
    mav = dialect.MAVLink(sink, srcSystem=src, srcComponent=comp)
    mav.seq = draw(st.integers(0, 255))
    v1 = dialect.WIRE_PROTOCOL_VERSION == "1.0" or draw(st.integers(0, 3)) == 0
    if not v1 and draw(st.integers(0, 2)) > 0:  # signed: our key or another, a fresh or an old timestamp, a link id
        mav.signing.secret_key = draw(st.sampled_from([KEY, KEY, OTHER_KEY]))
        mav.signing.link_id = draw(st.integers(0, 3))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = draw(st.sampled_from([10 ** 12, 10 ** 12 + 1, 10 ** 12 + 500, 5, 2 ** 47]))
    try:
        mav.send(cls(*args), force_mavlink1=v1)
    except struct.error:  # a value the message cannot carry (a MAVLink 1 frame of an id > 255)
        return b""
    f = bytearray(sink.buf)
    how = draw(st.sampled_from(["ok"] * 6 + ["flip", "truncate", "flags", "msgid", "len", "garbage"]))
    if how == "flip" and f:
        i = draw(st.integers(0, len(f) - 1))
        f[i] ^= draw(st.integers(1, 255))
    elif how == "truncate":
        f = f[:draw(st.integers(0, len(f)))]
    elif how == "flags" and f[0] == 0xFD:
        f[2] = draw(st.integers(0, 255))
    elif how == "msgid":
        f[7 if f[0] == 0xFD else 5] = draw(st.integers(0, 255))
    elif how == "len":
        f[1] = draw(st.integers(0, 255))
    elif how == "garbage":
        f = bytearray(draw(st.binary(max_size=40))) + f
    return bytes(f)


@st.composite
def traffic(draw, dialect, names):
    """A list of buffers: frames (some damaged) glued, spliced and split at random."""
    f = frame(dialect, names)
    parts = draw(st.lists(st.one_of(f, f, f, st.binary(max_size=30)), min_size=1, max_size=14))
    stream = b"".join(parts)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    out, last = [], 0
    for c in cuts + [len(stream)]:
        out.append(stream[last:c])
        last = c
    return [b for b in out if b] or [b""]


def make(dialect, fast: bool, *, datagram: bool, signing: str, native: bool = False):
    kw = {}
    if signing != "off":
        kw = {"signing_key": KEY, "signing_link_id": 2, "signing_required": signing == "required"}
    c = Codec(source_system=1, source_component=191, target_system=TS, target_component=TC,
              datagram=datagram, dialect=dialect, fast=fast, native=native, **kw)
    if signing != "off":
        c.mav.signing.timestamp = 10 ** 12  # a fixed "now" both share (setup_signing reads the wall clock)
    return c


def bits(v):
    """A field value compared bit for bit (floats by their IEEE bytes: NaN payloads count)."""
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    if isinstance(v, (list, tuple)):
        return [bits(x) for x in v]
    return v


def view(m):
    names = m._fieldnames if hasattr(m, "_fieldnames") else ()
    return (m.get_type(), m.get_msgId(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq(), m.get_signed(),
            tuple((n, bits(getattr(m, n))) for n in names))


def state(c: Codec):
    s = c.mav.signing
    return (c.stats.as_dict(), c.stats._last_seq, dict(s.stream_timestamps), s.timestamp, s.sig_count,
            s.goodsig_count, s.badsig_count, s.unsigned_count, s.reject_count)


SEEN: dict = {}  # what the property runs exercised: accepted hot frames and every kind of rejection


def same(dialect, buffers, *, datagram: bool, signing: str, native: bool = False, hot=None):
    ref = make(dialect, False, datagram=datagram, signing=signing)
    hot = hot or make(dialect, True, datagram=datagram, signing=signing, native=native)
    assert hot._parser is not None and ref._parser is None
    assert hot._parser.path == ("native" if native else "pure")
    for b in buffers:
        a = [view(m) for m in ref.decode(b)]
        h = [view(m) for m in hot.decode(b)]
        assert h == a, b.hex()
        assert state(hot) == state(ref), b.hex()
        SEEN["hot"] = SEEN.get("hot", 0) + sum(1 for v in h if v[1] in hot._parser.hot)
    for k in ("crc_errors", "bad_frames", "foreign_frames", "signing_rejected", "seq_gaps"):
        SEEN[k] = SEEN.get(k, 0) + getattr(hot.stats, k)


@pytest.mark.slow
@pytest.mark.parametrize("native", PATHS)
@pytest.mark.parametrize("dialect,names", DIALECTS)
@pytest.mark.parametrize("signing", ["off", "allowed", "required"])
@pytest.mark.parametrize("datagram", [True, False], ids=["udp", "serial"])
def test_decoder_is_pymavlink(dialect, names, signing, datagram, native):
    if signing != "off" and dialect.WIRE_PROTOCOL_VERSION == "1.0":
        pytest.skip("MAVLink 1 cannot sign (Codec refuses a key)")

    @SETTINGS
    @given(traffic(dialect, names))
    def prop(buffers):
        same(dialect, buffers, datagram=datagram, signing=signing, native=native)

    SEEN.clear()
    prop()
    # the random traffic did exercise the paths it claims to (not only garbage, not only clean frames)
    want = ["hot", "crc_errors", "bad_frames", "foreign_frames"]
    want += ["signing_rejected"] if signing != "off" else []  # (sequence gaps: test_sequence_gaps_and_duplicates)
    assert all(SEEN.get(k, 0) > 0 for k in want), str(SEEN)


def test_every_hot_message_is_seen_by_the_property():
    """The generated traffic covers all hot messages of both dialects (else the property proves less)."""
    for d, names in ((common, COMMON_MSGS), (ROSFLIGHT, ROSFLIGHT_MSGS)):
        if d is None:
            continue
        hot = set(fastcodec.hot_names(d))
        assert hot and hot <= set(names), hot - set(names)


@pytest.mark.parametrize("native", PATHS)
@pytest.mark.parametrize("signing", ["off", "allowed"])
def test_decoder_is_pymavlink_quick(signing, native):
    """A short sample of the property (the tier without slow tests): common, UDP."""
    @settings(SETTINGS, max_examples=15)
    @given(traffic(common, COMMON_MSGS))
    def prop(buffers):
        same(common, buffers, datagram=True, signing=signing, native=native)

    prop()


@pytest.mark.parametrize("native", PATHS)
@pytest.mark.parametrize("dialect,names", DIALECTS)
def test_sequence_gaps_and_duplicates(dialect, names, native):
    """Gaps, a duplicate and a wrap of the sender's sequence number count the same on both paths."""
    cls = classes(dialect, ("HEARTBEAT",))[0]
    args = [0] * len(cls.fieldnames)
    frames = []
    for seq in (5, 9, 9, 8, 255, 1):
        sink = FrameSink()
        m = dialect.MAVLink(sink, srcSystem=TS, srcComponent=TC)
        m.seq = seq
        m.send(cls(*args))
        frames.append(sink.buf)
    same(dialect, frames, datagram=True, signing="off", native=native)
    hot = make(dialect, True, datagram=True, signing="off", native=native)
    for f in frames:
        hot.decode(f)
    assert hot.stats.seq_gaps == 3 + 1  # 5 -> 9 misses 3, 255 -> 1 misses 1 (seq 0); a duplicate and steps back count none


@pytest.mark.parametrize("native", PATHS)
def test_nan_payload_and_truncated_payload_bit_exact(native):
    """Hand-made cases: a signalling NaN with a payload, and a MAVLink 2 payload cut to its last non-zero byte."""
    nan = struct.unpack("<f", struct.pack("<I", 0x7FA12345))[0]
    sink = FrameSink()
    m = common.MAVLink(sink, srcSystem=TS, srcComponent=TC)
    m.send(common.MAVLink_attitude_message(7, nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    f = sink.buf
    assert f[1] < common.MAVLink_attitude_message.unpacker.size  # truncated on the wire
    hot = make(common, True, datagram=True, signing="off", native=native)
    (a,) = hot.decode(f)
    assert struct.pack("<d", a.roll) == struct.pack("<d", nan) and math.isnan(a.roll) and a.pitch == 0.0
    same(common, [f, f + f[:5], f[3:] + f], datagram=True, signing="off", native=native)


@pytest.mark.slow
@pytest.mark.parametrize("native", PATHS)
@pytest.mark.parametrize("dialect,names", DIALECTS)
@pytest.mark.parametrize("signed", [False, True])
def test_encoder_is_pymavlink(dialect, names, signed, native):
    if signed and dialect.WIRE_PROTOCOL_VERSION == "1.0":
        pytest.skip("MAVLink 1 cannot sign")
    hot_classes = [c for c in classes(dialect, fastcodec.hot_names(dialect))]
    assert hot_classes

    @SETTINGS
    @given(st.lists(st.sampled_from(hot_classes).flatmap(lambda c: st.tuples(st.just(c), message_args(c))),
                    min_size=1, max_size=6), st.integers(0, 255))
    def prop(msgs, seq0):
        ref = Codec(source_system=1, source_component=191, target_system=TS, target_component=TC,
                    dialect=dialect, fast=False, **({"signing_key": KEY, "signing_link_id": 3} if signed else {}))
        hot = Codec(source_system=1, source_component=191, target_system=TS, target_component=TC,
                    dialect=dialect, native=native, **({"signing_key": KEY, "signing_link_id": 3} if signed else {}))
        for c in (ref, hot):
            c.mav.seq = seq0
            c.mav.signing.timestamp = 10 ** 12
        for cls, args in msgs:
            want = ref.encode(cls(*args))
            assert hot.pack(cls, tuple(args)) == want
            assert hot.encode(cls(*args)) == ref.encode(cls(*args))  # the object path too
            assert (hot.mav.seq, hot.mav.signing.timestamp) == (ref.mav.seq, ref.mav.signing.timestamp)
        assert hot.stats.frames_out == ref.stats.frames_out

    prop()


def test_the_comparison_catches_a_broken_crc_check(monkeypatch):
    """The property has teeth: a pure hot path that accepts any CRC differs from pymavlink on a damaged frame."""
    sink = FrameSink()
    m = common.MAVLink(sink, srcSystem=TS, srcComponent=TC)
    m.send(common.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    f = bytearray(sink.buf)
    f[12] ^= 0x40  # a payload bit: the CRC no longer matches
    same(common, [bytes(f)], datagram=True, signing="off")  # the real hot path: rejected like pymavlink
    # CRC(frame) + CRC_EXTRA == the received CRC whatever the bytes: the check can no longer fail
    extra = common.MAVLink_attitude_message.crc_extra
    t = fastcodec._TABLE
    forged = next(c for c in range(1 << 16) if (c >> 8) ^ t[(extra ^ c) & 0xFF] == (f[-1] << 8) | f[-2])
    monkeypatch.setattr(fastcodec.FastParser, "_crc", staticmethod(lambda data, crc=0xFFFF: forged), raising=False)
    orig = fastcodec.FastParser.__init__

    def init(self, *a, **kw):
        orig(self, *a, **kw)
        del self._crc  # the class's forged CRC shows through
    monkeypatch.setattr(fastcodec.FastParser, "__init__", init)
    with pytest.raises(AssertionError):
        same(common, [bytes(f)], datagram=True, signing="off")


@pytest.mark.skipif(NATIVE is None, reason=WHY_NOT or "built")
def test_the_comparison_catches_a_broken_native_crc_check():
    """The same teeth on the C scanner: built to ignore CRCs, it accepts the damaged frame pymavlink rejects."""
    sink = FrameSink()
    m = common.MAVLink(sink, srcSystem=TS, srcComponent=TC)
    m.send(common.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    f = bytearray(sink.buf)
    f[12] ^= 0x40
    same(common, [bytes(f)], datagram=True, signing="off", native=True)  # the real scanner: rejected
    broken = make(common, True, datagram=True, signing="off", native=True)
    p = broken._parser
    p._scanner = NATIVE.Scanner([(mid, h.extra_int, h.size, h.cls.unpacker.format, h.M._make)
                                 for mid, h in p.hot.items()], TS, TC, True)  # ignore_crc
    with pytest.raises(AssertionError):
        same(common, [bytes(f)], datagram=True, signing="off", native=True, hot=broken)


@SETTINGS
@given(st.binary(max_size=300), st.integers(0, 255))
def test_pure_python_crc_is_pymavlinks(data, extra):
    """The fallback CRC (no fastcrc installed) and its CRC_EXTRA step equal pymavlink's pure-Python X.25."""
    from pymavlink.dialects.v20.common import _x25crc_slow

    saved = fastcodec._mcrf4xx
    fastcodec._mcrf4xx = None
    try:
        c = fastcodec.crc_x25(data)
    finally:
        fastcodec._mcrf4xx = saved
    c = (c >> 8) ^ fastcodec._TABLE[(extra ^ c) & 0xFF]
    ref = _x25crc_slow(data)
    ref.accumulate(bytes([extra]))
    assert c == ref.crc
