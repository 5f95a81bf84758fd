"""`vlp-rig doctor`: each fault it knows, injected into a twin (or handed in as the file or state
it reads), is reported with its fix, and the exit code follows the worst check."""

from __future__ import annotations

import contextlib
import importlib
import json
import sys
from pathlib import Path

import pytest

from rig.cli import main
from rig.config import defaults
from rig.devices import holders
from rig.devices.servo.pty_twin import PtyTwin
from rig.devices.servo.sim_drs0101 import SimulatedDRS0101
from rig.doctor import cli as doctor, devices, host
from rig.doctor.report import Check, exit_code, line

BOOKWORM = {"PRETTY_NAME": "Debian GNU/Linux 12 (bookworm)", "VERSION_CODENAME": "bookworm"}
TRIXIE = {"PRETTY_NAME": "Debian GNU/Linux 13 (trixie)", "VERSION_CODENAME": "trixie"}
PI5 = "Raspberry Pi 5 Model B Rev 1.0"


class Silent(PtyTwin):
    """A port with nothing alive at the far end."""
    name = "silent"

    def on_bytes(self, data: bytes) -> bytes:
        return b""


@pytest.fixture
def no_service(monkeypatch):
    monkeypatch.setattr(holders, "service_state", lambda *a, **k: holders.ServiceState("inactive"))


@pytest.fixture
def fake_picamera2(monkeypatch):
    module = importlib.import_module("rig.devices.camera.picamera2_twin")
    monkeypatch.setitem(sys.modules, "picamera2", module)
    module.RIG.reset()
    yield module
    module.RIG.reset()


# ---- scoring and printing -----------------------------------------------------------------

def test_the_exit_code_follows_the_worst_check_and_a_line_carries_the_fix():
    good, odd, bad = Check("a", "ok", "fine"), Check("b", "warn", "odd", "look"), Check("c", "fail", "broken", "mend")
    assert exit_code([good, Check("s", "skip", "n/a")]) == 0
    assert exit_code([good, odd]) == 1 and exit_code([odd, bad, good]) == 2
    assert line(bad).startswith("FAIL  c ") and line(bad).endswith("broken -> mend")
    with pytest.raises(ValueError):
        Check("x", "bad", "")


# ---- the computer -------------------------------------------------------------------------

@pytest.mark.parametrize("release, machine, bits, python, level, words", [
    (BOOKWORM, "aarch64", 64, (3, 11), "ok", "bookworm"),
    (TRIXIE, "aarch64", 64, (3, 13), "ok", "trixie"),
    (BOOKWORM, "armv7l", 32, (3, 11), "fail", "install the 64-bit Raspberry Pi OS"),
    (BOOKWORM, "aarch64", 32, (3, 11), "fail", "no 32-bit ARM wheels"),       # 64-bit kernel, 32-bit userland
    (TRIXIE, "aarch64", 64, (3, 11), "fail", "system's python3.13"),
    ({"PRETTY_NAME": "Debian 11", "VERSION_CODENAME": "bullseye"}, "aarch64", 64, (3, 11), "warn", "untested"),
])
def test_os_architecture_and_python(release, machine, bits, python, level, words):
    check = host.platform_check(release=release, board=PI5, machine=machine, pointer_bits=bits, python=python)
    assert check.level == level and words in line(check)


def apt_dist(tmp_path: Path, numpy_version: str) -> Path:
    dist = tmp_path / "dist-packages"
    (dist / f"numpy-{numpy_version}.egg-info").mkdir(parents=True)
    (dist / "simplejpeg").mkdir()
    return dist


def test_a_pip_numpy_2_shadowing_bookworms_numpy_is_named_with_its_fix(tmp_path):
    dist = apt_dist(tmp_path, "1.24.2")
    check = host.numpy_abi_check(dist=dist, numpy_version="2.2.6", search_path=[str(dist)],
                                 numpy_file="/opt/vlp-rig/venv/lib/python3.11/site-packages/numpy/__init__.py")
    assert check.level == "fail"
    assert "numpy 2.2.6 from /opt/vlp-rig/venv/lib/python3.11/site-packages shadows apt's numpy 1.24.2" in check.detail
    assert "pip uninstall numpy" in check.fix
    same = host.numpy_abi_check(dist=dist, numpy_version="1.24.2", search_path=[str(dist)],
                                numpy_file=str(dist / "numpy" / "__init__.py"))
    assert same.level == "ok" and "compatible" in same.detail


