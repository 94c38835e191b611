"""MAVLink 2 codec for sim_link: pymavlink's generated classes, no mavutil.

Contract:

- :class:`Encoder` turns message objects (built with ``Encoder.mav.<name>_encode``)
  into MAVLink 2 frames (bytes) from system 1 component 1, keeping the sequence
  number. It never does I/O.
- :class:`Decoder` turns a byte stream (UDP datagrams or serial chunks, in any
  split) into messages. It never raises on bad input: frames with a bad CRC,
  bad prefix bytes or unknown ids are counted in ``bad_frames`` and skipped.

Both wrap ``pymavlink.dialects.v20.common.MAVLink`` (the common dialect).

Signing (optional, MAVLink 2): ``Encoder.sign_with(key)`` signs every frame;
``Decoder(signing_key=key, signing_required=True)`` drops unsigned frames and
frames whose signature or timestamp does not verify, counting them in
``signing_rejected`` (a vehicle that requires signing must not act on them).
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

_EPOCH_2015 = 1420070400  # MAVLink signing epoch [unix s]


def signing_timestamp() -> int:
    """Now as a MAVLink 2 signing timestamp [10 us since 2015-01-01]."""
    return int((time.time() - _EPOCH_2015) * 100_000)


def read_key_file(path: str) -> bytes:
    """A 32-byte signing key from a file: 32 raw bytes or 64 hex characters."""
    with open(path, "rb") as f:
        data = f.read()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"signing key file {path}: need 32 raw bytes or 64 hex characters, got {len(data)} bytes")

SYSTEM_ID = 1
COMPONENT_ID = 1


class _Sink:
    """A file-like object that keeps the last frame pymavlink wrote."""

    __slots__ = ("frame",)

    def __init__(self) -> None:
        self.frame = b""

    def write(self, buf: bytes) -> None:
        self.frame = bytes(buf)


class Encoder:
    """Encodes messages into MAVLink 2 frames from ``(system, component)``."""

    def __init__(self, system: int = SYSTEM_ID, component: int = COMPONENT_ID) -> None:
        self._sink = _Sink()
        self.mav = mavlink.MAVLink(self._sink, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True

    def sign_with(self, key: bytes, link_id: int = 0) -> None:
        """Sign every following frame with ``key`` (32 bytes)."""
        self.mav.signing.secret_key = bytes(key)
        self.mav.signing.link_id = int(link_id)
        self.mav.signing.sign_outgoing = True
        self.mav.signing.timestamp = signing_timestamp()

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        """One complete MAVLink 2 frame for ``msg`` (advances the sequence number)."""
        self.mav.send(msg)
        return self._sink.frame


class Decoder:
    """Incremental MAVLink parser that counts and skips bad frames."""

    def __init__(self, signing_key: bytes | None = None, signing_required: bool = False) -> None:
        self.mav = mavlink.MAVLink(None)
        # robust_parsing: bad bytes come back as MAVLink_bad_data instead of raising.
        self.mav.robust_parsing = True
        self.bad_frames = 0
        self.messages = 0
        self.signing_rejected = 0
        if signing_key is not None:
            self.mav.signing.secret_key = bytes(signing_key)
            # New streams must be at most a minute older than now (replays are refused).
            self.mav.signing.timestamp = signing_timestamp()
            self.mav.signing.allow_unsigned_callback = None if signing_required else (lambda _m, _id: True)

    def feed(self, data: bytes, datagram: bool = False) -> list[mavlink.MAVLink_message]:
        """Good messages contained in ``data`` (plus any bytes buffered before).

        ``datagram=True`` (UDP): ``data`` is self-contained; bytes left over
        from an earlier datagram (a truncated or corrupted frame) are dropped
        and counted first, so one bad datagram cannot swallow the next.
        """
        if datagram and self.mav.buf_len() > 0:
            self.bad_frames += 1
            self._reset()
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # noqa: BLE001 - a parser bug must not kill the vehicle
            self.bad_frames += 1
            self._reset()
            return []
        if datagram and self.mav.buf_len() > 0:
            self.bad_frames += 1  # a frame cut short inside this datagram
            self._reset()
        if not msgs:
            return []
        good = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data) or m.get_type() == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")):
                    self.signing_rejected += 1
                else:
                    self.bad_frames += 1
            else:
                self.messages += 1
                good.append(m)
        return good


    def _reset(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2


def msg_id(name: str) -> int:
    """MAVLink message id of message ``name`` (e.g. "ATTITUDE"); ValueError if unknown."""
    key = "MAVLINK_MSG_ID_" + name.upper()
    try:
        return getattr(mavlink, key)
    except AttributeError:
        raise ValueError(f"unknown MAVLink message name {name!r}") from None


def msg_name(mid: int) -> str | None:
    """Message name of id ``mid`` or None if the common dialect does not know it."""
    cls = mavlink.mavlink_map.get(int(mid))
    return None if cls is None else cls.msgname
