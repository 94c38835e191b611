"""Byte transports for sim_link: UDP (listen or send) and serial, on asyncio.

Endpoint strings (agreed across the team, see docs):

- ``udpin:HOST:PORT``: listen on HOST:PORT and reply to every peer heard from in
  the last ``PEER_TIMEOUT_S`` seconds (wall time). PORT 0 picks a free port;
  ``Transport.endpoint`` then names the bound one.
- ``udpout:HOST:PORT``: send to HOST:PORT from an ephemeral port; replies come
  back to that port.
- ``serial:DEVICE:BAUD``: a tty (or one end of a pty pair), raw 8N1, no flow
  control.

Contract of every transport: ``await open()``; ``send(frame)`` writes one
MAVLink frame (or several back to back, ``send_batch``) to every current peer (never blocks; a frame that cannot be
written now is dropped and counted in ``stats["tx_dropped"]``, like a radio);
received bytes are handed to ``on_data(data, peer)`` as they arrive;
``has_peer()`` says whether anybody is there to send to; ``close()``.
A transport knows nothing of MAVLink.
"""

from __future__ import annotations

import asyncio
import os
import socket
import termios
import time
from dataclasses import dataclass
from typing import Callable

MAX_DATAGRAM = 1200  # [bytes] frames of one tick packed into one UDP datagram up to this
PEER_TIMEOUT_S = 5.0  # udpin: a peer silent for longer stops getting packets [s, wall]


@dataclass(frozen=True)
class Endpoint:
    """A parsed endpoint string: kind is 'udpin', 'udpout' or 'serial'."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``serial:DEVICE:BAUD``.

    Raises ValueError naming the bad part and what is allowed.
    """
    if not isinstance(text, str) or ":" not in text:
        raise ValueError(
            f"endpoint {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"
        )
    kind, rest = text.split(":", 1)
    if kind in ("udpin", "udpout"):
        host, sep, port_s = rest.rpartition(":")
        if not sep or not host:
            raise ValueError(f"endpoint {text!r}: expected {kind}:HOST:PORT")
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"endpoint {text!r}: port {port_s!r} is not an integer") from None
        if not 0 <= port <= 65535 or (kind == "udpout" and port == 0):
            raise ValueError(f"endpoint {text!r}: port {port} out of range (udpin 0..65535, udpout 1..65535)")
        return Endpoint(kind, host=host, port=port)
    if kind == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep or not device:
            raise ValueError(f"endpoint {text!r}: expected serial:DEVICE:BAUD")
        try:
            baud = int(baud_s)
        except ValueError:
            raise ValueError(f"endpoint {text!r}: baud {baud_s!r} is not an integer") from None
        if not hasattr(termios, f"B{baud}"):
            raise ValueError(f"endpoint {text!r}: baud {baud} is not a standard termios rate")
        return Endpoint("serial", device=device, baud=baud)
    raise ValueError(f"endpoint {text!r}: kind {kind!r} not one of udpin, udpout, serial")


OnData = Callable[[bytes, object], None]


class Transport:
    """Base: stats and the callback; subclasses implement the I/O."""

    datagram = False  # True: each received chunk is self-contained (UDP)

    def __init__(self, ep: Endpoint, on_data: OnData) -> None:
        self.ep = ep
        self.on_data = on_data
        self.endpoint = str(ep)
        self.stats = {"tx_frames": 0, "tx_bytes": 0, "tx_dropped": 0, "rx_chunks": 0, "rx_bytes": 0}

    async def open(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def send(self, frame: bytes) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def send_batch(self, frames: list[bytes]) -> None:
        """Send several frames at once; UDP packs them into as few datagrams
        as fit ``MAX_DATAGRAM`` bytes (as PX4 does), serial writes them back to back."""
        buf = b""
        for f in frames:
            if buf and len(buf) + len(f) > MAX_DATAGRAM:
                self._send_packed(buf, 1)
                buf = b""
            buf += f
        if buf:
            self._send_packed(buf, 1)

    def _send_packed(self, buf: bytes, nframes: int) -> None:
        self.send(buf)

    def has_peer(self) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def _rx(self, data: bytes, peer: object) -> None:
        self.stats["rx_chunks"] += 1
        self.stats["rx_bytes"] += len(data)
        self.on_data(data, peer)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: "UdpTransport") -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr) -> None:
        self.owner._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on udpout while nobody listens: normal, not fatal.
        self.owner.icmp_errors += 1


