"""Ports are pyserial URLs: a traffic dump (`spy://`) or a loopback is a config change."""

from __future__ import annotations

import pytest

from rig.devices.servo import open_servo
from rig.devices.servo.sim_drs0101 import SimulatedDRS0101
from rig.errors import ConfigError, DeviceError
from rig.protocols import herkulex as hx


def test_spy_url_dumps_the_real_packets(tmp_path):
    log = tmp_path / "traffic.txt"
    with SimulatedDRS0101() as twin:
        with open_servo(backend="herkulex", port=f"spy://{twin.port}?file={log}") as servo:
            servo.set_torque(True)
    dump = log.read_text().upper().replace(" ", "")
    # the probe, then the manual's known-good torque-on packet, byte for byte on the wire
    for packet in (hx.stat(0xFD), bytes.fromhex("FF FF 0A FD 03 A0 5E 34 01 60")):
        assert packet.hex().upper() in dump


def test_settings_come_from_a_config_section_and_overrides():
    from rig import config, wiring

    cfg = config.parse('[servo]\nbackend = "herkulex"\nport = "loop://"\ntimeout_s = 2.0\n')
    values = wiring.servo_keywords(cfg, port="/dev/ttyAMA0")
    assert values["backend"] == "herkulex" and values["port"] == "/dev/ttyAMA0"
    assert values["timeout_s"] == 2.0 and values["id"] == 0xFD
    assert wiring.servo_keywords(cfg)["port"] == "loop://"


def test_a_servo_setting_it_does_not_take_is_named():
    with pytest.raises(ConfigError, match="unknown setting 'home_deg'"):
        open_servo(backend="sim", home_deg=3.0)


def test_the_servo_defaults_are_the_configs():
    from rig.config import SCHEMA
    from rig.devices.servo import KEYS, ServoSettings

    assert {key: getattr(ServoSettings(), key) for key in KEYS} == {key: SCHEMA["servo"][key].default for key in KEYS}


def test_unknown_backend_and_missing_port_are_named():
    with pytest.raises(ConfigError):
        open_servo(backend="stepper")
    with pytest.raises(DeviceError, match="/dev/no-such-port"):
        open_servo(backend="herkulex", port="/dev/no-such-port")


def test_importing_the_servo_package_loads_no_backend():
    import subprocess
    import sys

    code = ("import sys, rig.devices.servo, rig.devices.servo.cli; "
            "print(any(m.startswith(('dynamixel_sdk', 'serial')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
