"""The ``[telemetry]`` config section, validated into one frozen dataclass.

Contract: :func:`parse_section` takes the raw section (a dict from TOML, or
``{}``) and returns a :class:`TelemetryConfig`, or raises
:class:`TelemetryConfigError` whose message names the key, the bad value and
what is allowed. Missing keys take the defaults below (the same as the
embedded config.toml).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, fields

MODES = ("off", "spawn", "connect", "serve", "save")


class TelemetryConfigError(ValueError):
    """A bad ``[telemetry]`` key or value; the message says which and why."""


class TelemetryError(RuntimeError):
    """The telemetry sink could not be opened; the message says why and what to do.

    (Defined here, not in :mod:`.sink`, so the daemon can name it without importing rerun.)
    """


@dataclass(frozen=True)
class TelemetryConfig:
    """Validated ``[telemetry]`` settings.

    mode: off | spawn (local native viewer) | connect (stream to a remote viewer
        at ``url``) | serve (host a gRPC server + web viewer on ``bind``) |
        save (write an .rrd file at ``path``).
    url: viewer URL for ``connect``, ``rerun+http://HOST:PORT/proxy``.
    bind: IP address the ``serve`` servers listen on (default loopback; rerun
        itself would bind all interfaces).
    grpc_port: gRPC port for ``serve`` and ``spawn`` (0 = pick a free one).
    web_port: web-viewer HTTP port for ``serve`` (0 = pick a free one).
    path: .rrd file for ``save``.
    rate_hz: sender flush rate [Hz] (the control loop never waits for it).
    buffer_steps: ring size per stream [rows]; older rows are dropped (and
        counted) when the sender falls behind by more than this.
    """

    mode: str = "off"
    url: str = "rerun+http://127.0.0.1:9876/proxy"
    bind: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    path: str = "dnacd.rrd"
    rate_hz: float = 10.0
    buffer_steps: int = 20000


_ALLOWED = {f.name for f in fields(TelemetryConfig)}


def _port(key: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not (0 <= v <= 65535):
        raise TelemetryConfigError(f"telemetry.{key}={v!r}: must be an integer port 0..65535 (0 = pick a free port)")
    return v


def parse_section(section: dict | None) -> TelemetryConfig:
    """Validate a raw ``[telemetry]`` table; see the module docstring."""
    if section is None:
        section = {}
    if isinstance(section, TelemetryConfig):
        return section
    if not isinstance(section, dict):
        raise TelemetryConfigError(f"[telemetry]={section!r}: must be a table")
    unknown = sorted(set(section) - _ALLOWED)
    if unknown:
        raise TelemetryConfigError(
            f"telemetry.{unknown[0]}: unknown key; allowed keys: {', '.join(sorted(_ALLOWED))}"
        )
    d = TelemetryConfig()
    mode = section.get("mode", d.mode)
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise TelemetryConfigError(f"telemetry.mode={mode!r}: must be one of {', '.join(MODES)}")
    mode = mode.lower()

    url = section.get("url", d.url)
    if not isinstance(url, str) or not url.startswith(("rerun://", "rerun+http://", "rerun+https://")) \
            or not url.rstrip("/").endswith("/proxy"):
        raise TelemetryConfigError(
            f"telemetry.url={url!r}: must look like rerun+http://HOST:PORT/proxy "
            "(scheme rerun://, rerun+http:// or rerun+https://, path /proxy)"
        )

    bind = section.get("bind", d.bind)
    try:
        ipaddress.ip_address(bind)
    except (ValueError, TypeError):
        raise TelemetryConfigError(
            f"telemetry.bind={bind!r}: must be an IP address (127.0.0.1 = this machine only, 0.0.0.0 = all interfaces)"
        ) from None

    grpc_port = _port("grpc_port", section.get("grpc_port", d.grpc_port))
    web_port = _port("web_port", section.get("web_port", d.web_port))
    if mode == "serve" and grpc_port != 0 and grpc_port == web_port:
        raise TelemetryConfigError(f"telemetry.web_port={web_port!r}: must differ from telemetry.grpc_port")

    path = section.get("path", d.path)
    if not isinstance(path, str) or not path:
        raise TelemetryConfigError(f"telemetry.path={path!r}: must be a non-empty file path (e.g. dnacd.rrd)")

    rate_hz = section.get("rate_hz", d.rate_hz)
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (0.1 <= rate_hz <= 1000):
        raise TelemetryConfigError(f"telemetry.rate_hz={rate_hz!r}: must be a number in 0.1..1000 [Hz]")

    buffer_steps = section.get("buffer_steps", d.buffer_steps)
    if isinstance(buffer_steps, bool) or not isinstance(buffer_steps, int) or not (10 <= buffer_steps <= 10_000_000):
        raise TelemetryConfigError(f"telemetry.buffer_steps={buffer_steps!r}: must be an integer in 10..10000000 [rows]")

    return TelemetryConfig(
        mode=mode, url=url, bind=str(bind), grpc_port=grpc_port, web_port=web_port,
        path=path, rate_hz=float(rate_hz), buffer_steps=buffer_steps,
    )
