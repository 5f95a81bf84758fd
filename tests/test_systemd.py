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


def install_config():
    script = INSTALL.read_text()
    toml = script.split("<<TOML\n", 1)[1].split("\nTOML\n", 1)[0].replace("$DATA_DIR", "/var/lib/vlp-rig")
    from rig.config import parse
    return parse(toml, "install.sh rig.toml")


def test_the_unit_is_hardened_with_an_empty_capability_set_a_syscall_filter_and_limits():
    s = unit_settings()
    assert s["CapabilityBoundingSet"] == [""] and s["AmbientCapabilities"] == [""]
    assert "@system-service" in s["SystemCallFilter"] and s["SystemCallArchitectures"] == ["native"]
    assert s["MemoryMax"] and s["TasksMax"] and s["PrivateNetwork"] == ["yes"]


def _security_score(unit: Path) -> float | None:
    result = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)],
                            capture_output=True, text=True)
    for line in (result.stdout + result.stderr).splitlines():
        if "Overall exposure level" in line:
            return float(line.split(":")[-1].split()[0])
    return None


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_systemd_analyze_rates_the_unit_below_3(tmp_path):
    unit = tmp_path / "vlp-rig.service"
    unit.write_text(UNIT.read_text())
    score = _security_score(unit)
    if score is None:
        pytest.skip("this systemd-analyze cannot rate a unit file offline (systemd < 252)")
    assert score < 3.0, f"systemd-analyze security: {score}"


def _connects_as(path: Path, groups: list[int]) -> str:
    """Connect to `path` from a child that is user nobody with these supplementary groups."""
    pid = os.fork()
    if pid == 0:
        code = 9
        try:
            os.setgroups(groups)
            os.setgid(65534)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX)
            try:
                s.connect(str(path))
                code = 0
            except PermissionError:
                code = 1
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return {0: "connected", 1: "permission denied"}.get(os.waitstatus_to_exitcode(status), "failed")


@pytest.mark.skipif(os.geteuid() != 0, reason="becoming another user needs root")
def test_members_of_the_units_group_can_use_ctl_with_the_config_install_sh_writes():
    """The unit says members of its group may use ctl: with install.sh's rig.toml they can, and
    others cannot. `dialout` stands in for the vlp-rig group, which this machine lacks."""
    import grp
    import tempfile

    from rig.service.server import CtlServer, modes
    cfg, unit = install_config(), unit_settings()
    assert cfg.daemon.socket_group == unit["Group"][0] == "vlp-rig"
    assert unit["RuntimeDirectoryMode"] == [f"0{modes(cfg.daemon.socket_group)[0]:o}"]
    group = grp.getgrnam("dialout")
    base = Path(tempfile.mkdtemp())
    try:
        base.chmod(0o755)
        run_dir = base / "vlp-rig"                # as systemd makes RuntimeDirectory=: 0750, the unit's group
        run_dir.mkdir(mode=0o750)
        os.chown(run_dir, -1, group.gr_gid)
        run_dir.chmod(int(unit["RuntimeDirectoryMode"][0], 8))
        server = CtlServer(run_dir / "ctl.sock", lambda r: {"ok": True}, group.gr_name)
        server.start()
        try:
            assert _connects_as(server.path, [group.gr_gid]) == "connected"
            assert _connects_as(server.path, []) == "permission denied"
        finally:
            server.close()
    finally:
        shutil.rmtree(base, ignore_errors=True)
