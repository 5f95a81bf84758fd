"""The control socket's server: JSON lines over a Unix socket, bounded and multiplexed.

One request per line, one answer per line:

    {"cmd": "status"}                                 -> {"ok": true, "status": {...}}
    {"cmd": "start", "point": "6", "step": "40"}      -> {"ok": true, "status": {...}}
    {"cmd": "stop"}                                   -> {"ok": true, "status": {...}}
    {"cmd": "subscribe"}                              -> a stream of poses (rig.service.poses)
    anything refused                                  -> {"ok": false, "error": "why", "status": {...}}

Only the daemon's user (socket 0600 in a 0700 folder) or, with `[daemon] socket_group`, that
group (0660 in 0750) can connect: on Linux connecting needs write permission on the socket.

No client can take the socket down. One thread multiplexes every connection (no thread per
client, so no thread limit to hit) and a few fixed workers answer. At most `max_clients` are
open at once: a newcomer pushes out the one that has been silent longest, and a client that
sends no line within `idle_timeout_s` is dropped. Out of file descriptors (EMFILE), the server
frees one and goes on accepting. A request line is at most MAX_REQUEST bytes and MAX_DEPTH
levels deep; anything else gets an `ok: false` answer, never silence. `healthy()` tells the
daemon's watchdog whether the accepting thread still goes round.
"""

from __future__ import annotations

import errno
import grp
import json
import logging
import os
import queue
import resource
import selectors
import socket
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from rig.errors import ConfigError
from rig.service.poses import PoseHub, is_subscription

log = logging.getLogger("rig.service.server")

MAX_REQUEST = 4096            # bytes in one request line; a request is a flat object
MAX_DEPTH = 4                 # bracket levels in a request line
IDLE_TIMEOUT_S = 10.0         # a client that connects and says nothing is dropped after this
SEND_TIMEOUT_S = 10.0         # a client that does not read its answer is dropped after this
READ_CHUNK = 4096
TICK_S = 0.25                 # the accepting thread looks at idle clients (and beats) this often
COMMANDS = ("status", "start", "stop")


Handler = Callable[[dict], dict]


def modes(group: str) -> tuple[int, int]:
    """(folder mode, socket mode): owner only, or owner and the group."""
    return (0o750, 0o660) if group else (0o700, 0o600)


def prepare_folder(folder: Path, group: str) -> None:
    """Create the socket's folder private to the daemon's user (and group). A folder that exists
    is left as it is, unless others could swap the socket in it."""
    dir_mode, _ = modes(group)
    existed = folder.is_dir()
    try:
        folder.mkdir(mode=dir_mode, parents=True, exist_ok=True)
        if not existed:
            os.chmod(folder, dir_mode)          # mkdir's mode is cut by the umask
            if group:
                os.chown(folder, -1, _gid(group))
        info = folder.stat()
    except OSError as exc:
        raise ConfigError(f"cannot create the socket folder {folder}: {exc.strerror or exc} "
                          f"(pass --socket PATH in a folder you own)") from exc
    if info.st_mode & 0o002 and not info.st_mode & stat.S_ISVTX:
        raise ConfigError(f"socket folder {folder} is writable by everyone; use a private folder")


def _gid(group: str) -> int:
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise ConfigError(f"[daemon] socket_group: no group named {group!r}") from None


