"""The hot path's MAVLink framing: a struct-based decoder and encoder for the
few messages of every control step, as exact as pymavlink's.

Contract (:class:`FastParser`): ``parse(data)`` consumes received bytes and
returns what pymavlink's robust ``parse_buffer`` followed by
:class:`dnacd.link.codec.Codec`'s filtering would: the accepted frames of the
one autopilot in order, and the same counts of CRC errors, bad frames,
foreign frames, signature rejections and sequence gaps, for any input
(hostile, truncated, spliced, signed; MAVLink 1 and 2 framing in either
dialect). The framing is pymavlink's state machine re-expressed over the
buffer with an index: a non-marker run is one bad frame, a frame is taken
when its length (+13 when signed) is there, incompatible flags other than
SIGNED reject it; for a hot message the CRC (with CRC_EXTRA), the signing
policy (pymavlink's own signing state and ``check_signature``: timestamps
per (link id, system, component), the key, allow_unsigned_callback),
MAVLink 2 zero-truncated payloads (zero padded) and the fields are done
here; every other message goes to pymavlink's ``decode`` unchanged.
tests/daemon/test_fastcodec_equivalence.py proves the equivalence, on both
paths: the frames of a link without a signing key go through the C scanner
of dnacd/link/_frame_native.c when the run-time choice (dnacd.link.native)
takes it, and through the Python loop here otherwise; a keyed link always
takes the Python loop (the signing state is pymavlink's).

Hot messages are compiled from the dialect module's generated classes
(field names, types, wire order, array lengths, the payload Struct,
CRC_EXTRA, ids), never written down by hand, so a change of the XML changes
the hot path with it: :func:`hot_names` says which (the common dialect's
per-sample messages, and the offset contract's messages of
rosflight_dnac.xml with ATTITUDE_QUATERNION and HEARTBEAT). A hot message is
a :class:`FastMessage` (slots: the fields and seq/source/signed), which
answers the accessors the translators use (get_type, get_msgId,
get_srcSystem, ...), not a pymavlink object.

:class:`FastEncoder` packs a hot message from its constructor's arguments
into the same bytes as pymavlink's ``MAVLink.send`` (MAVLink 2 trailing-zero
truncation, CRC_EXTRA, signing with the shared signing state; MAVLink 1 for a
1.0 dialect) and advances the same sequence number; an unsigned frame's
header, truncation and CRC are done in C when the native path runs.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path
from xml.etree import ElementTree

from dnacd.link.signing import badly_signed

try:  # pymavlink uses the same native CRC when it is installed
    from fastcrc import crc16 as _fastcrc16
    _mcrf4xx = _fastcrc16.mcrf4xx
except Exception:  # pragma: no cover - depends on the install
    _mcrf4xx = None

V1 = 0xFE  # MAVLink 1 start marker
V2 = 0xFD  # MAVLink 2 start marker
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_CRC, _BAD, _FOREIGN, _SIG = range(4)  # why FastParser._take_other did not accept a frame (its counts' index)

COMMON_HOT = ("ATTITUDE", "ATTITUDE_TARGET", "ACTUATOR_CONTROL_TARGET", "HEARTBEAT", "SET_ACTUATOR_CONTROL_TARGET")
ROSFLIGHT_HOT = ("HEARTBEAT", "ATTITUDE_QUATERNION")  # + every message of the contract XML
_CONTRACT_XML = Path(__file__).resolve().parent / "rosflight_dnac.xml"


def _framing_module(native):
    """The C framing module for a parser or encoder. ``native``: None, the
    run-time choice (dnacd.link.native); False, none (the pure loop); True,
    the built module (ImportError when there is none); or a module to use."""
    if native is False:
        return None
    if native is None or native is True:
        from dnacd.link import native as choice  # not at import: its self-test builds codecs of this module

        return choice.module() if native is None else choice.load()
    return native


def _crc_table() -> list[int]:
    t = []
    for b in range(256):
        tmp = b
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        t.append(((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF)
    return t


_TABLE = _crc_table()
# seq, sysid, compid, msgid (v2: low 16 bits, high 8 bits) of a frame's header
_HDR2 = struct.Struct("<4xBBBHB").unpack_from
_HDR1 = struct.Struct("<2xBBBB").unpack_from


def crc_x25(data, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC) of ``data`` (bytes-like), from ``crc``."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, crc)
    t = _TABLE
    for b in bytes(data):
        crc = (crc >> 8) ^ t[(b ^ crc) & 0xFF]
    return crc


def contract_names(xml: Path = _CONTRACT_XML) -> tuple[str, ...]:
    """The message names defined in the offset contract's XML (not its include)."""
    try:
        root = ElementTree.parse(xml).getroot()
    except (OSError, ElementTree.ParseError):
        return ()
    return tuple(m.get("name") for m in root.iter("message") if m.get("name"))


