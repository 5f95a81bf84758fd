"""Ports that are ours alone: serial ports open exclusively, and a held port or camera names its
holder (the service, when it is the service) and how to free it, before anything is opened."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from rig.cli import main
from rig.devices import holders
from rig.devices.servo.ports import open_port
from rig.devices.servo.sim_drs0101 import SimulatedDRS0101
from rig.errors import DeviceError

HOLD = ("import serial, sys; p = serial.Serial(sys.argv[1], 115200, exclusive=True); "
        "print('held', flush=True); sys.stdin.read()")


@pytest.fixture
def twin():
    with SimulatedDRS0101() as twin:
        yield twin


@pytest.fixture
def held(twin):
    """Another program holding the twin's port, as minicom or a second vlp-rig would."""
    process = subprocess.Popen([sys.executable, "-c", HOLD, twin.port], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    yield process
    process.stdin.close()
    process.wait(timeout=5)


@pytest.fixture
def no_service(monkeypatch):
    monkeypatch.setattr(holders, "service_state", lambda *a, **k: holders.ServiceState("inactive"))


def test_a_second_open_of_a_port_is_refused_naming_the_holder(twin, held, no_service):
    with pytest.raises(DeviceError, match=rf"serial port {twin.port} is in use by pid {held.pid} \(python"):
        open_port(twin.port, 115200)


def test_servo_commands_name_the_holder_before_touching_the_port(twin, held, no_service, capsys):
    assert main(["servo", "move", "30", "--backend", "herkulex", "--port", twin.port]) == 2
    err = capsys.readouterr().err
    assert f"in use by pid {held.pid}" in err and f"kill {held.pid}" in err
    assert twin.received == [] and twin.position_deg() == pytest.approx(0, abs=0.7)


def test_the_running_service_is_named_with_how_to_stop_it(twin, monkeypatch, capsys):
    # the service runs as its own user: its fds are unreadable, systemctl still tells
    monkeypatch.setattr(holders, "service_state", lambda *a, **k: holders.ServiceState("active", 4242))
    assert main(["servo", "status", "--backend", "herkulex", "--port", twin.port]) == 2
    err = capsys.readouterr().err
    assert "in use by the vlp-rig service (pid 4242)" in err and "sudo systemctl stop vlp-rig" in err
    assert twin.received == []


def test_camera_commands_say_the_service_holds_the_camera(monkeypatch, capsys):
    monkeypatch.setattr(holders, "service_state", lambda *a, **k: holders.ServiceState("active", 4242))
    assert main(["camera", "info", "--backend", "picamera2"]) == 2
    assert "the camera is in use by the vlp-rig service (pid 4242): stop it first" in capsys.readouterr().err


def test_a_holder_in_the_service_cgroup_is_the_service(tmp_path):
    proc = tmp_path / "proc"
    for pid, comm, cgroup, target in ((311, "vlp-rig", "0::/system.slice/vlp-rig.service", "/dev/media1"),
                                      (312, "bash", "0::/user.slice", "/dev/pts/0")):
        (proc / str(pid) / "fd").mkdir(parents=True)
        (proc / str(pid) / "comm").write_text(comm + "\n")
        (proc / str(pid) / "cgroup").write_text(cgroup + "\n")
        os.symlink(target, proc / str(pid) / "fd" / "7")
    found = holders.holders_of(holders.CAMERA_DEVICES, proc, prefix=True)
    assert found == [holders.Holder(311, "vlp-rig", True)]
    reason = holders.busy_reason("the camera", found, holders.ServiceState("unknown"))
    assert reason.startswith("the camera is in use by the vlp-rig service (pid 311)")


def test_a_fake_systemctl_is_read_for_state_and_main_pid(tmp_path):
    tool = tmp_path / "systemctl"
    tool.write_text('#!/bin/sh\ncase "$1" in is-active) echo active;; show) echo 977;; esac\n')
    tool.chmod(0o755)
    assert holders.service_state(str(tool)) == holders.ServiceState("active", 977)
    assert holders.service_state(str(tmp_path / "none")).state == "unknown"
