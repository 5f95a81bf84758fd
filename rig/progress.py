"""How far a long loop has got, as a person watching it sees it.

On a terminal a tqdm bar; anywhere else (a pipe, a log file, systemd's journal) a plain line on
stderr with the count, the time so far and an estimate of the time left: after the first step,
then every few seconds, and at the last step. A command that takes minutes never sits silent,
and a log read later shows how far it got. No knowledge of what is being counted.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Iterable, Iterator, TextIO, TypeVar

from rig.text import count, duration

PLAIN_EVERY_S = 5.0     # a plain line at least this often; the quickstart promises no silence over 10 s

T = TypeVar("T")


class Progress:
    """Counts steps of `total` (None: unknown) and says so; a context manager that closes the bar.

    `what` names the work ("simulate", "calibrate: views"); `unit` the thing counted; `plain`
    False leaves out the plain lines (a loop that prints a line of its own for every step).
    """

    def __init__(self, total: int | None, what: str, unit: str = "frame", *, stream: TextIO | None = None,
                 every_s: float = PLAIN_EVERY_S, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None, plain: bool = True):
        self.total, self.what, self.unit = total, what, unit
        self.stream = stream if stream is not None else sys.stderr
        self.every_s, self.clock = every_s, clock
        self.done = 0
        self.started = clock()
        self._said_at: float | None = None
        use_bar = _is_tty(self.stream) if tty is None else tty
        # one step needs no progress report
        self.silent = (total is not None and total < 2) or not (use_bar or plain)
        self._bar = self._open_bar() if use_bar and not self.silent else None

    def _open_bar(self):
        from tqdm import tqdm

        return tqdm(total=self.total, unit=self.unit, desc=self.what, file=self.stream, leave=False)

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.silent:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        now = self.clock()
        first = self._said_at is None
        last = self.total is not None and self.done >= self.total
        if first or last or now - self._said_at >= self.every_s:
            self._said_at = now
            print(self.line(now), file=self.stream, flush=True)

    def line(self, now: float | None = None) -> str:
        """'simulate: 3/60 frames, 12 s so far, about 3 min 48 s left'."""
        elapsed = (self.clock() if now is None else now) - self.started
        if self.total is None:
            return f"{self.what}: {count(self.done, self.unit)}, {duration(elapsed)} so far"
        text = f"{self.what}: {self.done}/{count(self.total, self.unit)}, {duration(elapsed)} so far"
        if 0 < self.done < self.total:
            text += f", about {duration(elapsed / self.done * (self.total - self.done))} left"
        return text

    def retitle(self, what: str) -> None:
        """Name the work anew (the scenario now running), for the bar and the next plain line."""
        self.what = what
        if self._bar is not None:
            self._bar.set_description(what)

    def write(self, text: str, file: TextIO | None = None) -> None:
        """A line of its own (on `file`, default the progress stream), above the bar on a terminal
        (the bar is not torn)."""
        if self._bar is not None:
            self._bar.write(text, file=file or self.stream)
        else:
            print(text, file=file or self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(items: Iterable[T], what: str, unit: str = "frame", total: int | None = None, **kwargs) -> Iterator[T]:
    """`items`, counted as they are consumed (total: len(items) where it has one)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)
    with Progress(total, what, unit, **kwargs) as bar:
        for item in items:
            yield item
            bar.update()


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
