"""The pose lines on stdout, through a bounded queue of their own, so that no reader holds up
the stream: a stalled pipe (`| (sleep 200)`, `| less`, Ctrl-S in a terminal) fills the queue, the
oldest lines are given up and counted (`lost`), and the locator, the subscribers and the record
go on. As the control socket's subscribers are served (rig.service.poses), with one difference:
a subscriber that stays stalled is dropped, stdout never is.

The lines go out from a thread of their own with os.write on a duplicate of stdout's descriptor,
not through sys.stdout: a thread blocked in a full pipe then holds no lock that the interpreter
needs to exit. Where stdout has no descriptor (a test's captured stdout), its write() is used.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections import deque

log = logging.getLogger("rig.track")

QUEUE_LINES = 256             # about 8 s of a 30 fps stream
STALL_S = 0.1                 # at the end, a reader that takes no line for this long loses the rest


class QueuedLines:
    """A sink of pose messages that writes each as a JSON line to `stream` from its own thread."""

    def __init__(self, stream, depth: int = QUEUE_LINES):
        self._write = _writer(stream)
        self._lines: deque[bytes] = deque()
        self._depth = depth
        self._cond = threading.Condition()
        self._closed = False
        self.lost = 0                  # lines given up because the reader did not keep up
        self.sent = 0
        self.broken = False            # the reader went away (`| head`): lines are dropped quietly
        self._thread = threading.Thread(target=self._run, name="track-stdout", daemon=True)
        self._thread.start()

    def __call__(self, message: dict) -> None:
        line = (json.dumps(message) + "\n").encode()
        with self._cond:
            if self.broken or self._closed:
                return
            if len(self._lines) >= self._depth:
                self._lines.popleft()
                self.lost += 1
            self._lines.append(line)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._lines or self._closed)
                if not self._lines:
                    return
                line = self._lines.popleft()
            try:
                self._write(line)
                self.sent += 1
            except OSError:               # EPIPE: the reader is gone; the stream goes on for the others
                with self._cond:
                    self.broken = True
                    self._lines.clear()
                return

    def close(self, stall_s: float = STALL_S) -> None:
        """Let the queued lines out while the reader takes them; one that takes none for
        `stall_s` loses the rest (counted in `lost`)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        while self._thread.is_alive():
            before = self.sent
            self._thread.join(stall_s)
            if self.sent == before:
                break
        with self._cond:
            if self._thread.is_alive() and self._lines:
                self.lost += len(self._lines)
                self._lines.clear()


def _writer(stream):
    """A function writing bytes to `stream` whole: os.write on its own descriptor where it has one."""
    try:
        stream.flush()
        fd = os.dup(stream.fileno())
    except (AttributeError, OSError, ValueError):
        def write_text(data: bytes) -> None:
            stream.write(data.decode())
            stream.flush()
        return write_text

    def write_fd(data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    return write_fd
