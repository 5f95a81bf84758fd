"""One behaviour suite that every servo backend passes, each real backend against its simulated twin.

A *twin* is the simulated hardware at the far end of the wire: `position_deg()`, `moving()`,
`inject_fault(name)`, `muted`. The backend under test only sees bytes on a pty.
"""

from __future__ import annotations

import threading
import time

import pytest

from rig.devices.base import ServoFault, ServoTimeout
from rig.devices.servo.twins import open_twin_rig, twin_backends
from rig.devices.servo.sim_drs0101 import ARRIVAL_DEG

# reply_timeout_s is generous: a loaded machine can starve the twins for longer than 0.1 s
FAST = dict(settle_s=0.0, speed_dps=600.0, timeout_s=3.0, reply_timeout_s=0.3)
FAULTS = ["overload", "overheating", "input voltage", "pot limit"]


BACKENDS = twin_backends()


# the real Uno firmware under simavr runs at a fraction of real time
@pytest.fixture(params=[pytest.param(b, marks=pytest.mark.slow) if "@simavr" in b else b for b in BACKENDS])
def rig(request):
    with open_twin_rig(request.param, **FAST) as (servo, twin):
        yield servo, twin


def test_starts_at_home_with_no_faults_and_320_degrees_of_travel(rig):
    servo, twin = rig
    status = servo.status()
    assert status.faults == ()
    assert status.angle_deg == pytest.approx(0.0, abs=0.7)
    low, high = servo.limits_deg
    assert low < -150 and high > 150 and 300 <= high - low <= 340


def test_move_returns_the_measured_angle_within_tolerance(rig):
    servo, twin = rig
    measured = servo.move_to(90.0)
    # a HerkuleX parks anywhere within its in-position margin (3 counts, 0.975°)
    assert measured == pytest.approx(90.0, abs=1.0)
    assert twin.position_deg() == pytest.approx(measured, abs=0.4)
    status = servo.status()
    assert status.in_position and not status.moving and status.torque_on
    assert status.angle_deg == pytest.approx(measured, abs=0.65)


def test_a_move_takes_time_and_passes_through_the_angles_between(rig):
    servo, twin = rig
    servo.move_to(-120.0)
    result = {}
    done = threading.Thread(target=lambda: result.update(measured=servo.move_to(120.0)))
    done.start()
    seen = []
    while done.is_alive():
        if twin.moving():
            seen.append(twin.position_deg())
        time.sleep(0.01)
    done.join()
    assert any(-100 < angle < 100 for angle in seen), seen
    assert result["measured"] == pytest.approx(120.0, abs=ARRIVAL_DEG)
    assert twin.position_deg() == pytest.approx(120.0, abs=ARRIVAL_DEG)


def test_each_fault_stops_a_move_with_its_plain_name_and_clears(rig):
    servo, twin = rig
    assert {"overload", "overheating", "input voltage"} <= set(twin.FAULTS)   # what every servo reports
    for fault in twin.FAULTS:
        servo.move_to(30.0)
        twin.inject_fault(fault)
        assert fault in servo.status().faults
        with pytest.raises(ServoFault) as caught:
            servo.move_to(60.0)
        assert fault in caught.value.faults and fault in str(caught.value)
        assert twin.position_deg() == pytest.approx(30.0, abs=ARRIVAL_DEG)
        servo.clear_faults()
        assert servo.status().faults == ()
        assert servo.move_to(60.0) == pytest.approx(60.0, abs=ARRIVAL_DEG)


def test_every_herkulex_twin_can_raise_the_four_rig_faults():
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

    assert set(FAULTS) <= set(SimulatedDRS0101.FAULTS)


def test_an_angle_outside_the_limits_is_refused_before_anything_moves(rig):
    servo, twin = rig
    with pytest.raises(ValueError):
        servo.move_to(170.0)
    assert not twin.moving() and twin.position_deg() == pytest.approx(0.0, abs=0.7)


def test_torque_off_is_reported_and_a_move_turns_it_back_on(rig):
    servo, twin = rig
    servo.set_torque(False)
    assert not servo.status().torque_on
    assert servo.move_to(-45.0) == pytest.approx(-45.0, abs=ARRIVAL_DEG)
    assert servo.status().torque_on


