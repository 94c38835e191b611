"""Rerun telemetry and the live dashboard (issue 6); docs/telemetry.md.

rerun itself runs in a worker process (:mod:`.worker`); see :mod:`.telemetry`.

Public API: :class:`Telemetry` (``Telemetry.from_config(section)``),
:class:`OffTelemetry`, :class:`TelemetryConfig` (the ``[telemetry]`` schema),
:class:`TelemetryError`, :func:`make_blueprint`,
:func:`read_rrd` (read a recording back), and the entity paths in
:mod:`dnacd.telemetry.entities`.
"""

from dnacd.telemetry.config import MODES, TelemetryConfig, TelemetryError
from dnacd.telemetry.telemetry import OffTelemetry, Telemetry

# Nothing here imports rerun: the daemon process must not load it (the worker
# process does); make_blueprint and read_rrd import it on first use.


def make_blueprint(window_s: float = 30.0):
    """The dnacd dashboard blueprint; see :mod:`dnacd.telemetry.blueprint` (imports rerun)."""
    from dnacd.telemetry.blueprint import make_blueprint as _make

    return _make(window_s)


def read_rrd(path: str):
    """Read a dnacd .rrd back; see :mod:`dnacd.telemetry.readback` (imported lazily)."""
    from dnacd.telemetry.readback import read_rrd as _read

    return _read(path)


__all__ = [
    "MODES", "OffTelemetry", "Telemetry", "TelemetryConfig", "TelemetryError", "make_blueprint", "read_rrd",
]
