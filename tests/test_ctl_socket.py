"""The control socket under load and hostile clients: it keeps answering, and says no cleanly.

Each test does what a buggy or hostile client did to the rig: many `ctl` clients at once, a
thousand idle connections past the open-file limit, a huge or deeply nested request line, a
client that connects and never speaks.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig.service import client as ctl_client
from rig.service import server as ctl_server


def slow_handler(request: dict) -> dict:
    """Like the daemon's loop: one request at a time, each taking a moment."""
    with slow_handler.lock:
        time.sleep(0.005)
    return {"ok": True, "status": {"state": "standby"}}


slow_handler.lock = threading.Lock()


@pytest.fixture
def server(tmp_path):
    s = ctl_server.CtlServer(tmp_path / "run" / "ctl.sock", slow_handler, idle_timeout_s=0.5)
    s.start()
    yield s
    s.close()


def raw_exchange(path, payload: bytes, timeout=20.0) -> bytes:
    """Send raw bytes (from a thread, so a server that stops reading cannot block us) and read
    what comes back until the server closes."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    sock.connect(str(path))

    def send():
        try:
            sock.sendall(payload)
        except OSError:
            pass           # the server stopped reading: what matters is its answer

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    data = b""
    try:
        while b"\n" not in data:
            chunk = sock.recv(4096)
            if not chunk:
                break
            data += chunk
    finally:
        sock.close()
    return data


def test_fifty_simultaneous_clients_are_all_served(server):
    answers, errors = [], []
    go = threading.Barrier(50)

    def client():
        go.wait()
        try:
            answers.append(ctl_client.request(server.path, {"cmd": "status"}, timeout_s=30))
        except Exception as exc:
            errors.append(str(exc))

    threads = [threading.Thread(target=client) for _ in range(50)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert errors == []
    assert len(answers) == 50 and all(a["ok"] for a in answers)


def test_an_oversized_request_gets_an_error_answer(server):
    answer = json.loads(raw_exchange(server.path, b"x" * (8 << 20)))
    assert answer["ok"] is False and "longer than" in answer["error"]
    assert ctl_client.request(server.path, {"cmd": "status"})["ok"]


def test_a_deeply_nested_request_gets_an_error_answer(server):
    line = b'{"cmd": "status", "x": ' + b"[" * 2000 + b"]" * 2000 + b"}\n"
    assert len(line) < ctl_server.MAX_REQUEST
    answer = json.loads(raw_exchange(server.path, line))
    assert answer["ok"] is False and "nested" in answer["error"]
    assert ctl_client.request(server.path, {"cmd": "status"})["ok"]


def test_a_silent_client_is_dropped_after_the_idle_timeout(server):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(20)
    sock.connect(str(server.path))
    try:
        answer = json.loads(sock.recv(4096))         # the server speaks first, then closes
        assert answer["ok"] is False and "no request" in answer["error"]
        assert sock.recv(4096) == b""
    finally:
        sock.close()


def test_idle_connections_cannot_lock_out_a_real_client(server):
    hogs = []
    try:
        for _ in range(3 * server.max_clients):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            try:
                s.connect(str(server.path))
            except BlockingIOError:
                pass
            hogs.append(s)
        assert ctl_client.request(server.path, {"cmd": "status"}, timeout_s=30)["ok"]
    finally:
        for s in hogs:
            s.close()


SERVER_UNDER_A_FILE_LIMIT = """
import resource, sys, time
resource.setrlimit(resource.RLIMIT_NOFILE, ({limit}, {limit}))
from rig.service.server import CtlServer
server = CtlServer(sys.argv[1], lambda request: {{"ok": True, "status": {{}}}})
server.start()
print("listening", flush=True)
sys.stdin.read()            # until the test closes our stdin
print("alive" if server.healthy() else "accept loop dead", flush=True)
"""


def test_idle_connections_past_the_open_file_limit_do_not_kill_the_socket(tmp_path):
    """Far more idle connections than the daemon may open files: later requests are still served."""
    path = tmp_path / "ctl.sock"
    proc = subprocess.Popen([sys.executable, "-c", SERVER_UNDER_A_FILE_LIMIT.format(limit=64), str(path)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    hogs = []
    try:
        assert proc.stdout.readline().strip() == "listening"
        for _ in range(400):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            try:
                s.connect(str(path))
            except (BlockingIOError, ConnectionRefusedError):
                pass
            hogs.append(s)
        served = sum(ctl_client.request(path, {"cmd": "status"}, timeout_s=30)["ok"] for _ in range(5))
        assert served == 5
        for s in hogs:
            s.close()
        hogs = []
        assert ctl_client.request(path, {"cmd": "status"}, timeout_s=30)["ok"]
        proc.stdin.close()
        assert proc.stdout.readline().strip() == "alive"
    finally:
        for s in hogs:
            s.close()
        proc.kill()
        proc.wait(10)