class UdpTransport(Transport):
    """udpin (listen, reply to recent peers) or udpout (send to one address)."""

    datagram = True  # each received chunk holds whole frames

    def __init__(self, ep: Endpoint, on_data: OnData) -> None:
        super().__init__(ep, on_data)
        self._tr: asyncio.DatagramTransport | None = None
        self._peers: dict[tuple, float] = {}  # addr -> last heard [s, monotonic wall]
        self.icmp_errors = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        if self.ep.kind == "udpin":
            self._tr, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(self.ep.host, self.ep.port), family=socket.AF_INET
            )
            host, port = self._tr.get_extra_info("sockname")[:2]
            self.endpoint = f"udpin:{host}:{port}"
        else:
            self._tr, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self),
                local_addr=("127.0.0.1" if self.ep.host.startswith("127.") else "0.0.0.0", 0),
                family=socket.AF_INET,
            )
            self._dest = (socket.gethostbyname(self.ep.host), self.ep.port)

    def _datagram(self, data: bytes, addr) -> None:
        if self.ep.kind == "udpin":
            self._peers[addr] = time.monotonic()
        self._rx(data, addr)

    def live_peers(self) -> list[tuple]:
        """Addresses frames are sent to now."""
        if self.ep.kind == "udpout":
            return [self._dest]
        now = time.monotonic()
        for a in [a for a, t in self._peers.items() if now - t > PEER_TIMEOUT_S]:
            del self._peers[a]
        return list(self._peers)

    def has_peer(self) -> bool:
        return bool(self.live_peers())

    def send(self, frame: bytes) -> None:
        if self._tr is None or self._tr.is_closing():
            self.stats["tx_dropped"] += 1
            return
        peers = self.live_peers()
        if not peers:
            self.stats["tx_dropped"] += 1
            return
        for addr in peers:
            self._tr.sendto(frame, addr)
            self.stats["tx_frames"] += 1
            self.stats["tx_bytes"] += len(frame)

    def close(self) -> None:
        if self._tr is not None:
            self._tr.close()


class SerialTransport(Transport):
    """A tty opened raw (8N1, no flow control), read with loop.add_reader.

    If the line goes away (EIO/EOF: the pty's other end or a USB adapter
    vanished), the fd is closed and the device path is reopened every
    ``REOPEN_S`` until it is back (counted in ``stats["reopens"]``), like a
    cable unplugged and plugged in again.
    """

    REOPEN_S = 0.5  # [s, wall] between attempts to reopen a lost device

    def __init__(self, ep: Endpoint, on_data: OnData) -> None:
        super().__init__(ep, on_data)
        self._fd: int | None = None
        self._closed = False
        self._retry: asyncio.TimerHandle | None = None
        self.stats["reopens"] = 0
        self.stats["lost"] = 0

    def _open_fd(self) -> int:
        try:
            fd = os.open(self.ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise OSError(e.errno, f"serial device {self.ep.device!r}: {e.strerror}") from None
        try:
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.ep.baud}")
            # cfmakeraw equivalent: no echo, no line discipline, 8 bits, no parity.
            attrs[0] = 0  # iflag
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
            attrs[3] = 0  # lflag
            attrs[4] = speed
            attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as e:
            os.close(fd)
            raise OSError(f"serial device {self.ep.device!r}: cannot set raw mode: {e}") from None
        return fd

    async def open(self) -> None:
        self._fd = self._open_fd()
        asyncio.get_running_loop().add_reader(self._fd, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return
        except OSError:
            self._lost()
            return
        if not data:
            self._lost()
            return
        self._rx(data, "serial")

    def _lost(self) -> None:
        """The line is gone: close it and try to reopen the path later."""
        self.stats["lost"] += 1
        self._drop_fd()
        if not self._closed:
            self._retry = asyncio.get_running_loop().call_later(self.REOPEN_S, self._reopen)

    def _reopen(self) -> None:
        self._retry = None
        if self._closed:
            return
        try:
            self._fd = self._open_fd()
        except OSError:
            self._retry = asyncio.get_running_loop().call_later(self.REOPEN_S, self._reopen)
            return
        self.stats["reopens"] += 1
        asyncio.get_running_loop().add_reader(self._fd, self._readable)

    def _drop_fd(self) -> None:
        if self._fd is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._fd)
            except RuntimeError:
                pass
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def has_peer(self) -> bool:
        return self._fd is not None

    def send(self, frame: bytes) -> None:
        if self._fd is None:
            self.stats["tx_dropped"] += 1
            return
        try:
            n = os.write(self._fd, frame)
        except BlockingIOError:
            # Nobody draining the line: the frame is lost, as on a real UART.
            self.stats["tx_dropped"] += 1
            return
        except OSError:
            self.stats["tx_dropped"] += 1
            self._lost()
            return
        if n < len(frame):
            self.stats["tx_dropped"] += 1  # partial frame: the peer's parser resyncs
        self.stats["tx_frames"] += 1
        self.stats["tx_bytes"] += n

    def close(self) -> None:
        self._closed = True
        if self._retry is not None:
            self._retry.cancel()
            self._retry = None
        self._drop_fd()


def make_transport(endpoint: str | Endpoint, on_data: OnData) -> Transport:
    """The transport for an endpoint string (not opened yet)."""
    ep = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
    if ep.kind == "serial":
        return SerialTransport(ep, on_data)
    return UdpTransport(ep, on_data)
