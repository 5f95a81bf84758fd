"""Which worker is busy with what, since when, and by when it must be done: what the watchdog checks.

A worker wraps each piece of blocking work (open the devices, move and capture one image, save
one frame) in `busy(name, deadline_s, what)`. A worker waiting for work is not busy, so it is
never overdue; one that is still inside its work past the deadline is. The daemon pings
systemd's watchdog only while nothing is overdue.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator


@dataclass(frozen=True)
class Busy:
    worker: str
    what: str
    since: float
    deadline_s: float


class BusyWorkers:
    """The watchdog's table: which worker is busy with what, since when and by when (thread-safe)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._busy: dict[int, Busy] = {}
        self._next = 0

    @contextmanager
    def busy(self, worker: str, deadline_s: float, what: str = "") -> Iterator[None]:
        with self._lock:
            token, self._next = self._next, self._next + 1
            self._busy[token] = Busy(worker, what, self._clock(), float(deadline_s))
        try:
            yield
        finally:
            with self._lock:
                del self._busy[token]

    def overdue(self) -> list[str]:
        """One line per worker still inside its work past its deadline, oldest first."""
        now = self._clock()
        with self._lock:
            late = sorted((b for b in self._busy.values() if now - b.since > b.deadline_s), key=lambda b: b.since)
        return [f"the {b.worker} has made no progress for {now - b.since:.0f} s"
                + (f" ({b.what})" if b.what else "") for b in late]
