"""MAVLink framing of one link: dnacd's hot path (fastcodec.py) for the
per-sample messages, pymavlink's generated parser and encoder, without
mavutil, for every other one.

:class:`Codec` turns received bytes into the messages of the one configured
autopilot and messages into bytes. It never blocks and never raises on bad
input: garbage, CRC errors, rejected signatures and frames from any other
system/component are counted in :class:`~dnacd.link.stats.LinkStats` and dropped.
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import common as mavlink2

from dnacd.link.fastcodec import FastEncoder, FastParser
from dnacd.link.signing import badly_signed, setup_signing
from dnacd.link.stats import LinkStats

log = logging.getLogger("dnacd.link")

BAD_DATA = "BAD_DATA"


class FrameSink:
    """A pymavlink encoder's 'file': keeps the bytes of the last packed message
    (``buf``), so a MAVLink object encodes without doing any I/O."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf = bytes(data)  # no copy when pymavlink already hands over bytes


class Codec:
    """MAVLink 2 codec of one link.

    source_system/source_component: dnacd's ids on outgoing frames;
    target_system/target_component: the autopilot, the only sender accepted;
    signing_key (32 bytes) / signing_link_id / signing_required: see signing.py.
    datagram: True for UDP, where every datagram holds whole frames: bytes left
    over from one datagram (a truncated or hostile frame start) are dropped
    instead of swallowing the next datagram's frames. False for serial, a
    byte stream in which frames do span reads. dialect: the pymavlink module
    (dnacd.link.dialects.load; default MAVLink 2 common); a MAVLink 1 dialect
    cannot sign. signing_timestamp: the first signing timestamp [10 us since
    2015-01-01] (default: the clock's; see signing.start_timestamp).
    fast: False parses and encodes everything with pymavlink (the reference
    the hot path is proved against; same results, slower). native: the hot
    path's framing, None for the run-time choice (dnacd.link.native), False
    for the pure-Python loop, True for the C scanner (see fastcodec.py).
    """

    def __init__(self, *, source_system: int, source_component: int, target_system: int,
                 target_component: int, stats: LinkStats | None = None,
                 signing_key: bytes | None = None, signing_link_id: int = 0,
                 signing_required: bool = False, datagram: bool = False, dialect=mavlink2,
                 signing_timestamp: int | None = None, fast: bool = True, native=None) -> None:
        self.datagram = datagram
        self.dialect = dialect
        self._sink = FrameSink()
        self.mav = dialect.MAVLink(self._sink, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True  # bad bytes become BAD_DATA messages, never exceptions
        self.target_system = target_system
        self.target_component = target_component
        self.stats = stats or LinkStats()
        self.signing = signing_key is not None
        if signing_key is not None:
            if dialect.WIRE_PROTOCOL_VERSION == "1.0":
                raise ValueError("MAVLink 1 cannot sign: the link's dialect is MAVLink 1, remove the signing key")
            setup_signing(self.mav, signing_key, signing_link_id, signing_required, signing_timestamp)
        self.fast = fast
        self._parser = FastParser(self.mav, dialect, target_system=target_system, target_component=target_component,
                                  datagram=datagram, native=native) if fast else None
        self._encoder = FastEncoder(self.mav, dialect, native=native) if fast else None

    @property
    def framing(self) -> dict:
        """{"path": "native" | "pure" | "pymavlink", "reason": why}: how this
        link frames its hot messages (the status document's link.framing)."""
        p = self._parser
        if p is None:
            return {"path": "pymavlink", "reason": "the hot path is off (fast=False)"}
        if p.path == "native":
            if self.signing:
                return {"path": "pure", "reason": "a signing key: signed links frame in Python (fastcodec.py)"}
            return {"path": "native", "reason": "the C scanner (dnacd.link.native)"}
        from dnacd.link import native

        st = native.status()
        return {"path": "pure", "reason": st["reason"] if st["path"] == "pure" else "asked for (native=False)"}

    def decode(self, data: bytes) -> list:
        """Parse received bytes; return the autopilot's accepted messages (in order)."""
        p = self._parser
        if p is None:
            return self.decode_pymavlink(data)
        st = self.stats
        st.bytes_in += len(data)
        try:
            out, counts = p.parse(data)
        except Exception as e:  # a bug on hostile input must not stop the loop
            st.bad_frames += 1
            p.reset()
            log.debug("parser error: %s", e)
            return []
        if counts is not None:  # the buffer's statistics in one go
            crc, bad, foreign, sig, seqs = counts
            st.crc_errors += crc
            st.bad_frames += bad
            st.foreign_frames += foreign
            st.signing_rejected += sig
            if seqs:
                st.seqs(seqs)
        return out

    def decode_pymavlink(self, data: bytes) -> list:
        """decode() by pymavlink's parse_buffer alone (fast=False)."""
        st = self.stats
        st.bytes_in += len(data)
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # a pymavlink bug on hostile input must not stop the loop (a catch-all: counted)
            st.bad_frames += 1
            st.catch_all += 1
            self._reset()
            log.exception("CATCH-ALL: the MAVLink parser raised on %d received bytes", len(data))
            return []
        if self.datagram and self.mav.buf_len() > 0:
            st.bad_frames += 1  # a frame cut short inside this datagram
            self._reset()
        if not msgs:
            return []
        out = []
        for m in msgs:
            if m.get_type() == BAD_DATA:
                reason = m.reason
                if "CRC" in reason:
                    st.crc_errors += 1
                elif "signature" in reason:
                    st.signing_rejected += 1
                else:
                    st.bad_frames += 1
                continue
            if m.get_srcSystem() != self.target_system or m.get_srcComponent() != self.target_component:
                st.foreign_frames += 1
                continue
            if self.signing and badly_signed(m):
                st.signing_rejected += 1
                continue
            st.seq(m.get_seq())
            out.append(m)
        return out

    def _reset(self) -> None:
        if self._parser is not None:
            self._parser.reset()
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = self.dialect.HEADER_LEN_V1 + 2

    def encode(self, msg) -> bytes:
        """Pack a message (signed if signing is on) and return its bytes."""
        e = self._encoder
        if e is not None:
            b = e.pack_message(msg)
            if b is not None:
                self.stats.frames_out += 1
                return b
        self.mav.send(msg)
        st = self.stats
        st.frames_out += 1
        return self._sink.buf

    def pack(self, cls, args: tuple) -> bytes:
        """The bytes of ``cls(*args)`` (a pymavlink message class and its
        constructor's arguments), without building the message object when
        cls is a hot message: the same bytes as encode(cls(*args))."""
        e = self._encoder
        if e is not None:
            b = e.pack(cls, args)
            if b is not None:
                self.stats.frames_out += 1
                return b
        return self.encode(cls(*args))
