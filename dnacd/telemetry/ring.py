"""A bounded single-producer / single-consumer ring of rows (tuples).

Contract: the control task calls :meth:`Ring.push` (O(1), no allocation but
the row itself, never blocks, never raises); the sender thread calls
:meth:`Ring.drain`, which returns every row pushed since the last drain, in
order, minus the oldest ones that were overwritten because the consumer fell
more than ``size`` rows behind; those are counted in ``dropped``.

No lock: under the GIL a list-slot store and an int store are atomic, the
producer stores the slot before it publishes the new count, and the consumer
re-reads the count after copying to discard slots the producer may have
lapped meanwhile. So a drained row is never torn and never out of order.
"""

from __future__ import annotations


class Ring:
    """Bounded ring of tuples; see the module docstring."""

    __slots__ = ("size", "_slots", "_n", "_taken", "dropped")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"ring size={size!r}: must be >= 1")
        self.size = int(size)
        self._slots: list = [None] * self.size
        self._n = 0  # rows ever pushed (published count)
        self._taken = 0  # rows ever drained or dropped
        self.dropped = 0  # rows overwritten before they were drained

    def push(self, row: tuple) -> None:
        """Append one row (producer side, O(1))."""
        n = self._n
        self._slots[n % self.size] = row
        self._n = n + 1

    @property
    def pushed(self) -> int:
        """Rows ever pushed."""
        return self._n

    def pending(self) -> int:
        """Rows pushed and not yet drained (at most ``size``)."""
        return min(self._n - self._taken, self.size)

    def drain(self, max_rows: int | None = None) -> list:
        """Rows since the last drain, oldest first (consumer side).

        max_rows: take at most this many (the oldest ones); the rest stay for
        the next drain (they may then be dropped if the producer laps them).
        """
        size = self.size
        n = self._n
        start = self._taken
        lo = n - size
        if start < lo:
            self.dropped += lo - start
            start = lo
        end = n if max_rows is None else min(n, start + max_rows)
        slots = self._slots
        rows = [slots[i % size] for i in range(start, end)]
        # Slots below (count now - size) may have been overwritten while copying.
        lo2 = self._n - size
        if start < lo2:
            k = min(lo2 - start, len(rows))
            self.dropped += k
            del rows[:k]
        self._taken = end
        return rows