def hot_names(dialect) -> tuple[str, ...]:
    """The messages of ``dialect`` the hot path decodes and encodes itself."""
    have = {cls.msgname for cls in dialect.mavlink_map.values()}
    contract = contract_names()
    names = COMMON_HOT
    if contract and all(n in have for n in contract):  # the offset contract's (ROSflight) dialect
        names = names + ROSFLIGHT_HOT + contract
    return tuple(dict.fromkeys(n for n in names if n in have))


class FastMessage:
    """A decoded hot message: its fields as attributes (pymavlink's names and
    values: arrays as lists, uint as int, float as the float32's double),
    plus the frame's sequence number, source and whether its signature verified."""

    __slots__ = ("_seq", "_src", "_comp", "_signed")
    _type = ""
    _id = 0
    _fieldnames: tuple = ()

    def get_type(self) -> str:
        return self._type

    def get_msgId(self) -> int:
        return self._id

    def get_srcSystem(self) -> int:
        return self._src

    def get_srcComponent(self) -> int:
        return self._comp

    def get_seq(self) -> int:
        return self._seq

    def get_signed(self) -> bool:
        return self._signed

    def get_fieldnames(self) -> list:
        return list(self._fieldnames)

    def to_dict(self) -> dict:
        d = {"mavpackettype": self._type}
        for a in self._fieldnames:
            d[a] = getattr(self, a)
        return d

    def __repr__(self) -> str:
        return f"{self._type} {self.to_dict()}"


def _layout(cls):
    """(wire tuple index, array length) of each field in the constructor's order, as pymavlink's decode maps them."""
    lengths = cls.lengths
    out = []
    for i, name in enumerate(cls.fieldnames):
        order = cls.orders[i]
        out.append((name, sum(lengths[:order]), lengths[order]))
    return out


def compilable(cls) -> bool:
    """True for a generated message class the hot path can take (no char fields)."""
    return all(not t.startswith("char") for t in cls.fieldtypes)


def compile_message(cls):
    """A :class:`FastMessage` subclass for pymavlink class ``cls``; its
    ``_make(seq, src, comp, signed, t)`` builds one from the unpacked wire tuple."""
    lay = _layout(cls)
    names = [n for n, _, _ in lay]
    body = ["def _make(seq, src, comp, signed, t):", "    m = new(M)",
            "    m._seq = seq", "    m._src = src", "    m._comp = comp", "    m._signed = signed"]
    for name, tip, n in lay:
        # pymavlink: a length-1 field is a scalar, a longer one a list
        v = f"t[{tip}]" if n == 1 else "[" + ", ".join(f"t[{tip + k}]" for k in range(n)) + "]"
        body.append(f"    m.{name} = {v}")
    body.append("    return m")
    M = type(f"Fast_{cls.msgname}", (FastMessage,), {"__slots__": tuple(names), "_type": cls.msgname,
                                                     "_id": cls.id, "_fieldnames": tuple(names)})
    ns = {"new": object.__new__, "M": M}
    exec("\n".join(body), ns)  # generated from the class's layout: one attribute store per field, no loop
    M._make = staticmethod(ns["_make"])
    return M


def compile_packer(cls):
    """``pack(*args)`` -> payload bytes, args as ``cls``'s constructor takes
    them (arrays as sequences), in the wire order pymavlink's pack uses."""
    lay = {n: (tip, k) for n, tip, k in _layout(cls)}
    args = [f"a{i}" for i in range(len(cls.fieldnames))]
    wire = []
    for name in cls.ordered_fieldnames:
        i = cls.fieldnames.index(name)
        n = lay[name][1]
        wire.extend([args[i]] if n == 1 else [f"{args[i]}[{k}]" for k in range(n)])
    src = f"def pack({', '.join(args)}):\n    return S({', '.join(wire)})"
    ns = {"S": cls.unpacker.pack}
    exec(src, ns)
    pack = ns["pack"]
    getters = compile_getter(cls)
    return pack, getters


