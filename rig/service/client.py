"""The control socket's client: one request line, one answer line (`rig.service.server` serves it).

The client retries while the server's backlog is full or the server asks it to; every failure to
reach the server is a DeviceError that names the socket.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

from rig.errors import DeviceError

MAX_ANSWER = 1 << 20          # what the client reads from the daemon at most
READ_CHUNK = 4096


def request(path: str | Path, message: dict, timeout_s: float = 60.0, retry_s: float = 15.0) -> dict:
    """Send one request to the daemon and return its answer. While the backlog is full (EAGAIN)
    or the daemon asks for it (busy), try again with a growing pause for up to `retry_s`."""
    deadline = time.monotonic() + retry_s
    pause = 0.01
    while True:
        try:
            answer = _request_once(path, message, timeout_s)
        except BlockingIOError:
            answer = {"ok": False, "error": "the daemon's backlog is full", "retry": True}
        if not answer.get("retry") or time.monotonic() + pause > deadline:
            answer.pop("retry", None)
            return answer
        time.sleep(pause)
        pause = min(2 * pause, 0.5)


def _request_once(path: str | Path, message: dict, timeout_s: float) -> dict:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(str(path))
        try:
            sock.sendall((json.dumps(message) + "\n").encode())
        except (BrokenPipeError, ConnectionResetError):
            pass                        # the server said no before reading: its answer is waiting
        line = _read_line(sock)
    except FileNotFoundError:
        raise DeviceError(f"no daemon socket at {path} (is `vlp-rig run` running?)") from None
    except PermissionError:
        raise DeviceError(f"not allowed to use {path} (run as the daemon's user or group)") from None
    except BlockingIOError:
        raise
    except OSError as exc:
        raise DeviceError(f"cannot talk to the daemon at {path}: {exc.strerror or exc}") from exc
    except ValueError:
        raise DeviceError(f"the daemon at {path} answered more than {MAX_ANSWER} bytes") from None
    finally:
        sock.close()
    if not line:
        return {"ok": False, "error": f"the daemon at {path} closed the connection without an answer", "retry": True}
    try:
        answer = json.loads(line.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise DeviceError(f"the daemon at {path} answered something that is not JSON") from None
    if not isinstance(answer, dict):
        raise DeviceError(f"the daemon at {path} answered something that is not a JSON object")
    return answer


def _read_line(conn: socket.socket) -> bytes:
    data = b""
    while b"\n" not in data:
        chunk = conn.recv(READ_CHUNK)
        if not chunk:
            break
        data += chunk
        if len(data) > MAX_ANSWER:
            raise ValueError("answer too long")
    return data.split(b"\n", 1)[0]
