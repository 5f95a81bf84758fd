"""The pose hub: the control socket's subscribers. `{"cmd": "subscribe"}` turns a connection
into a stream of pose lines (the daemon's located session images, `vlp-rig track`'s every frame), and
`subscribe()`, its client.

    {"cmd": "subscribe"}   -> {"ok": true, "subscribed": "poses"}, then one pose per line

Each subscriber has its own short queue and sending thread: one that reads too slowly loses the
oldest lines (its next line's `subscriber_lost` counts them), never stalls the publisher or the
other subscribers, and one whose socket buffer stays full for SEND_TIMEOUT_S is dropped. At most
MAX_SUBSCRIBERS at once.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
from collections import deque
from pathlib import Path

from rig.errors import DeviceError

log = logging.getLogger("rig.service.poses")

QUEUE_LINES = 32
MAX_SUBSCRIBERS = 16
SEND_TIMEOUT_S = 10.0


def is_subscription(line: bytes) -> bool:
    try:
        request = json.loads(line.decode())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return False
    return isinstance(request, dict) and request.get("cmd") == "subscribe"


class Subscriber:
    """One subscribed connection's queue of lines: bounded, the oldest given up first."""

    def __init__(self, depth: int = QUEUE_LINES):
        self._lines: deque = deque()
        self._depth = depth
        self._cond = threading.Condition()
        self.lost = 0
        self.closed = False

    def offer(self, message: dict) -> None:
        with self._cond:
            if len(self._lines) >= self._depth:
                self._lines.popleft()
                self.lost += 1
            self._lines.append(message)
            self._cond.notify()

    def next_line(self, timeout_s: float) -> bytes | None:
        """The next queued line (also after close, until the queue is empty), or None."""
        with self._cond:
            if not self._lines:
                self._cond.wait_for(lambda: self._lines or self.closed, timeout_s)
            if not self._lines:
                return None
            message = dict(self._lines.popleft(), subscriber_lost=self.lost)
        return (json.dumps(message) + "\n").encode()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class PoseHub:
    """Hands every published pose to each subscriber; serves subscribed connections."""

    def __init__(self, max_subscribers: int = MAX_SUBSCRIBERS):
        self.max_subscribers = max_subscribers
        self._subscribers: list[Subscriber] = []
        self._lock = threading.Lock()
        self._closed = False

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def publish(self, message: dict) -> None:
        with self._lock:
            subscribers = list(self._subscribers)
        for sub in subscribers:
            sub.offer(message)

    def serve(self, conn: socket.socket) -> None:
        """Take over `conn` (its subscribe line read): answer, then stream in a thread of its own."""
        with self._lock:
            full = self._closed or len(self._subscribers) >= self.max_subscribers
            sub = None if full else Subscriber()
            if sub is not None:
                self._subscribers.append(sub)
        if sub is None:
            _send_and_close(conn, {"ok": False, "error": f"at most {self.max_subscribers} subscribers", "retry": True})
            return
        threading.Thread(target=self._stream, args=(conn, sub), name="ctl-subscriber", daemon=True).start()

    def _stream(self, conn: socket.socket, sub: Subscriber) -> None:
        try:
            conn.setblocking(True)
            conn.settimeout(SEND_TIMEOUT_S)
            conn.sendall((json.dumps({"ok": True, "subscribed": "poses"}) + "\n").encode())
            while True:                        # once closed, what is queued still goes out
                line = sub.next_line(timeout_s=1.0)
                if line is not None:
                    conn.sendall(line)
                elif sub.closed:
                    break
        except OSError as exc:
            log.debug("subscriber dropped: %s", exc)
        finally:
            conn.close()
            self._remove(sub)

    def _remove(self, sub: Subscriber) -> None:
        sub.close()
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            subscribers = list(self._subscribers)
        for sub in subscribers:
            sub.close()


def _send_and_close(conn: socket.socket, answer: dict) -> None:
    try:
        conn.send((json.dumps(answer) + "\n").encode())
    except OSError:
        pass
    conn.close()


def subscribe(path: str | Path, timeout_s: float | None = 60.0):
    """The poses the daemon (or `vlp-rig track`) publishes, one dict each, until it stops;
    DeviceError when there is no server or no pose for `timeout_s` (None: wait for ever)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(str(path))
        sock.sendall(b'{"cmd": "subscribe"}\n')
        lines = sock.makefile("rb")
        answer = json.loads(lines.readline().decode() or "{}")
        if not answer.get("ok"):
            raise DeviceError(f"{path} refused the subscription: {answer.get('error', 'no answer')}")
        for line in lines:
            yield json.loads(line.decode())
    except FileNotFoundError:
        raise DeviceError(f"no daemon socket at {path} (is `vlp-rig run` or `vlp-rig track` running?)") from None
    except PermissionError:
        raise DeviceError(f"not allowed to use {path} (run as the daemon's user or group)") from None
    except TimeoutError:
        raise DeviceError(f"no pose from {path} within {timeout_s:g} s (`ctl subscribe --wait SECONDS` "
                          "waits longer)") from None
    except OSError as exc:
        raise DeviceError(f"cannot talk to the daemon at {path}: {exc.strerror or exc}") from exc
    finally:
        sock.close()
