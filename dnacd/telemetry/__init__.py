"""Rerun telemetry and the live dashboard (issue 6); docs/telemetry.md.

Public API: :class:`Telemetry` (``Telemetry.from_config(section)``),
:class:`OffTelemetry`, :class:`TelemetryConfig`, :func:`parse_section`,
:class:`TelemetryConfigError`, :class:`TelemetryError`, :func:`make_blueprint`,
:func:`read_rrd` (read a recording back), and the entity paths in
:mod:`dnacd.telemetry.entities`.
"""

from .blueprint import make_blueprint
from .config import MODES, TelemetryConfig, TelemetryConfigError, parse_section
from .sink import TelemetryError
from .telemetry import OffTelemetry, Telemetry



def read_rrd(path: str):
    """Read a dnacd .rrd back; see :mod:`dnacd.telemetry.readback` (imported lazily)."""
    from .readback import read_rrd as _read

    return _read(path)


__all__ = [
    "MODES", "OffTelemetry", "Telemetry", "TelemetryConfig", "TelemetryConfigError", "TelemetryError",
    "make_blueprint", "parse_section", "read_rrd",
]
