"""A simulated device on a pseudo-terminal: the real backend opens `twin.port` like a serial port.

The twin owns the pty's master end and answers in a thread; subclasses turn received bytes into
the bytes the device would send back. Keeping the slave end open too means a client may close and
reopen the port without the twin seeing end-of-file.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import tty

log = logging.getLogger(__name__)


class PtyTwin:
    """Base of the simulated devices: a pty, a reader thread, `on_bytes(data) -> reply bytes`."""

    name = "pty twin"

    def __init__(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def on_bytes(self, data: bytes) -> bytes:
        raise NotImplementedError

    def start(self) -> "PtyTwin":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the pty; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.02)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except OSError:
                return
            with self.lock:
                reply = self.on_bytes(data)
            if reply:
                try:
                    os.write(self._master, reply)
                except OSError:
                    return
