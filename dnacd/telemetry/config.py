"""The ``[telemetry]`` config section, declared once as a frozen dataclass.

Contract: :class:`TelemetryConfig` is the section's schema (units, ranges,
docs as field metadata, see :mod:`dnacd.core.params`); constructing one, or
``parse_table(TelemetryConfig, table)``, validates it and raises
:class:`~dnacd.core.params.ConfigError` naming the key, the bad value and what
is allowed. dnacd.config validates the section with it when the config is
loaded, so the telemetry receives a validated dataclass.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from dnacd.core.params import Params, param

MODES = ("off", "spawn", "connect", "serve", "save")


class TelemetryError(RuntimeError):
    """The telemetry sink could not be opened; the message says why and what to do.

    (Defined here, not in :mod:`.sink`, so the daemon can name it without importing rerun.)
    """


def _viewer_url(url: str) -> str | None:
    """(rerun+http://HOST:PORT/proxy; scheme rerun://, rerun+http:// or rerun+https://)"""
    if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")) or not url.rstrip("/").endswith("/proxy"):
        return "must look like rerun+http://HOST:PORT/proxy"
    return None


def _ip_address(bind: str) -> str | None:
    """(an IP address: 127.0.0.1 = this machine only, 0.0.0.0 = all interfaces)"""
    try:
        ipaddress.ip_address(bind)
    except ValueError:
        return "not an IP address"
    return None


def _file_path(path: str) -> str | None:
    """(a non-empty file path, e.g. dnacd.rrd)"""
    return None if path else "empty"


@dataclass(frozen=True)
class TelemetryConfig(Params):
    """Validated ``[telemetry]`` settings (the control loop never waits for telemetry)."""

    SECTION = "telemetry"

    mode: str = param("off", unit="", choices=MODES,
                      doc="Live logging to rerun: off, spawn (a local viewer), connect (stream to a viewer "
                          "at url), serve (host a gRPC server and web viewer on bind), save (an .rrd at path).")
    url: str = param("rerun+http://127.0.0.1:9876/proxy", unit="", check=_viewer_url,
                     doc="mode=connect: the rerun viewer's gRPC URL.")
    bind: str = param("127.0.0.1", unit="", check=_ip_address,
                      doc="mode=serve: address the gRPC and web servers bind (rerun itself would bind "
                          "all interfaces).")
    grpc_port: int = param(9876, unit="TCP port", range=(0, 65535),
                           doc="mode=serve and spawn: gRPC port (0: pick a free one).")
    web_port: int = param(9090, unit="TCP port", range=(0, 65535),
                          doc="mode=serve: web viewer port (0: pick a free one).")
    path: str = param("dnacd.rrd", unit="", check=_file_path, doc="mode=save: recording file.")
    rate_hz: float = param(10.0, unit="Hz", range=(0.1, 1000.0),
                           doc="Rate the sender flushes buffered samples to rerun (the viewer updates at "
                               "this rate; each flush costs the telemetry worker a few ms of CPU, see "
                               "docs/telemetry.md).")
    buffer_steps: int = param(20000, unit="samples", range=(10, 10_000_000),
                              doc="Ring size per telemetry stream; older samples are dropped (and counted) "
                                  "when the sender falls behind by more than this.")

    def check(self) -> None:
        if self.mode == "serve" and self.grpc_port != 0 and self.grpc_port == self.web_port:
            raise self.fail("web_port", f"must differ from telemetry.grpc_port={self.grpc_port!r}")
