"""Logging setup: stderr, in the form journald reads well.

Under systemd, stderr is connected to journald, which stamps each line itself
and reads an optional ``<N>`` syslog priority prefix (sd-daemon(3)). There we
print ``<N>logger: message`` per line, no timestamp. Anywhere else we print a
timestamped human format. All modules log via ``logging.getLogger("dnacd.<module>")``.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import IO, Mapping

LEVELS = ("debug", "info", "warning", "error", "critical")

# logging level -> syslog priority (sd-daemon.h SD_ERR=3 ... SD_DEBUG=7).
_PRIORITY = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4),
             (logging.INFO, 6))


def syslog_priority(levelno: int) -> int:
    """Syslog priority 2..7 for a logging level number."""
    for threshold, prio in _PRIORITY:
        if levelno >= threshold:
            return prio
    return 7


class JournalFormatter(logging.Formatter):
    """``<N>name: message`` on every line (tracebacks included), no timestamp."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in text.splitlines() or [""])


HUMAN_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s"
JOURNAL_FORMAT = "%(name)s: %(message)s"
_HANDLER_MARK = "_dnacd_handler"


def stderr_is_journal(environ: Mapping[str, str] | None = None, stream: IO | None = None) -> bool:
    """True when stderr is journald's stream.

    ``JOURNAL_STREAM`` is ``<device>:<inode>`` of the journal socket; it is
    inherited by children whose stderr may have been redirected, so (as
    systemd.exec(5) advises) it only counts if it matches stderr's own fstat.
    """
    env = os.environ if environ is None else environ
    raw = env.get("JOURNAL_STREAM", "")
    if not raw:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        dev, ino = (int(part) for part in raw.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return st.st_dev == dev and st.st_ino == ino


def setup_logging(level: str = "info", *, stream: IO | None = None,
                  journal: bool | None = None) -> logging.Handler:
    """Route all logging to stderr at ``level`` (debug|info|warning|error|critical).

    journal: force the journald format on/off; None detects it (JOURNAL_STREAM).
    Calling it again replaces the handler it installed before (no duplicates).
    Raises ValueError naming the bad level and the allowed ones.
    """
    name = str(level).strip().lower()
    if name not in LEVELS:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LEVELS)}")
    stream = sys.stderr if stream is None else stream
    if journal is None:
        journal = stderr_is_journal(stream=stream)
    handler = logging.StreamHandler(stream)
    if journal:
        handler.setFormatter(JournalFormatter(JOURNAL_FORMAT))
    else:
        handler.setFormatter(logging.Formatter(HUMAN_FORMAT, datefmt="%Y-%m-%d %H:%M:%S"))
    setattr(handler, _HANDLER_MARK, True)
    root = logging.getLogger()
    for old in list(root.handlers):
        if getattr(old, _HANDLER_MARK, False):
            root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(getattr(logging, name.upper()))
    return handler
