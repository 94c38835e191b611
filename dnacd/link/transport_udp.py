"""UDP transport on asyncio's DatagramProtocol.

``udpout``: a connected socket to HOST:PORT from an ephemeral port.
``udpin``: listen on HOST:PORT (0 = any free port) and send to every peer
heard within ``peer_timeout_s`` (monotonic clock).

Incoming datagrams go straight to ``on_data(data, t_ns)`` inside the protocol
callback (t_ns = perf_counter_ns at arrival), so a reply can go out without a
queue hop.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Callable

from .endpoint import Endpoint

log = logging.getLogger("dnacd.link")


class UdpTransport(asyncio.DatagramProtocol):
    """One UDP endpoint; ``send`` never blocks (the OS drops on a full buffer)."""

    def __init__(self, endpoint: Endpoint, on_data: Callable[[bytes, int], None], *,
                 peer_timeout_s: float = 5.0, on_error: Callable[[Exception], None] | None = None) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.on_error = on_error
        self.peer_timeout_s = peer_timeout_s
        self.transport: asyncio.DatagramTransport | None = None
        self.peers: dict[tuple, float] = {}
        self.bound = ""
        self.send_errors = 0
        self.up = False

    async def open(self) -> str:
        """Open the socket; return the bound endpoint string."""
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpout":
            await loop.create_datagram_endpoint(lambda: self, remote_addr=(ep.host, ep.port))
        else:
            await loop.create_datagram_endpoint(lambda: self, local_addr=(ep.host, ep.port))
        host, port = self.transport.get_extra_info("sockname")[:2]
        self.bound = f"{ep.kind}:{host}:{port}" if ep.kind == "udpin" else f"udpout:{ep.host}:{ep.port}"
        self.up = True
        return self.bound

    # -- asyncio callbacks ----------------------------------------------------
    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        t_ns = time.perf_counter_ns()
        if self.endpoint.kind == "udpin":
            self.peers[addr] = time.monotonic()
        self.on_data(data, t_ns)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on udpout while the vehicle is not up yet: harmless.
        self.send_errors += 1
        if self.on_error is not None:
            self.on_error(exc)

    def connection_lost(self, exc) -> None:
        self.up = False

    # -- API ----------------------------------------------------------------
    def send(self, data: bytes) -> None:
        tr = self.transport
        if tr is None or tr.is_closing():
            self.send_errors += 1
            return
        if self.endpoint.kind == "udpout":
            tr.sendto(data)
            return
        now = time.monotonic()
        stale = None
        for addr, seen in self.peers.items():
            if now - seen <= self.peer_timeout_s:
                tr.sendto(data, addr)
            else:
                stale = stale or []
                stale.append(addr)
        if stale:
            for addr in stale:
                del self.peers[addr]

    def check(self) -> None:
        """Periodic health check (nothing to do for UDP)."""

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
        self.up = False
