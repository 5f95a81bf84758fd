"""The notify/watchdog protocol against a fake notify socket, and the unit file itself."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from rig.daemon.notify import Notifier

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "vlp-rig.service"


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5)
    yield str(path), sock
    sock.close()


def messages(sock, n):
    return [sock.recv(4096).decode() for _ in range(n)]


def test_ready_status_watchdog_stopping_reach_the_socket(notify_socket):
    path, sock = notify_socket
    notifier = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "10000000"})
    assert notifier.ready("standby")
    assert notifier.status("running: point 6\nimage 3")
    assert notifier.watchdog()
    assert notifier.stopping()
    assert messages(sock, 4) == ["READY=1\nSTATUS=standby", "STATUS=running: point 6 image 3",
                                 "WATCHDOG=1", "STOPPING=1"]
    assert notifier.watchdog_interval_s == 5.0


def test_abstract_socket_names(notify_socket):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    name = f"vlp-rig-test-{os.getpid()}"
    sock.bind("\0" + name)
    sock.settimeout(5)
    try:
        assert Notifier.from_env({"NOTIFY_SOCKET": "@" + name}).ready()
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()


def test_without_systemd_nothing_is_sent_and_nothing_fails():
    notifier = Notifier.from_env({})
    assert not notifier.enabled and not notifier.ready() and notifier.watchdog_interval_s is None


def test_watchdog_meant_for_another_process_is_ignored(notify_socket):
    path, _ = notify_socket
    other = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    mine = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())})
    assert other.watchdog_interval_s is None and mine.watchdog_interval_s == 2.0


def test_a_vanished_socket_is_a_warning_not_a_crash(tmp_path):
    assert not Notifier(str(tmp_path / "gone")).ready()


def unit_settings() -> dict[str, list[str]]:
    settings: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            key, value = line.split("=", 1)
            settings.setdefault(key.strip(), []).append(value.strip())
    return settings


def test_unit_file_has_what_the_rig_needs():
    s = unit_settings()
    assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"] and "WatchdogSec" in s
    assert s["User"] == ["vlp-rig"]
    assert set(s["SupplementaryGroups"][0].split()) >= {"video", "dialout"}
    for hardening in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "ProtectKernelTunables",
                      "ProtectKernelModules", "ProtectControlGroups"):
        assert s[hardening] == ["yes"], hardening
    assert s["ProtectSystem"] == ["strict"] and s["ReadWritePaths"]
    # The camera and the serial devices must stay reachable.
    assert s.get("PrivateDevices", ["no"]) == ["no"]
    allowed = " ".join(s.get("DeviceAllow", []))
    if s.get("DevicePolicy") == ["closed"]:
        for device in ("char-video4linux", "char-media", "char-dma_heap", "char-ttyS", "char-ttyAMA",
                       "char-ttyUSB", "char-ttyACM"):
            assert device in allowed, device


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_unit_file_verifies(tmp_path):
    # verify wants the ExecStart binary to exist: point it at a stand-in in a copy of the unit.
    exe = tmp_path / "vlp-rig"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    text = UNIT.read_text().replace("/opt/vlp-rig/venv/bin/vlp-rig", str(exe))
    unit = tmp_path / "vlp-rig.service"
    unit.write_text(text)
    result = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True)
    output = result.stdout + result.stderr
    # Every complaint about the unit names it ("vlp-rig.service:12: Unknown key ...").
    assert result.returncode == 0 and "vlp-rig.service:" not in output, output


INSTALL = ROOT / "systemd" / "install.sh"


def test_install_script_parses_and_its_config_is_valid():
    assert subprocess.run(["bash", "-n", str(INSTALL)]).returncode == 0
    script = INSTALL.read_text()
    toml = script.split("<<TOML\n", 1)[1].split("\nTOML\n", 1)[0].replace("$DATA_DIR", "/var/lib/vlp-rig")
    from rig.config import parse
    cfg = parse(toml, "install.sh rig.toml")
    assert (cfg.camera.backend, cfg.servo.backend, cfg.display.backend) == ("picamera2", "herkulex-bridge", "nextion")
    assert cfg.capture.data_dir.startswith("/var/lib/vlp-rig")   # inside the unit's ReadWritePaths
    assert cfg.daemon.socket.startswith("/run/vlp-rig/")          # inside its RuntimeDirectory
    assert "--system-site-packages" in script and "python3-picamera2" in script
