"""Endpoint strings, per the team interface (like mavlink-router's).

``udpin:HOST:PORT``   listen on HOST:PORT, reply to every peer heard recently
                      (port 0 = pick a free port; the bound one is reported);
``udpout:HOST:PORT``  send to HOST:PORT from an ephemeral port;
``serial:DEVICE:BAUD`` a serial device, e.g. ``serial:/dev/ttyACM0:921600``.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

KINDS = ("udpin", "udpout", "serial")
BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
         1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)


class EndpointError(ValueError):
    """A malformed endpoint string; the message names it and the allowed forms."""


@dataclass(frozen=True)
class Endpoint:
    """kind: udpin|udpout|serial; host/port for UDP; device/baud for serial."""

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
    """Parse an endpoint string; raise EndpointError naming what is wrong."""
    forms = "udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"
    if not isinstance(text, str) or ":" not in text:
        raise EndpointError(f"endpoint {text!r}: expected {forms}")
    kind, rest = text.split(":", 1)
    if kind not in KINDS:
        raise EndpointError(f"endpoint {text!r}: unknown kind {kind!r}; expected {forms}")
    if ":" not in rest:
        raise EndpointError(f"endpoint {text!r}: missing {'BAUD' if kind == 'serial' else 'PORT'}; expected {forms}")
    # rsplit: serial device paths never contain ':' at the end, IPv6 is not supported here.
    left, num = rest.rsplit(":", 1)
    try:
        n = int(num)
    except ValueError:
        raise EndpointError(f"endpoint {text!r}: {num!r} is not a number") from None
    if kind == "serial":
        if not left.startswith("/"):
            raise EndpointError(f"endpoint {text!r}: device {left!r} must be an absolute path")
        if n not in BAUDS:
            raise EndpointError(f"endpoint {text!r}: baud {n} not one of {', '.join(map(str, BAUDS))}")
        return Endpoint("serial", device=left, baud=n)
    try:
        ipaddress.IPv4Address(left)
    except ValueError:
        raise EndpointError(f"endpoint {text!r}: host {left!r} is not an IPv4 address") from None
    if not 0 <= n <= 65535 or (kind == "udpout" and n == 0):
        raise EndpointError(f"endpoint {text!r}: port {n} out of range "
                            f"({'1' if kind == 'udpout' else '0'}..65535)")
    return Endpoint(kind, host=left, port=n)