def compile_getter(cls):
    """``args(msg)`` -> the constructor arguments of a pymavlink message object."""
    ns: dict = {}
    exec("def args(m):\n    return (" + "".join(f"m.{n}, " for n in cls.fieldnames) + ")", ns)
    return ns["args"]


class _Hot:
    __slots__ = ("M", "size", "extra", "extra_int", "unpack_from", "unpack", "cls", "pad")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.M = compile_message(cls)
        self.size = cls.unpacker.size
        self.extra = bytes([cls.crc_extra])
        self.extra_int = cls.crc_extra
        self.unpack_from = cls.unpacker.unpack_from
        self.unpack = cls.unpacker.unpack
        # pad[n]: the zeros a payload truncated to n bytes lacks (made once, not per frame)
        self.pad = [bytes(self.size - n) for n in range(self.size)]


class FastParser:
    """The receive half (see the module's contract). ``mav``: the link's
    pymavlink MAVLink object (its signing state, its decode for the other
    messages); ``dialect``: its module; ``target_system/target_component``:
    the only sender accepted; ``datagram``: bytes left at the end of one
    parse() are a bad frame, not the start of the next (UDP).

    ``parse`` returns (messages, counts): counts is None, or a tuple
    (crc_errors, bad_frames, foreign_frames, signing_rejected, seqs) of this
    call, seqs the accepted frames' sequence numbers in order, applied by the
    caller in one go (statistics batched per buffer)."""

    def __init__(self, mav, dialect, *, target_system: int, target_component: int, datagram: bool,
                 names: tuple[str, ...] | None = None, native: bool | None = None) -> None:
        self.mav = mav
        self.dialect = dialect
        self.target_system = target_system
        self.target_component = target_component
        self.datagram = datagram
        self._pending = b""
        self.hot: dict[int, _Hot] = {}
        by_name = {cls.msgname: cls for cls in dialect.mavlink_map.values()}
        for n in (hot_names(dialect) if names is None else names):
            cls = by_name.get(n)
            if cls is not None and compilable(cls):
                self.hot[cls.id] = _Hot(cls)
        self._ignore_crc = bool(dialect.MAVLINK_IGNORE_CRC)
        self._crc = _mcrf4xx or crc_x25  # the CRC of a bytes-like from an initial value (native when installed)
        self._mav_error = dialect.MAVError
        mod = _framing_module(native)
        self._scanner = None if mod is None else mod.Scanner(
            [(mid, h.extra_int, h.size, h.cls.unpacker.format, h.M._make) for mid, h in self.hot.items()],
            target_system, target_component, self._ignore_crc)

    @property
    def path(self) -> str:
        """"native" when the C scanner frames this link's hot messages, else "pure"."""
        return "pure" if self._scanner is None else "native"

    def reset(self) -> None:
        self._pending = b""

    def pending(self) -> int:
        """Bytes held for the next parse (a frame's start)."""
        return len(self._pending)

    def parse(self, data):
        if self._scanner is not None and self.mav.signing.secret_key is None:
            return self._parse_native(data)
        buf = self._pending + data if self._pending else data
        n = len(buf)
        i = 0
        out = []
        crc_err = bad = foreign = sig_rej = 0
        slow = None  # the rejections of messages that are not hot (_take_other's counts)
        seqs = []
        hot = self.hot
        ts = self.target_system
        tc = self.target_component
        signing = self.mav.signing
        key = signing.secret_key
        crcf = self._crc
        table = _TABLE
        while i < n:
            b0 = buf[i]
            if b0 == V2:
                hl = 10
            elif b0 == V1:
                hl = 6
            else:  # a run of non-marker bytes: one BAD_DATA "Bad prefix" in pymavlink
                j = i + 1
                while j < n and buf[j] != V1 and buf[j] != V2:
                    j += 1
                bad += 1
                i = j
                continue
            if n - i < 3:
                break
            mlen = buf[i + 1]
            flags = buf[i + 2] if hl == 10 else 0
            size = mlen + hl + 2
            if flags & IFLAG_SIGNED:
                size += SIGNATURE_LEN
            if n - i < size:
                break
            start = i
            i += size
            if flags & ~IFLAG_SIGNED:  # unknown incompatibility flags: "invalid incompat_flags"
                bad += 1
                continue
            # The header's fields by one precompiled unpack (the whole frame is in buf
            # here): cheaper than indexing bytes one by one.
            if hl == 10:
                seq, src, comp, mid, mid_hi = _HDR2(buf, start)
                mid |= mid_hi << 16
            else:
                seq, src, comp, mid = _HDR1(buf, start)
            h = hot.get(mid)
            if h is None:  # every other message: pymavlink's own decode of the frame
                if slow is None:
                    slow = [0, 0, 0, 0]
                if not self._take_other(buf, start, i, out, seqs, slow):
                    self._pending = b""  # what Codec did on a pymavlink bug: this whole buffer is one bad frame
                    return [], (0, 1, 0, 0, ())
                continue
            pend = start + hl + mlen  # payload end = CRC start
            # a slice of the frame (~50 bytes) costs less than a memoryview made, sliced and released
            c = crcf(buf[start + 1:pend], 0xFFFF)
            c = (c >> 8) ^ table[(h.extra_int ^ c) & 0xFF]  # + CRC_EXTRA, one table step
            if c != buf[pend] | (buf[pend + 1] << 8) and not self._ignore_crc:
                crc_err += 1
                continue
            sig_ok = False
            if flags & IFLAG_SIGNED:
                signing.sig_count += 1
            if key is not None:
                if flags & IFLAG_SIGNED:
                    sig_ok = self.mav.check_signature(bytearray(buf[start:i]), src, comp)
                    accept = sig_ok
                    if sig_ok:
                        signing.goodsig_count += 1
                    else:
                        signing.badsig_count += 1
                    if not accept and signing.allow_unsigned_callback is not None:
                        accept = signing.allow_unsigned_callback(self.mav, mid)
                        if accept:
                            signing.unsigned_count += 1
                        else:
                            signing.reject_count += 1
                elif signing.allow_unsigned_callback is not None:
                    accept = signing.allow_unsigned_callback(self.mav, mid)
                    if accept:
                        signing.unsigned_count += 1
                    else:
                        signing.reject_count += 1
                else:
                    accept = False
                if not accept:
                    sig_rej += 1
                    continue
            if src != ts or comp != tc:
                foreign += 1
                continue
            if key is not None and (flags & IFLAG_SIGNED) and not sig_ok:
                sig_rej += 1  # a signature that did not verify is never accepted (signing.py's policy)
                continue
            if mlen >= h.size:
                t = h.unpack_from(buf, start + hl)
            else:  # MAVLink 2 zero-truncated payload: zero padded, as pymavlink does
                t = h.unpack(bytes(buf[start + hl:pend]) + h.pad[mlen])
            seqs.append(seq)
            out.append(h.M._make(seq, src, comp, sig_ok, t))
        return self._result(buf, i, out, seqs, crc_err, bad, foreign, sig_rej, slow)

    def _parse_native(self, data):
        """parse() by the C scanner (a link without a signing key; same results)."""
        buf = self._pending + data if self._pending else data
        out = []
        seqs = []
        scan = self._scanner.scan
        i, crc_err, bad, foreign, signed, end = scan(buf, 0, out, seqs)
        if signed:
            self.mav.signing.sig_count += signed
        slow = None
        if end >= 0:
            slow = [0, 0, 0, 0]
            while end >= 0:  # a frame that is not hot, from i to end: pymavlink's decode, then scan on
                if not self._take_other(buf, i, end, out, seqs, slow):
                    self._pending = b""  # a pymavlink bug: this whole buffer is one bad frame (as parse())
                    return [], (0, 1, 0, 0, ())
                i, c, b, f, signed, end = scan(buf, end, out, seqs)
                crc_err += c
                bad += b
                foreign += f
                if signed:
                    self.mav.signing.sig_count += signed
        return self._result(buf, i, out, seqs, crc_err, bad, foreign, 0, slow)

    def _result(self, buf, i: int, out: list, seqs: list, crc_err: int, bad: int, foreign: int, sig_rej: int,
                slow: list | None):
        """parse()'s return, both paths: the bytes from i kept (_keep), the rejections of
        the messages that are not hot (``slow``, _take_other's counts) added."""
        bad += self._keep(buf, i, len(buf))
        if slow is not None:
            crc_err += slow[_CRC]
            bad += slow[_BAD]
            foreign += slow[_FOREIGN]
            sig_rej += slow[_SIG]
        if crc_err or bad or foreign or sig_rej or seqs:
            return out, (crc_err, bad, foreign, sig_rej, seqs)
        return out, None

    def _take_other(self, buf, start: int, end: int, out: list, seqs: list, counts: list) -> bool:
        """The frame buf[start:end] of a message that is not hot, by pymavlink's
        decode: appended to out (its sequence number to seqs) when accepted,
        else counted in counts[_CRC | _BAD | _FOREIGN | _SIG]. False when
        pymavlink raised something other than its MAVError (a bug of its own)."""
        try:
            m = self.mav.decode(bytearray(buf[start:end]))
        except self._mav_error as e:
            reason = e.message
            counts[_CRC if "CRC" in reason else (_SIG if "signature" in reason else _BAD)] += 1
            return True
        except Exception:
            return False
        if m.get_srcSystem() != self.target_system or m.get_srcComponent() != self.target_component:
            counts[_FOREIGN] += 1
        elif self.mav.signing.secret_key is not None and badly_signed(m):
            counts[_SIG] += 1
        else:
            seqs.append(m.get_seq())
            out.append(m)
        return True

    def _keep(self, buf, i: int, n: int) -> int:
        """The bytes from i on (a frame's start, n - i < its size) held for the
        next parse, or on a datagram link dropped as one bad frame (returns 1)."""
        if i < n:
            if self.datagram:
                self._pending = b""
                return 1  # a frame cut short inside this datagram
            self._pending = bytes(buf[i:])
        elif self._pending:
            self._pending = b""
        return 0


