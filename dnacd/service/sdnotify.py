"""sd_notify(3) in a few lines: readiness and watchdog pings to systemd.

systemd passes ``NOTIFY_SOCKET`` (a filesystem path, or an abstract name
starting with ``@``) and, with ``WatchdogSec=``, ``WATCHDOG_USEC``. Each
notification is one datagram of ``KEY=VALUE`` lines. Without ``NOTIFY_SOCKET``
every method is a no-op, so the daemon calls them unconditionally.

The daemon calls :meth:`Notifier.watchdog` from its control loop on every
iteration; the notifier sends ``WATCHDOG=1`` at most every ``WATCHDOG_USEC/2``
(the rate sd_watchdog_enabled(3) recommends), so a stalled loop stops the
pings and systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from typing import Callable, Mapping

log = logging.getLogger("dnacd.service.sdnotify")

# Set to "1" by `dnacd start` for its child: only READY=1 is wanted on NOTIFY_SOCKET.
READY_ONLY_ENV = "DNACD_NOTIFY_READY_ONLY"


def _address(raw: str) -> str:
    """Socket address for ``NOTIFY_SOCKET``: ``@name`` is Linux's abstract namespace."""
    return "\0" + raw[1:] if raw.startswith("@") else raw


class Notifier:
    """Sends sd_notify datagrams; harmless when not run by systemd.

    address: ``NOTIFY_SOCKET`` value or None (disabled).
    watchdog_usec: systemd's watchdog timeout [us] or None (no watchdog pings).
    clock: monotonic clock [s], for tests.
    """

    def __init__(self, address: str | None, watchdog_usec: int | None = None, *,
                 clock: Callable[[], float] = time.monotonic, ready_only: bool = False) -> None:
        self.address = address or None
        # `dnacd start` listens only until READY=1 and then removes its socket:
        # with ready_only the notifier goes quiet after READY instead of warning.
        self.ready_only = ready_only
        self.watchdog_usec = watchdog_usec if watchdog_usec and watchdog_usec > 0 else None
        self._clock = clock
        self._last_ping: float | None = None
        self._sock: socket.socket | None = None
        self._warned = False
        self.sent = 0  # datagrams sent successfully (for status and tests)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> "Notifier":
        """Build from ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID``.

        A ``WATCHDOG_PID`` naming another process means the watchdog is meant for
        it, not for us (sd_watchdog_enabled semantics). A malformed
        ``WATCHDOG_USEC`` disables the watchdog with a warning rather than crash.
        """
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET") or None
        usec: int | None = None
        raw = env.get("WATCHDOG_USEC", "")
        if raw:
            try:
                usec = int(raw)
            except ValueError:
                log.warning("ignoring WATCHDOG_USEC=%r: not an integer of microseconds", raw)
        pid = env.get("WATCHDOG_PID", "")
        if usec and pid:
            try:
                if int(pid) != os.getpid():
                    usec = None
            except ValueError:
                log.warning("ignoring WATCHDOG_PID=%r: not a process id", pid)
        return cls(address, usec, ready_only=env.get(READY_ONLY_ENV) == "1")

    @property
    def enabled(self) -> bool:
        """True when a notify socket is configured."""
        return self.address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """Minimum time between two WATCHDOG=1 pings [s] (half the timeout)."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 2e6

    def notify(self, text: str) -> bool:
        """Send one raw notification (``KEY=VALUE`` lines). Returns True if sent.

        Never raises: a vanished socket must not take the daemon down; the first
        failure is logged as a warning, later ones at debug level.
        """
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(text.encode("utf-8"), _address(self.address))
        except OSError as exc:
            (log.debug if self._warned else log.warning)(
                "sd_notify to %s failed: %s", self.address, exc)
            self._warned = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """READY=1 (link up, config valid), with an optional STATUS= line."""
        text = "READY=1" if status is None else f"READY=1\nSTATUS={status}"
        sent = self.notify(text)
        if self.ready_only:
            self.close()
            self.address = None
        return sent

    def watchdog(self) -> bool:
        """WATCHDOG=1, rate-limited to WATCHDOG_USEC/2; cheap when nothing is due."""
        if self.watchdog_usec is None or self.address is None:
            return False
        now = self._clock()
        if self._last_ping is not None and now - self._last_ping < self.watchdog_usec / 2e6:
            return False
        self._last_ping = now
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        """STOPPING=1: the service is shutting down on purpose."""
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        """STATUS=<one line> shown by ``systemctl status``."""
        return self.notify("STATUS=" + text.replace("\n", " "))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
