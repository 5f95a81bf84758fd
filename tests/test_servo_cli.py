"""`vlp-rig servo` as a person at the rig uses it: printed angles, plain fault words, exit codes."""

from __future__ import annotations

import re

import pytest

from rig.cli import main
from rig.devices.servo.sim_drs0101 import ARRIVAL_DEG, SimulatedDRS0101


@pytest.fixture
def twin():
    with SimulatedDRS0101() as twin:
        yield twin


def _angle(text: str, prefix: str) -> float:
    return float(re.search(prefix + r" (-?\d+\.\d+)°", text).group(1))


def test_move_with_the_sim_backend_prints_the_measured_angle(capsys):
    assert main(["servo", "move", "90", "--backend", "sim"]) == 0
    out = capsys.readouterr().out
    assert _angle(out, "moved to") == pytest.approx(90, abs=ARRIVAL_DEG)
    assert "in position, torque on" in out


def test_port_override_reaches_a_real_backend_and_step_is_relative(twin, capsys):
    assert main(["servo", "--backend", "herkulex", "--port", twin.port, "move", "40"]) == 0
    assert main(["servo", "step", "-25", "--backend", "herkulex", "--port", twin.port]) == 0
    out = capsys.readouterr().out.splitlines()
    assert _angle(out[-1], "servo at") == pytest.approx(15, abs=1.3)
    assert twin.position_deg() == pytest.approx(15, abs=1.3)


def test_torque_off_and_home(twin, capsys):
    args = ["--backend", "herkulex", "--port", twin.port]
    assert main(["servo", "torque", "off", *args]) == 0
    assert "torque off" in capsys.readouterr().out
    assert main(["servo", "home", *args]) == 0
    assert _angle(capsys.readouterr().out, "servo at") == pytest.approx(0, abs=ARRIVAL_DEG)


def test_a_fault_is_named_and_exits_non_zero(twin, capsys):
    twin.inject_fault("overheating")
    assert main(["servo", "move", "10", "--backend", "herkulex", "--port", twin.port]) == 3
    captured = capsys.readouterr()
    assert "overheating" in captured.err and "FAULT: overheating" in captured.out
    assert twin.position_deg() == pytest.approx(0, abs=0.7)


def test_status_with_a_fault_exits_non_zero(twin, capsys):
    twin.inject_fault("input voltage")
    assert main(["servo", "status", "--backend", "herkulex", "--port", twin.port]) == 3
    assert "input voltage" in capsys.readouterr().out


def test_no_answer_is_a_timeout_exit(capsys):
    assert main(["servo", "status", "--backend", "herkulex", "--port", "loop://"]) == 4
    assert "timeout" in capsys.readouterr().err


def test_an_angle_beyond_the_limits_is_an_error(capsys):
    assert main(["servo", "move", "200"]) == 2
    assert "outside" in capsys.readouterr().err


def test_baud_writes_reads_back_reboots_and_reconnects_at_the_new_rate(twin, capsys):
    from rig.protocols import herkulex as hx

    args = ["--backend", "herkulex", "--port", twin.port]
    assert main(["servo", "baud", "57600", *args]) == 0
    out = capsys.readouterr().out
    assert "EEPROM now holds 57600 baud (read back); rebooted" in out
    assert "servo answers at 57600 baud: set [servo] baudrate = 57600" in out
    assert twin.eeprom[hx.Eep.BAUD_RATE] == 0x22 and twin.device_baud() == 57600
    assert main(["servo", "status", *args, "--timeout", "0.5"]) == 4       # 115200 no longer answers
    assert main(["servo", "status", *args, "--baudrate", "57600"]) == 0
    assert "servo at" in capsys.readouterr().out


@pytest.mark.parametrize("rate", ["12345", "9600", "19200"])   # the baud register takes 0x01-0x22 only
def test_baud_refuses_a_rate_the_servo_does_not_have(twin, capsys, rate):
    with pytest.raises(SystemExit) as exit_info:
        main(["servo", "baud", rate, "--backend", "herkulex", "--port", twin.port])
    assert exit_info.value.code == 2
    assert twin.eeprom[4] == 0x10                           # nothing written
    assert "57600" in capsys.readouterr().err and twin.received == []


def test_home_from_home_says_no_move_and_a_miss_names_the_servos_margin(twin, capsys):
    args = ["--backend", "herkulex", "--port", twin.port]
    assert main(["servo", "home", *args]) == 0
    out = capsys.readouterr().out
    assert out.startswith("already home at 0.00° (home_deg 0.00°): no move")
    assert "moved" not in out and twin.position_deg() == pytest.approx(0, abs=1e-6)
    assert main(["servo", "move", "90", *args]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    # 90° is 276.9 counts from centre: the servo rests on a whole count, at most one short of it
    assert _angle(first, "moved to") == pytest.approx(90, abs=2 * 0.3255)
    if "commanded" in first:
        assert first.endswith("(commanded 90.00°, within the servo's margin of ±0.98°)")


def test_the_simulated_servo_rests_short_of_its_goal_never_past_it(capsys):
    from rig.protocols import herkulex as hx

    for seed in range(6):
        with SimulatedDRS0101(seed=seed) as twin:
            assert main(["servo", "move", "40", "--backend", "herkulex", "--port", twin.port]) == 0
            rest = round(twin.position())
            assert hx.angle_to_count(40.0) - 1 <= rest <= hx.angle_to_count(40.0)
            assert main(["servo", "step", "-20", "--backend", "herkulex", "--port", twin.port]) == 0
            goal = hx.angle_to_count(hx.count_to_angle(rest) - 20.0)
            assert goal <= round(twin.position()) <= goal + 1
    capsys.readouterr()
