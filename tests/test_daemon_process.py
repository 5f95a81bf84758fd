"""`vlp-rig run` as its own process, killed mid-session: the restart resumes, losing and duplicating nothing."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.service import client as ctl_client

CONFIG = """
[capture]
write_dng = true
[servo]
settle_s = 0.0
[display]
backend = "none"
[sim]
binning = 8
"""


class DaemonProcess:
    def __init__(self, tmp_path: Path):
        self.config = tmp_path / "rig.toml"
        self.config.write_text(CONFIG)
        self.data = tmp_path / "data"
        self.socket = tmp_path / "run" / "ctl.sock"
        self.log = tmp_path / "daemon.log"
        self.proc: subprocess.Popen | None = None

    def start(self, env: dict | None = None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig", "run", "--config", str(self.config), "--data", str(self.data),
             "--socket", str(self.socket)], stderr=open(self.log, "ab"), stdout=subprocess.DEVNULL,
            env={**os.environ, **(env or {})})
        self.wait_for(lambda s: s["reason"] != "opening the devices", timeout=60)

    def status(self) -> dict | None:
        try:
            return ctl_client.request(self.socket, {"cmd": "status"}, timeout_s=5)["status"]
        except Exception:
            return None

    def wait_for(self, predicate, timeout=60.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}: {self.log.read_text()}")
            status = self.status()
            if status is not None and predicate(status):
                return status
            time.sleep(0.05)
        raise AssertionError(f"not reached; status {self.status()}; log: {self.log.read_text()[-2000:]}")

    def finish(self, timeout=120.0) -> dict:
        """Wait for the running session to end; it must end done."""
        status = self.wait_for(lambda s: s["state"] in ("done", "error"), timeout)
        assert status["state"] == "done", status["reason"]
        return status

    def signal(self, signum: int, timeout=60.0) -> int:
        self.proc.send_signal(signum)
        return self.proc.wait(timeout)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def daemon(tmp_path):
    d = DaemonProcess(tmp_path)
    yield d
    d.close()


def check_session_folder(folder: Path, total: int) -> None:
    """Each image once in the manifest, every file it names whole on disk, nothing else."""
    entries = [json.loads(line) for line in (folder / "manifest.jsonl").read_text().splitlines()]
    assert sorted(e["iteration"] for e in entries) == list(range(1, total + 1))
    named = set()
    for entry in entries:
        for name, size in entry["files"].items():
            assert (folder / name).stat().st_size == size, name
            named.add(name)
    on_disk = {p.name for p in folder.iterdir() if p.name.startswith("VLP_")}
    assert on_disk == named
    assert not list(folder.glob(".*.tmp"))


@pytest.mark.slow
def test_kill_9_mid_session_then_restart_resumes(daemon):
    daemon.start()
    answer = ctl_client.request(daemon.socket, {"cmd": "start", "point": "6", "step": "20"})
    assert answer["ok"], answer
    daemon.wait_for(lambda s: s["done"] >= 3)
    daemon.proc.kill()                       # kill -9: no chance to finish anything
    daemon.proc.wait(10)
    folder = next(daemon.data.glob("point_6_*"))
    before = len((folder / "manifest.jsonl").read_text().splitlines())
    assert before >= 3
    daemon.start()                           # as systemd's Restart=on-failure does
    status = daemon.finish()
    assert status["folder"] == str(folder) and status["done"] == 17
    check_session_folder(folder, 17)
    assert len(list(daemon.data.glob("point_*"))) == 1
    assert daemon.signal(signal.SIGTERM) == 0


@pytest.mark.slow
def test_sigterm_mid_session_stops_cleanly_and_restart_resumes(daemon):
    daemon.start()
    assert ctl_client.request(daemon.socket, {"cmd": "start", "point": "9", "step": "20"})["ok"]
    daemon.wait_for(lambda s: s["done"] >= 2)
    assert daemon.signal(signal.SIGTERM) == 0     # finishes the image in hand, exits 0
    assert not daemon.socket.exists()
    folder = next(daemon.data.glob("point_9_*"))
    written = len((folder / "manifest.jsonl").read_text().splitlines())
    assert 2 <= written < 17
    assert "SIGTERM: finishing the image in progress" in daemon.log.read_text()
    daemon.start()
    daemon.finish()
    check_session_folder(folder, 17)
    assert daemon.signal(signal.SIGTERM) == 0


def test_under_a_fake_systemd_the_daemon_notifies_ready_watchdog_and_stopping(daemon, tmp_path):
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(tmp_path / "notify"))
    sink.settimeout(30)
    try:
        daemon.start(env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "1000000"})
        got = []
        while got.count("WATCHDOG=1") < 2:
            got.append(sink.recv(4096).decode())
        assert got[0].startswith("READY=1")
        assert daemon.signal(signal.SIGTERM) == 0
        while not got[-1].startswith("STOPPING=1"):
            got.append(sink.recv(4096).decode())
    finally:
        sink.close()


def test_a_second_rig_on_the_same_data_folder_is_refused_naming_the_first(daemon, tmp_path):
    """Another daemon (with its own socket) or a `session` on the folder a daemon is writing
    must not touch it: refused with the first one's PID, and the first session stays whole."""
    daemon.start()
    assert ctl_client.request(daemon.socket, {"cmd": "start", "point": "6", "step": "40"})["ok"]
    daemon.wait_for(lambda s: s["done"] >= 1)
    base = [sys.executable, "-m", "rig"]
    for argv in (["run", "--config", str(daemon.config), "--data", str(daemon.data),
                  "--socket", str(tmp_path / "other" / "ctl.sock")],
                 ["session", "--sim", "--data", str(daemon.data), "--point", "7", "--step", "40"]):
        second = subprocess.run(base + argv, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"in use by vlp-rig run (PID {daemon.proc.pid})" in second.stderr, second.stderr
    daemon.finish()
    check_session_folder(next(daemon.data.glob("point_6_*")), 9)
    assert len(list(daemon.data.glob("point_*"))) == 1
    assert daemon.signal(signal.SIGTERM) == 0
