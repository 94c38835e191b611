"""Serial transport: a raw non-blocking tty read with loop.add_reader (no threads).

A lost device (read error EIO/ENXIO, EOF, the path vanished or now names a
different device: re-enumerated) is closed and reopened with exponential
backoff (``reconnect_min_s`` doubling up to ``reconnect_max_s``) without
restarting the process; ``on_state(up: bool)`` tells the daemon so that the
watchdog cuts the augmentation (reason link_lost) meanwhile.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import termios
import time
import tty
from typing import Callable

from dnacd.link.endpoint import Endpoint

log = logging.getLogger("dnacd.link")


class SerialTransport:
    """One serial device; ``send`` never blocks (bytes are dropped if the tty is full)."""

    def __init__(self, endpoint: Endpoint, on_data: Callable[[bytes, int], None], *,
                 reconnect_min_s: float = 0.2, reconnect_max_s: float = 5.0,
                 on_state: Callable[[bool], None] | None = None) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.on_state = on_state
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.fd: int | None = None
        self.up = False
        self.bound = str(endpoint)
        self.reconnects = 0
        self.send_errors = 0
        self._rdev = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._retry: asyncio.TimerHandle | None = None
        self._delay = reconnect_min_s
        self._closed = False

    async def open(self) -> str:
        """Open the device now if it exists; otherwise keep retrying in the background."""
        self._loop = asyncio.get_running_loop()
        if not self._try_open():
            self._schedule_retry()
        return self.bound

    def _try_open(self) -> bool:
        dev = self.endpoint.device
        try:
            fd = os.open(dev, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            log.debug("serial %s: open failed: %s", dev, e.strerror)
            return False
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.endpoint.baud}")
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            self._rdev = os.fstat(fd).st_rdev
        except (OSError, termios.error, AttributeError) as e:
            log.warning("serial %s: cannot configure the tty: %s", dev, e)
            os.close(fd)
            return False
        self.fd = fd
        self._loop.add_reader(fd, self._on_readable)
        self.up = True
        self._delay = self.reconnect_min_s
        log.info("serial %s opened at %d baud", dev, self.endpoint.baud)
        if self.on_state is not None:
            self.on_state(True)
        return True

    def _schedule_retry(self) -> None:
        if self._closed or self._retry is not None:
            return
        self._retry = self._loop.call_later(self._delay, self._retry_now)
        self._delay = min(self._delay * 2.0, self.reconnect_max_s)

    def _retry_now(self) -> None:
        self._retry = None
        if self._closed or self.up:
            return
        if self._try_open():
            self.reconnects += 1
        else:
            self._schedule_retry()

    def _lost(self, why: str) -> None:
        if self.fd is None:
            return
        log.warning("serial %s lost (%s); reopening with backoff", self.endpoint.device, why)
        self._release_fd()
        if self.on_state is not None:
            self.on_state(False)
        self._schedule_retry()

    def _on_readable(self) -> None:
        # Drain what is buffered (bounded), like the UDP transport: a backlog is
        # handled before the staleness timer runs.
        for _ in range(64):
            if self.fd is None:
                return
            t_ns = time.perf_counter_ns()
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return
            except OSError as e:
                self._lost(errno.errorcode.get(e.errno, str(e.errno)))
                return
            if not data:
                self._lost("EOF")
                return
            self.on_data(data, t_ns)

    def send(self, data: bytes) -> None:
        fd = self.fd
        if fd is None:
            self.send_errors += 1
            return
        try:
            n = os.write(fd, data)
            if n != len(data):
                self.send_errors += 1
        except BlockingIOError:
            self.send_errors += 1
        except OSError as e:
            self.send_errors += 1
            self._lost(errno.errorcode.get(e.errno, str(e.errno)))

    def check(self) -> None:
        """Periodic (about 1 Hz): a device path that vanished or now names another
        device (re-enumerated) means the open fd is stale."""
        if self.fd is None:
            return
        try:
            rdev = os.stat(self.endpoint.device).st_rdev
        except OSError:
            self._lost("device path vanished")
            return
        if rdev != self._rdev:
            self._lost("device re-enumerated")

    def close(self) -> None:
        self._closed = True
        if self._retry is not None:
            self._retry.cancel()
            self._retry = None
        if self.fd is not None:
            self._release_fd()
        self.up = False

    def _release_fd(self) -> None:
        """Stop reading and close the device (never raises)."""
        try:
            self._loop.remove_reader(self.fd)
        except Exception:
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass
        self.fd = None
        self.up = False