class CtlServer:
    """Listens on `path`; every request line goes to `handler` (which the daemon's loop answers)."""

    def __init__(self, path: str | Path, handler: Handler, group: str = "", *,
                 max_clients: int | None = None, idle_timeout_s: float = IDLE_TIMEOUT_S, workers: int = 4,
                 hub: PoseHub | None = None):
        self.path = Path(path)
        self.handler = handler
        self.hub = hub                          # serves subscriptions, where poses are published
        self.group = group
        self.max_clients = max_clients or _default_max_clients()
        self.idle_timeout_s = float(idle_timeout_s)
        self.stats = {"served": 0, "refused": 0, "dropped_idle": 0, "evicted": 0, "out_of_files": 0}
        self._workers = workers
        self._sock: socket.socket | None = None
        self._closed = False
        self._readers: dict[socket.socket, _Reader] = {}
        self._answering = 0                     # connections handed to a worker, not yet closed
        self._count_lock = threading.Lock()
        self._jobs: queue.Queue = queue.Queue()
        self._beat = time.monotonic()
        self._thread: threading.Thread | None = None
        self._reserve_fd: int | None = None
        self._last_warning = 0.0

    def start(self) -> None:
        prepare_folder(self.path.parent, self.group)
        self._remove_stale()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o177)          # never exists with wider permissions, even for a moment
        try:
            sock.bind(str(self.path))
        except OSError as exc:
            sock.close()
            raise ConfigError(f"cannot listen on {self.path}: {exc.strerror or exc}") from exc
        finally:
            os.umask(old)
        _, sock_mode = modes(self.group)
        if self.group and self.path.stat().st_gid != _gid(self.group):
            os.chown(self.path, -1, _gid(self.group))   # not needed (nor allowed) under the unit's filter
        os.chmod(self.path, sock_mode)
        sock.listen(socket.SOMAXCONN)   # a burst of clients waits in the kernel, not in EAGAIN
        sock.setblocking(False)
        self._sock = sock
        self._reserve_fd = os.open(os.devnull, os.O_RDONLY | os.O_CLOEXEC)
        for n in range(self._workers):
            threading.Thread(target=self._answer_loop, name=f"ctl-answer-{n}", daemon=True).start()
        self._thread = threading.Thread(target=self._accept_loop, name="ctl-accept", daemon=True)
        self._thread.start()
        log.info("control socket %s (mode %o)", self.path, sock_mode)

    def healthy(self, deadline_s: float = 10.0) -> bool:
        """True while the accepting thread is alive and has gone round within `deadline_s`."""
        alive = self._thread is not None and self._thread.is_alive()
        return alive and time.monotonic() - self._beat < deadline_s

    def beat_age_s(self) -> float:
        return time.monotonic() - self._beat

    def _remove_stale(self) -> None:
        if not self.path.exists() and not self.path.is_symlink():
            return
        if not stat.S_ISSOCK(self.path.lstat().st_mode):
            raise ConfigError(f"{self.path} exists and is not a socket; not replacing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(1)
            probe.connect(str(self.path))
        except OSError:
            self.path.unlink()             # left by a daemon that died
            return
        finally:
            probe.close()
        raise ConfigError(f"another vlp-rig daemon is listening on {self.path}")

    # ---- the accepting thread: every connection until its request line is in --------------------

    def _accept_loop(self) -> None:
        selector = selectors.DefaultSelector()
        selector.register(self._sock, selectors.EVENT_READ, None)
        try:
            while not self._closed:
                self._beat = time.monotonic()
                try:
                    for key, _ in selector.select(timeout=TICK_S):
                        if key.data is None:
                            self._accept(selector)
                        else:
                            self._read(selector, key.data)
                    self._drop_idle(selector)
                except Exception:       # a bug here must not end the control socket
                    if self._closed:
                        break
                    log.exception("control socket loop")
                    time.sleep(TICK_S)
        finally:
            for reader in list(self._readers.values()):
                reader.conn.close()
            self._readers.clear()
            selector.close()

    def _accept(self, selector) -> None:
        for _ in range(64):                     # a burst, then the readers get their turn
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    self._out_of_files(selector, exc)
                    return
                raise
            conn.setblocking(False)
            if self._open_count() >= self.max_clients and not self._evict_longest_silent(selector):
                self._refuse(conn, "the control socket is busy; try again")
                continue
            reader = _Reader(conn, time.monotonic())
            self._readers[conn] = reader
            selector.register(conn, selectors.EVENT_READ, reader)

    def _out_of_files(self, selector, exc: OSError) -> None:
        """EMFILE: free a descriptor (the longest-silent client, else the reserve) and go on."""
        self.stats["out_of_files"] += 1
        now = time.monotonic()
        if now - self._last_warning > 10:
            self._last_warning = now
            log.warning("control socket: %s; dropping the longest-silent client (%d open)",
                        exc.strerror or exc, self._open_count())
        if self._evict_longest_silent(selector):
            return
        if self._reserve_fd is not None:        # nobody to drop: say no to the next in line
            os.close(self._reserve_fd)
            self._reserve_fd = None
            try:
                conn, _ = self._sock.accept()
                self._refuse(conn, "the daemon is out of file descriptors; try again")
            except OSError:
                pass
            try:
                self._reserve_fd = os.open(os.devnull, os.O_RDONLY | os.O_CLOEXEC)
            except OSError:
                pass
        time.sleep(0.01)                        # the listening socket stays readable: do not spin

    def _read(self, selector, reader: "_Reader") -> None:
        try:
            chunk = reader.conn.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:                           # gone before it said anything
            self._forget(selector, reader)
            reader.conn.close()
            return
        reader.data += chunk
        reader.last = time.monotonic()
        line, newline, _ = reader.data.partition(b"\n")
        if len(line) > MAX_REQUEST:
            self._hand_over(selector, reader, error=f"request longer than {MAX_REQUEST} bytes")
        elif newline:
            self._hand_over(selector, reader, line=line)

    def _drop_idle(self, selector) -> None:
        limit = time.monotonic() - self.idle_timeout_s
        for reader in [r for r in self._readers.values() if r.last < limit]:
            self.stats["dropped_idle"] += 1
            self._forget(selector, reader)
            self._refuse(reader.conn, f"no request within {self.idle_timeout_s:g} s", retry=False)

    def _evict_longest_silent(self, selector) -> bool:
        if not self._readers:
            return False
        oldest = min(self._readers.values(), key=lambda r: r.last)
        self.stats["evicted"] += 1
        self._forget(selector, oldest)
        self._refuse(oldest.conn, "dropped: the control socket is full and this connection was silent")
        return True

    def _forget(self, selector, reader: "_Reader") -> None:
        self._readers.pop(reader.conn, None)
        try:
            selector.unregister(reader.conn)
        except (KeyError, ValueError):
            pass

    def _hand_over(self, selector, reader: "_Reader", line: bytes = b"", error: str = "") -> None:
        self._forget(selector, reader)
        if self.hub is not None and not error and is_subscription(line):
            self.hub.serve(reader.conn)         # a long-lived stream: its own thread, not a worker
            return
        with self._count_lock:
            self._answering += 1
        self._jobs.put((reader.conn, line, error))

    def _refuse(self, conn: socket.socket, error: str, retry: bool = True) -> None:
        """Answer without waiting (best effort: the socket buffer takes a short line) and close."""
        self.stats["refused"] += 1
        try:
            conn.send((json.dumps({"ok": False, "error": error, "retry": retry}) + "\n").encode())
        except OSError:
            pass
        conn.close()

    def _open_count(self) -> int:
        return len(self._readers) + self._answering

    # ---- the workers: answer one complete line each ------------------------------------------

    def _answer_loop(self) -> None:
        while True:
            conn, line, error = self._jobs.get()
            if conn is None:
                return
            try:
                answer = {"ok": False, "error": error} if error else self._answer(line)
                conn.setblocking(True)
                conn.settimeout(SEND_TIMEOUT_S)
                conn.sendall((json.dumps(answer) + "\n").encode())
                self.stats["served"] += 1
            except OSError as exc:
                log.debug("control connection dropped: %s", exc)
            except Exception:               # a handler bug: this client gets no answer, others do
                log.exception("answering a control request")
            finally:
                conn.close()
                with self._count_lock:
                    self._answering -= 1

    def _answer(self, line: bytes) -> dict:
        if _nesting_depth(line) > MAX_DEPTH:
            return {"ok": False, "error": f"request nested deeper than {MAX_DEPTH} levels"}
        try:
            request = json.loads(line.decode())
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            return {"ok": False, "error": "not a JSON request line"}
        if isinstance(request, dict) and request.get("cmd") == "subscribe":
            return {"ok": False, "error": "this server publishes no poses"}
        if not isinstance(request, dict) or request.get("cmd") not in COMMANDS:
            return {"ok": False, "error": f"unknown request; expected cmd one of {', '.join(COMMANDS)}"}
        return self.handler(request)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.hub is not None:
            self.hub.close()
        for _ in range(self._workers):
            self._jobs.put((None, b"", ""))
        if self._sock is not None:
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(2 * TICK_S + 1)
            self._sock.close()
            try:
                self.path.unlink()
            except OSError:
                pass
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)
            self._reserve_fd = None


@dataclass
class _Reader:
    """A connection whose request line is still coming in."""
    conn: socket.socket
    last: float                 # when it last sent something
    data: bytes = b""


def _default_max_clients() -> int:
    """64, or fewer where the open-file limit is low (a quarter of it: the rig needs the rest)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return max(4, min(64, soft // 4)) if soft != resource.RLIM_INFINITY else 64


def _nesting_depth(line: bytes) -> int:
    """How deep the brackets of a JSON line go, strings skipped; checked before json.loads."""
    depth = deepest = 0
    in_string = escaped = False
    for byte in line:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:            # backslash
                escaped = True
            elif byte == 0x22:            # quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):        # [ {
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return deepest