class FastEncoder:
    """The send half: ``pack(cls, args)`` -> the frame's bytes for a hot
    class (None for any other), exactly as ``mav.send(cls(*args))`` would
    write them, advancing mav.seq and signing with mav.signing."""

    def __init__(self, mav, dialect, names: tuple[str, ...] | None = None, native: bool | None = None) -> None:
        self.mav = mav
        self.v2 = float(dialect.WIRE_PROTOCOL_VERSION) == 2.0
        mod = _framing_module(native)
        self._frame_c = None if mod is None else mod.frame  # the unsigned frame in C (same bytes)
        self._packers: dict = {}
        by_name = {cls.msgname: cls for cls in dialect.mavlink_map.values()}
        for n in (hot_names(dialect) if names is None else names):
            cls = by_name.get(n)
            if cls is not None and compilable(cls):
                pack, args = compile_packer(cls)
                self._packers[cls] = (pack, args, cls.id, cls.crc_extra)
        self._h2 = struct.Struct("<BBBBBBBHB").pack
        self._h1 = struct.Struct("<BBBBBB").pack
        self._sig = struct.Struct("<BQ").pack
        self._h = struct.Struct("<H").pack
        self._crc = _mcrf4xx or crc_x25  # as FastParser's: native when installed

    def knows(self, cls) -> bool:
        return cls in self._packers

    def pack(self, cls, args) -> bytes | None:
        p = self._packers.get(cls)
        if p is None:
            return None
        pack, _, mid, extra = p
        return self._frame(pack(*args), mid, extra)

    def pack_message(self, msg) -> bytes | None:
        """The frame of a pymavlink message object of a hot class (None otherwise)."""
        p = self._packers.get(msg.__class__)
        if p is None:
            return None
        pack, args, mid, extra = p
        return self._frame(pack(*args(msg)), mid, extra)

    def _frame(self, payload: bytes, mid: int, extra: int) -> bytes:
        mav = self.mav
        signing = mav.signing
        fc = self._frame_c
        if fc is not None and not signing.sign_outgoing:
            frame = fc(payload, mav.seq, mav.srcSystem, mav.srcComponent, mid, extra, self.v2)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(frame)
            return frame
        if self.v2:
            plen = len(payload)
            while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 trailing-zero truncation
                plen -= 1
            if plen != len(payload):
                payload = payload[:plen]
            sign = signing.sign_outgoing
            hdr = self._h2(V2, plen, IFLAG_SIGNED if sign else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                           mid & 0xFFFF, mid >> 16)
        else:
            sign = False
            hdr = self._h1(V1, len(payload), mav.seq, mav.srcSystem, mav.srcComponent, mid)
        body = hdr + payload
        crc = self._crc(body[1:], 0xFFFF)  # a bytes slice: cheaper than a memoryview for ~50 bytes
        crc = (crc >> 8) ^ _TABLE[(extra ^ crc) & 0xFF]  # + CRC_EXTRA, one table step (as the parser)
        frame = body + self._h(crc)  # little-endian, as bytes((crc & 0xFF, crc >> 8))
        if sign:
            frame += self._sig(signing.link_id, signing.timestamp)[:7]
            h = hashlib.sha256(signing.secret_key)
            h.update(frame)
            frame += h.digest()[:6]
            signing.timestamp += 1
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame
