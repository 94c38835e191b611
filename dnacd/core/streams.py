"""Asking the autopilot for its streams, one request in flight at a time."""

from __future__ import annotations


class StreamRequests:
    """A rate request for each configured stream (by name, dnacd/core/samples.py),
    one in flight at a time (an acknowledgement does not say which stream it
    answers), resent every retry_s [s] until accepted.

    rates_hz: stream name -> rate [Hz]; streams at 0 Hz are not requested.
    """

    def __init__(self, rates_hz: dict[str, float], retry_s: float) -> None:
        self.rates_hz = {m: hz for m, hz in rates_hz.items() if hz > 0}
        self.retry_s = retry_s
        self.accepted: set[str] = set()
        self.inflight: str | None = None
        self.sent_at = -1e9
        self.attempts = 0
        self.refused = 0

    def reset(self) -> None:
        """Ask again for everything (autopilot rebooted or link reopened)."""
        self.accepted.clear()
        self.inflight = None
        self.sent_at = -1e9

    def due(self, now_s: float) -> str | None:
        """The stream to request now [monotonic s], or None."""
        if self.inflight is not None and now_s - self.sent_at < self.retry_s:
            return None
        for m in self.rates_hz:
            if m not in self.accepted:
                self.inflight = m
                self.sent_at = now_s
                self.attempts += 1
                return m
        self.inflight = None
        return None

    def ack(self, accepted: bool) -> bool:
        """The autopilot's answer to the request in flight; True if it completed one."""
        m = self.inflight
        if m is None:
            return False
        if accepted:
            self.accepted.add(m)
            self.inflight = None
            self.sent_at = -1e9  # the next one goes out at once
            return True
        self.refused += 1
        return False

    def done(self) -> bool:
        return len(self.accepted) == len(self.rates_hz)
