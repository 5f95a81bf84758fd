"""Replies damaged in ways the HerkuleX checksum cannot see are caught by the backend's checks."""

from __future__ import annotations

import pytest

from rig.devices.servo.herkulex import DirectLink, HerkulexServo
from rig.devices.servo.ports import open_port
from rig.devices.servo.sim_drs0101 import SimulatedDRS0101
from rig.protocols import herkulex as hx


class FlippingLink(DirectLink):
    """Flips bit 0 of one byte (index from the end) in the replies numbered in `damage`."""

    def __init__(self, port, damage: set[int], index_from_end: int):
        super().__init__(port, "flipping link")
        self.damage, self.index, self.count = damage, index_from_end, 0

    def exchange(self, packet, expect_reply, timeout_s):
        reply = super().exchange(packet, expect_reply, timeout_s)
        if reply is None:
            return None
        self.count += 1
        if self.count not in self.damage:
            return reply
        raw = bytearray(hx.encode_reply(reply.servo_id, reply.command, reply.payload,
                                        reply.status_error, reply.status_detail))
        raw[-self.index] ^= 0x01
        return hx.parse(bytes(raw)).reply()     # still passes the checksum


@pytest.fixture
def twin():
    with SimulatedDRS0101() as twin:
        yield twin


def _servo(twin, damage, index_from_end, confirm):
    link = FlippingLink(open_port(twin.port, 115200), damage, index_from_end)
    return HerkulexServo(link, confirm_reads=confirm, settle_s=0, speed_dps=600)


def test_a_flipped_status_bit_is_invisible_without_confirmation(twin):
    twin.inject_fault("input voltage")
    with _servo(twin, damage={7}, index_from_end=2, confirm=False) as servo:   # 6 probe replies first
        assert servo.status().faults == ()          # the damaged reply hides the fault


def test_confirmed_reads_see_through_a_flipped_status_bit(twin):
    twin.inject_fault("input voltage")
    with _servo(twin, damage={7}, index_from_end=2, confirm=True) as servo:
        assert servo.status().faults == ("input voltage",)


def test_confirmed_reads_see_through_a_flipped_position_msb(twin):
    with _servo(twin, damage={7}, index_from_end=3, confirm=True) as servo:   # position MSB
        assert servo.status().angle_deg == pytest.approx(0.0, abs=0.7)


def test_a_damaged_read_length_is_retried(twin):
    with _servo(twin, damage={2}, index_from_end=7, confirm=False) as servo:  # EEP read's length byte
        assert servo.limits_deg == pytest.approx((-159.575, 159.25))


def test_a_damaged_limit_is_caught_by_reading_it_twice(twin):
    with _servo(twin, damage={2}, index_from_end=5, confirm=False) as servo:  # min limit's MSB
        assert servo.limits_deg == pytest.approx((-159.575, 159.25))


PARKED_DEG = 4 * hx.DEG_PER_COUNT    # the servo parks within its in-position margin (3 counts), plus jitter


def test_a_fault_seen_once_is_confirmed_before_a_move_is_aborted(twin):
    """A bit-0 flip in the status error byte reads as "input voltage"; the servo has no fault."""
    with _servo(twin, damage={6}, index_from_end=2, confirm=False) as servo:   # the move's first status
        assert servo.move_to(20.0) == pytest.approx(20.0, abs=PARKED_DEG)


def test_a_real_fault_is_still_confirmed_and_stops_the_move(twin):
    from rig.devices.base import ServoFault
    twin.inject_fault("overheating")
    with _servo(twin, damage=set(), index_from_end=2, confirm=False) as servo:
        with pytest.raises(ServoFault, match="overheating"):
            servo.move_to(20.0)


def test_an_unplugged_port_is_named_not_an_errno():
    from rig.devices.servo import open_servo
    from rig.errors import DeviceError
    servo = open_servo("sim")
    try:
        servo.twin.stop()                       # the USB cable comes out: the tty reads EIO
        with pytest.raises(DeviceError, match=r"servo port simulated servo on /dev/\S+ disappeared"):
            servo.move_to(10.0)
    finally:
        servo.close()


def test_the_twin_answers_a_jog_naming_id_0xff_as_the_servo_does(twin):
    """The servo passes over entries for other ids: the twin's thread lives on and answers."""
    with _servo(twin, damage=set(), index_from_end=2, confirm=False) as servo:
        link = servo.link
        bad = hx.build(hx.BROADCAST_ID, hx.Command.I_JOG, bytes((0x00, 0x02, 0x04, 0xFF, 10)))
        link.exchange(bad, False, 0.1)
        short = hx.build(twin.servo_id, hx.Command.S_JOG, bytes((10, 0x00, 0x02)))   # not whole entries
        link.exchange(short, False, 0.1)
        assert servo.status().angle_deg == pytest.approx(0.0, abs=0.7)   # still answers, did not move
        assert servo.move_to(15.0) == pytest.approx(15.0, abs=PARKED_DEG)
