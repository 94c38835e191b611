"""A loopback (or given host's) port that is free right now.

Contract: :func:`free_port` binds port 0 on ``host`` (TCP, or UDP with
``udp=True``), reads the port the kernel chose and closes the socket. Tiny
race: another process may take it before the caller binds it.
"""

from __future__ import annotations

import socket


def free_port(host: str = "127.0.0.1", *, udp: bool = False) -> int:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]
