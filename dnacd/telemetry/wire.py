"""Framing of the parent <-> telemetry-worker stream (no rerun here).

Contract: a message is any picklable object, sent as a 4-byte big-endian
length followed by its pickle. :func:`frame` builds those bytes;
:class:`Reader` accumulates received bytes and yields whole messages, never
a partial one. Both ends use a ``socket.socketpair`` (SOCK_STREAM): the
parent writes non-blocking (a partial write leaves the rest of the frame in
its out-buffer, so the stream never tears) and the worker reads blocking.
"""

from __future__ import annotations

import pickle
import struct

_HDR = struct.Struct("!I")
MAX_MESSAGE_BYTES = 256 * 1024 * 1024  # a larger length means a corrupt stream


class WireError(RuntimeError):
    """The byte stream is corrupt (bad length)."""


def frame(msg) -> bytes:
    """Length-prefixed pickle of ``msg``."""
    body = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
    return _HDR.pack(len(body)) + body


class Reader:
    """Accumulates bytes; :meth:`messages` returns the complete messages so far."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    def messages(self) -> list:
        out = []
        buf = self._buf
        while len(buf) >= _HDR.size:
            (n,) = _HDR.unpack_from(buf)
            if n > MAX_MESSAGE_BYTES:
                raise WireError(f"telemetry wire: message length {n} > {MAX_MESSAGE_BYTES}")
            if len(buf) < _HDR.size + n:
                break
            out.append(pickle.loads(bytes(buf[_HDR.size:_HDR.size + n])))
            del buf[:_HDR.size + n]
        return out