@pytest.mark.parametrize("apt, running, level", [("2.2.4", "1.26.4", "ok"), ("2.2.4", "1.24.2", "fail"),
                                                 ("1.24.2", "1.26.4", "ok")])
def test_numpy_2_builds_run_on_numpy_1_25_and_later(tmp_path, apt, running, level):
    dist = apt_dist(tmp_path, apt)
    check = host.numpy_abi_check(dist=dist, numpy_version=running, search_path=[str(dist)],
                                 numpy_file="/v/lib/site-packages/numpy/__init__.py")
    assert check.level == level


def test_numpy_is_fine_where_no_apt_module_can_see_it(tmp_path):
    dist = apt_dist(tmp_path, "1.24.2")
    check = host.numpy_abi_check(dist=dist, numpy_version="2.2.6", numpy_file="/v/numpy/__init__.py", search_path=[])
    assert check.level == "ok"


def test_picamera2_import_broken_by_numpy_names_the_fix(tmp_path, monkeypatch):
    from rig.devices.camera.picamera2_backend import _import_picamera2

    package = tmp_path / "picamera2"
    package.mkdir()
    (package / "__init__.py").write_text('raise ValueError("numpy.dtype size changed, may indicate binary '
                                         'incompatibility. Expected 96 from C header, got 88 from PyObject")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "picamera2", raising=False)
    check = host.picamera2_check(_import_picamera2)
    assert check.level == "fail" and "dtype size changed" in check.detail and "pip uninstall numpy" in check.detail


def test_picamera2_that_imports_is_ok(fake_picamera2):
    from rig.devices.camera.picamera2_backend import _import_picamera2

    assert host.picamera2_check(_import_picamera2).level == "ok"


def test_a_missing_camera_overlay_is_named(tmp_path):
    config = tmp_path / "config.txt"
    config.write_text("dtparam=audio=on\n#camera_auto_detect=1\ncamera_auto_detect=0\n")
    check = host.camera_overlay_check((config,))
    assert check.level == "fail" and f"add camera_auto_detect=1 (or dtoverlay=imx219) to {config}" in check.fix
    config.write_text("dtparam=audio=on\ndtoverlay=imx219,rotation=180\n")
    assert host.camera_overlay_check((config,)).level == "ok"


def test_missing_groups_are_named_with_the_usermod_line():
    cfg = defaults().with_overrides({"camera": {"backend": "picamera2"}, "servo": {"backend": "herkulex-bridge"}})
    check = host.groups_check(doctor.needed_groups(cfg), {"pi", "video"}, "pi")
    assert check.level == "fail" and "pi is not in dialout (dialout for the serial ports)" in check.detail
    assert check.fix == "sudo usermod -a -G dialout pi, then log in again"
    assert host.groups_check(doctor.needed_groups(cfg), {"video", "dialout"}, "pi").level == "ok"


def test_disk_space_against_the_sessions_floor(tmp_path):
    class Usage:
        def __init__(self, free_mb):
            self.free = free_mb * 1e6

    assert host.disk_check(tmp_path / "captures", 200, lambda p: Usage(150)).level == "fail"
    assert host.disk_check(tmp_path / "captures", 200, lambda p: Usage(600)).level == "warn"
    assert host.disk_check(tmp_path / "captures", 200, lambda p: Usage(90_000)).level == "ok"


def test_a_running_service_is_named_with_the_commands_it_collides_with():
    check = host.service_check(holders.ServiceState("active", 812))
    assert check.level == "warn" and "(pid 812)" in check.detail and "`vlp-rig servo`" in check.detail
    assert "sudo systemctl stop vlp-rig" in check.fix
    assert host.service_check(holders.ServiceState("failed")).level == "fail"
    assert host.service_check(holders.ServiceState("inactive")).level == "ok"


def test_while_the_service_runs_the_devices_are_not_opened_under_it():
    cfg = defaults().with_overrides({"servo": {"backend": "herkulex", "port": "/dev/ttyNOTHERE"}})
    checks = doctor.gather(cfg, service=holders.ServiceState("active", 812))
    skipped = {c.name for c in checks if c.level == "skip" and "running service holds it" in c.detail}
    assert skipped == {"camera", "servo contact", "display"}


# ---- the camera (the picamera2 twin) ------------------------------------------------------------

def picamera2_opener(fake):
    from rig.devices.camera.picamera2_backend import Picamera2Camera

    return lambda: Picamera2Camera(0, module=fake)


@pytest.mark.slow
def test_the_camera_twin_passes_every_camera_check(fake_picamera2):
    checks = devices.camera_checks(picamera2_opener(fake_picamera2))
    assert [c.level for c in checks] == ["ok"] * 5
    text = "\n".join(map(line, checks))
    assert "imx219 through the picamera2 backend" in text and "SBGGR10 3280x2464, 10 bits, Bayer BGGR" in text
    assert "3280x2464" in text and "180°" in text


@pytest.mark.slow
def test_a_camera_mounted_otherwise_is_a_warning(fake_picamera2):
    fake_picamera2.RIG.rotation = 0
    rotation = devices.camera_checks(picamera2_opener(fake_picamera2))[-1]
    assert rotation.level == "warn" and "Rotation 0, not the rig's 180" in rotation.detail


def test_no_camera_and_a_busy_camera_fail_with_their_reason(fake_picamera2):
    fake_picamera2.RIG.cameras = 0
    [missing] = devices.camera_checks(picamera2_opener(fake_picamera2))
    assert missing.level == "fail" and "is the ribbon cable in" in missing.detail
    fake_picamera2.RIG.reset()
    with fake_picamera2.Picamera2(0):            # another program has it
        [busy] = devices.camera_checks(picamera2_opener(fake_picamera2))
    assert busy.level == "fail" and "is another program using it?" in busy.detail


# ---- the servo on a direct link (the DRS-0101 twin at a chosen rate) --------------------------------

def test_a_factory_servo_at_115200_is_found_and_the_baud_command_named(no_service):
    with SimulatedDRS0101(baud=115_200) as twin:
        [check] = devices.servo_direct_checks(twin.port, 57_600, 0xFD, 0.1)
    assert check.level == "fail"
    assert check.detail == f"no answer at 57600 baud on {twin.port}; the servo answers at 115200 (factory)"
    assert check.fix.startswith(f"run `vlp-rig servo baud 57600 --backend herkulex --port {twin.port} --baudrate 115200`")


def test_a_servo_at_the_configured_rate_answers_and_its_faults_are_named(no_service):
    with SimulatedDRS0101(baud=57_600) as twin:
        [good] = devices.servo_direct_checks(twin.port, 57_600, 0xFD, 0.1)
        twin.inject_fault("overload")
        [faulty] = devices.servo_direct_checks(twin.port, 57_600, 0xFD, 0.1)
    assert good.level == "ok" and "answers" in good.detail
    assert faulty.level == "warn" and "overload" in faulty.detail


def test_a_servo_silent_at_every_rate_points_at_the_wiring(no_service):
    with Silent() as twin:
        [check] = devices.servo_direct_checks(twin.port, 57_600, 0xFD, 0.02)
    assert check.level == "fail" and "at no rate a DRS-0101 offers" in check.detail and "7-12 V" in check.fix


def test_a_held_servo_port_names_its_holder(monkeypatch):
    monkeypatch.setattr(holders, "service_state", lambda *a, **k: holders.ServiceState("active", 812))
    with SimulatedDRS0101() as twin:
        [check] = devices.servo_direct_checks(twin.port, 115_200, 0xFD, 0.1)
        assert twin.received == []
    assert check.level == "fail" and "in use by the vlp-rig service (pid 812)" in check.detail


# ---- the bridge (its protocol core built for Linux, between the host and the DRS-0101 twin) ----------

@contextlib.contextmanager
def bridge_to(servo_baud: int):
    from rig.devices.servo.twins import BRIDGE_HOST, ensure_built, pty_process

    bridge = ensure_built(BRIDGE_HOST, "host")
    with SimulatedDRS0101(baud=servo_baud) as twin, pty_process([str(bridge), twin.port]) as port:
        yield port, twin


@pytest.mark.slow
def test_the_bridge_handshake_and_the_servo_behind_it(no_service):
    with bridge_to(57_600) as (port, _):
        checks = devices.bridge_checks(port, 115_200, 57_600, 0xFD, 0.1)
    assert [c.level for c in checks] == ["ok", "ok", "ok"]
    assert checks[0].detail.startswith("protocol v2 (this host v2), firmware ")


@pytest.mark.slow
def test_a_factory_servo_behind_the_57600_bridge_is_named_with_the_firmware_route(no_service):
    with bridge_to(115_200) as (port, _):
        checks = devices.bridge_checks(port, 115_200, 57_600, 0xFD, 0.1)
    contact = checks[-1]
    assert contact.level == "fail" and "a factory DRS-0101 runs at 115200" in contact.detail
    assert "make -C arduino uno-115200" in contact.fix
    assert "vlp-rig servo baud 57600 --backend herkulex-bridge --baudrate 115200" in contact.fix


@pytest.mark.slow
def test_the_bridge_rate_against_the_servo_rate(no_service):
    with bridge_to(57_600) as (port, _):
        checks = devices.bridge_checks(port, 115_200, 115_200, 0xFD, 0.1)
    assert checks[-1].level == "fail" and checks[-1].name == "bridge/servo rate"
    assert checks[-1].fix.startswith("set [servo] baudrate = 57600, or flash")


def test_no_bridge_firmware_is_named_with_how_to_flash(no_service):
    with Silent() as twin:
        [check] = devices.bridge_checks(twin.port, 115_200, 57_600, 0xFD, 0.1)
    assert check.level == "fail" and "no bridge firmware answers" in check.detail
    assert "make -C arduino uno" in check.fix


# ---- the display (the Nextion emulator) ---------------------------------------------------------

def test_the_emulated_display_answers_with_its_model():
    from rig.devices.display.sim import SimDisplay

    [check] = devices.display_checks(SimDisplay, "the emulated display")
    assert check.level == "ok" and check.detail.startswith("NX3224T028_011R answers")


def test_a_display_of_another_model_is_a_warning(monkeypatch):
    from rig.devices.display import sim

    monkeypatch.setattr(sim, "COMOK", b"comok 1,30601-0,NX4832T035_011R,163,61488,0000000000000000,4194304")
    [check] = devices.display_checks(sim.SimDisplay, "the emulated display")
    assert check.level == "warn" and "NX4832T035_011R" in check.detail and "NX3224T028" in check.detail


def test_a_silent_display_fails_with_what_to_check():
    from rig.devices.display.nextion import NextionDisplay

    with Silent() as twin:
        [check] = devices.display_checks(lambda: NextionDisplay(twin.port, 9600), twin.port, timeout_s=1.0)
    assert check.level == "fail" and "no answer to `connect`" in check.detail and "9600" in check.fix


# ---- the command --------------------------------------------------------------------------

def test_doctor_on_the_simulated_rig_prints_json_and_exits_by_the_worst(no_service, capsys):
    assert main(["doctor", "--sim", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    names = [c["name"] for c in report["checks"]]
    for name in ("os/python", "numpy ABI", "groups", "disk", "service", "camera", "servo contact", "display"):
        assert name in names
    assert report["exit_code"] == 0 and {c["level"] for c in report["checks"]} <= {"ok", "skip"}


def test_doctor_names_a_factory_servo_on_the_configured_port(no_service, tmp_path, capsys):
    with SimulatedDRS0101(baud=115_200) as twin:
        config = tmp_path / "rig.toml"
        config.write_text(f'[servo]\nbackend = "herkulex"\nport = "{twin.port}"\nbaudrate = 57600\n')
        assert main(["doctor", "--config", str(config)]) == 2
    out = capsys.readouterr().out
    assert "FAIL  servo contact" in out and "the servo answers at 115200 (factory)" in out
    assert f"run `vlp-rig servo baud 57600 --backend herkulex --port {twin.port} --baudrate 115200`" in out
    assert out.splitlines()[-1].endswith("1 failures")