def test_a_silent_servo_is_a_timeout(rig):
    servo, twin = rig
    twin.muted = True
    with pytest.raises(ServoTimeout):
        servo.status()


def test_a_blocked_horn_times_out_the_move(rig):
    servo, twin = rig
    twin.max_speed_dps = 1.0        # far too slow to arrive within the timeout
    with pytest.raises(ServoTimeout):
        servo.move_to(90.0, timeout_s=0.3)


def test_close_is_safe_twice(rig):
    servo, twin = rig
    servo.close()
    servo.close()


@pytest.mark.parametrize("margin, park", [(3, 3), (3, -3), (5, 5)])
def test_a_herkulex_parked_within_its_own_in_position_margin_has_arrived(margin, park):
    """A DRS-0101 sets "in position" within its in-position margin (RAM 44, EEPROM 50) and
    may stop anywhere inside it: the move is done there, and the angle measured is returned."""
    from rig.devices.servo import open_servo
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101
    from rig.protocols import herkulex as hx

    with SimulatedDRS0101(park_counts=park) as twin:
        twin.eeprom[hx.Eep.INPOSITION_MARGIN] = margin
        twin.ram[hx.Ram.INPOSITION_MARGIN] = margin
        with open_servo(backend="herkulex", port=twin.port, **FAST) as servo:
            measured = servo.move_to(30.0)
            assert servo.status().in_position
    assert measured == pytest.approx(hx.count_to_angle(hx.angle_to_count(30.0) + park))


def test_the_xl430_twin_refuses_reserved_addresses_and_the_backend_reads_only_defined_blocks():
    """A read across reserved addresses of the XL430 table is an Access Error, as Protocol 2.0
    defines it; the dynamixel backend's status reads only the table's own blocks."""
    import dynamixel_sdk as dxl

    from rig.devices.servo.sim_dynamixel import ERR_ACCESS, SimulatedXL430

    with SimulatedXL430() as twin, open_twin_rig("dynamixel", **FAST) as (servo, _):
        port = dxl.PortHandler(twin.port)
        assert port.openPort() and port.setBaudRate(57600)
        packet = dxl.PacketHandler(2.0)
        _, comm, error = packet.readTxRx(port, 1, 64, 72)        # torque .. present position
        assert comm == dxl.COMM_SUCCESS and error == ERR_ACCESS
        position, comm, error = packet.read4ByteTxRx(port, 1, 132)
        assert comm == dxl.COMM_SUCCESS and error == 0 and position == 2048
        port.closePort()
        status = servo.status()
        assert status.faults == () and not status.moving and status.angle_deg == pytest.approx(0.0)


def test_the_bridge_link_runs_at_the_firmware_host_rate_whatever_the_servo_runs_at():
    """The Uno's USB serial is fixed at bridge.toml's host_baud; [servo] baudrate is the servo's
    own UART, and the handshake checks it against the rate the firmware drives the servo at."""
    from rig.errors import DeviceError
    from rig.protocols.bridge_spec import SERVO_BAUD

    with open_twin_rig("herkulex-bridge", baudrate=SERVO_BAUD, **FAST) as (servo, twin):
        assert servo.link.info.servo_baud == SERVO_BAUD == 57600
        assert servo.move_to(20.0) == pytest.approx(20.0, abs=ARRIVAL_DEG)
    with pytest.raises(DeviceError, match=r"drives the servo at 57600 baud, but \[servo\] baudrate is 115200"):
        with open_twin_rig("herkulex-bridge", baudrate=115200, **FAST):
            pass
    with pytest.raises(ServoTimeout, match=r"at 57600 baud .*runs at 115200: \[servo\] bridge_baudrate"):
        with open_twin_rig("herkulex-bridge", bridge_baudrate=57600, **FAST):
            pass


def test_a_servo_twin_hears_only_the_rate_it_runs_at():
    from rig.devices.servo import open_servo
    from rig.devices.servo.sim_drs0101 import SimulatedDRS0101

    with SimulatedDRS0101(baud=57600) as twin:
        with pytest.raises(ServoTimeout):
            open_servo(backend="herkulex", port=twin.port, baudrate=115200, **FAST)
        with open_servo(backend="herkulex", port=twin.port, baudrate=57600, **FAST) as servo:
            assert servo.status().faults == ()
