"""The firmware's protocol core, built with g++ for this machine, passes its own unit tests."""

from __future__ import annotations

import subprocess

from rig.devices.servo.twins import ARDUINO_DIR, ensure_built


def test_firmware_core_host_unit_tests_pass():
    binary = ensure_built(ARDUINO_DIR / "build" / "test_bridge_core", "check")
    result = subprocess.run([str(binary)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "all host tests passed" in result.stdout

