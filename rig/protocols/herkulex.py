"""HerkuleX DRS-0101 wire protocol: packets, checksums, commands, replies and faults. Pure, no I/O.

A packet is `FF FF | size | id | cmd | cs1 | cs2 | data...`, where size counts the whole packet.
cs1 = (size ^ id ^ cmd ^ every data byte) & 0xFE and cs2 = ~cs1 & 0xFE. A reply carries
cmd + 0x40 and ends with two bytes, status error and status detail. The facts come from the
HerkuleX manual as collected in the project's hardware notes; the tests pin the manual's
known-good packets. The checksum masks bit 0 away, so a lone bit-0 flip in id, cmd or data
passes it: the link below must be clean (the bridge adds its own CRC-16).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar

from rig.errors import ProtocolError
from rig.protocols.resync import Resynchroniser

HEADER = b"\xff\xff"
MIN_SIZE = 7
MAX_SIZE = 223          # the manual's largest packet
REPLY_OFFSET = 0x40
BROADCAST_ID = 0xFE
DEFAULT_ID = 0xFD
MAX_ID = 0xFE

COUNT_MIN, COUNT_MAX, COUNT_CENTRE = 0, 1023, 512
DEG_PER_COUNT = 0.325   # DRS-0101: 1024 counts over ~333°, ~320° usable between the limits
PLAYTIME_S = 0.0112     # one playtime unit (the manual's 11.2 ms tick)
MAX_PLAYTIME = 255


class Command(enum.IntEnum):
    EEP_WRITE = 0x01
    EEP_READ = 0x02
    RAM_WRITE = 0x03
    RAM_READ = 0x04
    I_JOG = 0x05
    S_JOG = 0x06
    STAT = 0x07
    ROLLBACK = 0x08
    REBOOT = 0x09


class Ram(enum.IntEnum):
    """RAM register addresses used here (RAM 0..47 mirror EEPROM 6..53)."""
    ID = 0
    ACK_POLICY = 1
    ALARM_LED_POLICY = 2
    TORQUE_POLICY = 3
    MAX_TEMPERATURE = 5
    MIN_VOLTAGE = 6
    MAX_VOLTAGE = 7
    DEAD_ZONE = 10
    MIN_POSITION = 20
    MAX_POSITION = 22
    INPOSITION_MARGIN = 44      # counts: "in position" is set within this of the goal
    STATUS_ERROR = 48
    STATUS_DETAIL = 49
    TORQUE_CONTROL = 52
    LED_CONTROL = 53
    VOLTAGE = 54
    TEMPERATURE = 55
    CONTROL_MODE = 56
    TICK = 57
    CALIBRATED_POSITION = 58
    ABSOLUTE_POSITION = 60
    PWM = 64
    GOAL_POSITION = 68


class Eep(enum.IntEnum):
    """EEPROM register addresses used here."""
    MODEL_1 = 0
    MODEL_2 = 1
    VERSION_1 = 2
    VERSION_2 = 3
    BAUD_RATE = 4
    ID = 6
    ACK_POLICY = 7
    MIN_POSITION = 26
    MAX_POSITION = 28
    INPOSITION_MARGIN = 50


EEP_TO_RAM_OFFSET = 6   # RAM n holds EEPROM n + 6 after boot

# EEPROM 4 (baud rate): code -> rate, from the DRS-0101 manual; a new rate applies from the next boot.
# A public HerkuleX register table gives the register's range as 0x01-0x22, so the slower codes
# a divisor table would suggest (0x67 for 19200, 0xCF for 9600) are not offered.
BAUD_CODE_RANGE = (0x01, 0x22)
BAUD_RATES = {0x02: 666_666, 0x03: 500_000, 0x04: 400_000, 0x07: 250_000, 0x09: 200_000,
              0x10: 115_200, 0x22: 57_600}


def baud_code(rate: int) -> int:
    """The EEPROM code of a baud rate the DRS-0101 supports; ValueError naming them otherwise."""
    for code, value in BAUD_RATES.items():
        if value == rate:
            return code
    raise ValueError(f"the DRS-0101 has no {rate} baud; it supports {', '.join(map(str, sorted(BAUD_RATES.values())))}")


class Torque(enum.IntEnum):
    FREE = 0x00
    BRAKE = 0x40
    ON = 0x60


class AckPolicy(enum.IntEnum):
    NONE = 0        # no reply at all
    READ_ONLY = 1   # replies to READ and STAT only (factory default)
    ALL = 2


# status_error bits -> plain-word fault names
ERROR_BITS: dict[int, str] = {
    0x01: "input voltage",
    0x02: "pot limit",
    0x04: "overheating",
    0x08: "invalid packet",
    0x10: "overload",
    0x20: "driver fault",
    0x40: "EEPROM distorted",
}

# status_detail bits
DETAIL_MOVING = 0x01
DETAIL_IN_POSITION = 0x02
DETAIL_CHECKSUM_ERROR = 0x04
DETAIL_UNKNOWN_COMMAND = 0x08
DETAIL_REGISTER_RANGE = 0x10
DETAIL_GARBAGE = 0x20
DETAIL_MOTOR_ON = 0x40
DETAIL_BITS: dict[int, str] = {
    DETAIL_MOVING: "moving",
    DETAIL_IN_POSITION: "in position",
    DETAIL_CHECKSUM_ERROR: "checksum error",
    DETAIL_UNKNOWN_COMMAND: "unknown command",
    DETAIL_REGISTER_RANGE: "register range error",
    DETAIL_GARBAGE: "garbage detected",
    DETAIL_MOTOR_ON: "motor on",
}
FAULT_NAMES = tuple(ERROR_BITS.values())

# SET byte of a jog (bit 1 = continuous rotation mode, bits 2-4 = LED green/blue/red)
SET_STOP = 0x01
SET_CONTINUOUS = 0x02
SET_LED_GREEN = 0x04
SET_LED_BLUE = 0x08
SET_LED_RED = 0x10
SET_JOG_INVALID = 0x20


def checksums(size: int, servo_id: int, cmd: int, data: bytes) -> tuple[int, int]:
    """The two checksum bytes of a packet with these fields."""
    cs = size ^ servo_id ^ cmd
    for byte in data:
        cs ^= byte
    cs1 = cs & 0xFE
    return cs1, (~cs1) & 0xFE


@dataclass(frozen=True)
class Packet:
    """One packet as on the wire; a reply keeps its status bytes at the end of `data`."""
    servo_id: int
    cmd: int
    data: bytes = b""

    def encode(self) -> bytes:
        return build(self.servo_id, self.cmd, self.data)

    @property
    def is_reply(self) -> bool:
        return self.cmd >= REPLY_OFFSET

    def reply(self) -> "Reply":
        """This packet read as a reply (raises ProtocolError where it is not one)."""
        return Reply.from_packet(self)


def build(servo_id: int, cmd: int, data: bytes = b"") -> bytes:
    """Encode one packet. Raises ValueError on out-of-range fields."""
    data = bytes(data)
    size = MIN_SIZE + len(data)
    if not 0 <= servo_id <= MAX_ID:
        raise ValueError(f"servo id {servo_id} outside 0..{MAX_ID}")
    if not 0 <= cmd <= 0xFF:
        raise ValueError(f"command {cmd} is not a byte")
    if size > MAX_SIZE:
        raise ValueError(f"packet of {size} bytes exceeds {MAX_SIZE}")
    cs1, cs2 = checksums(size, servo_id, cmd, data)
    return HEADER + bytes((size, servo_id, cmd, cs1, cs2)) + data


def parse(raw: bytes) -> Packet:
    """Decode exactly one packet; ProtocolError on anything malformed."""
    raw = bytes(raw)
    if len(raw) < MIN_SIZE:
        raise ProtocolError(f"HerkuleX packet too short: {len(raw)} bytes")
    if raw[:2] != HEADER:
        raise ProtocolError(f"HerkuleX packet header is {raw[:2].hex(' ')}, not ff ff")
    size, servo_id, cmd, cs1, cs2 = raw[2:7]
    if size != len(raw) or not MIN_SIZE <= size <= MAX_SIZE:
        raise ProtocolError(f"HerkuleX size byte {size} does not match {len(raw)} bytes")
    if servo_id > MAX_ID:
        raise ProtocolError(f"HerkuleX id 0x{servo_id:02x} is reserved")
    data = raw[7:]
    if (cs1, cs2) != checksums(size, servo_id, cmd, data):
        raise ProtocolError(f"HerkuleX checksum mismatch in {raw.hex(' ')}")
    return Packet(servo_id, cmd, data)


@dataclass(frozen=True)
class Reply:
    """A servo's answer: the command it answers, its payload, and its decoded status."""
    servo_id: int
    command: int               # the request command (reply cmd - 0x40)
    payload: bytes             # data without the two status bytes
    status_error: int
    status_detail: int

    @classmethod
    def from_packet(cls, packet: Packet) -> "Reply":
        if packet.cmd < REPLY_OFFSET or packet.cmd - REPLY_OFFSET not in Command._value2member_map_:
            raise ProtocolError(f"HerkuleX cmd 0x{packet.cmd:02x} is not a reply")
        if len(packet.data) < 2:
            raise ProtocolError("HerkuleX reply lacks its status bytes")
        return cls(packet.servo_id, packet.cmd - REPLY_OFFSET, packet.data[:-2],
                   packet.data[-2], packet.data[-1])

    @property
    def faults(self) -> tuple[str, ...]:
        return error_names(self.status_error)

    @property
    def details(self) -> tuple[str, ...]:
        return tuple(name for bit, name in DETAIL_BITS.items() if self.status_detail & bit)

    @property
    def moving(self) -> bool:
        return bool(self.status_detail & DETAIL_MOVING)

    @property
    def in_position(self) -> bool:
        return bool(self.status_detail & DETAIL_IN_POSITION)

    @property
    def motor_on(self) -> bool:
        return bool(self.status_detail & DETAIL_MOTOR_ON)

    def register(self) -> tuple[int, bytes]:
        """(address, bytes) of a READ reply; ProtocolError where the payload is inconsistent."""
        if len(self.payload) < 2 or len(self.payload) != 2 + self.payload[1]:
            raise ProtocolError(f"HerkuleX read reply payload {self.payload.hex(' ')} is inconsistent")
        return self.payload[0], self.payload[2:]


def encode_reply(servo_id: int, command: int, payload: bytes, status_error: int, status_detail: int) -> bytes:
    return build(servo_id, command + REPLY_OFFSET, bytes(payload) + bytes((status_error, status_detail)))


def error_names(status_error: int) -> tuple[str, ...]:
    return tuple(name for bit, name in ERROR_BITS.items() if status_error & bit)


def error_bit(name: str) -> int:
    for bit, known in ERROR_BITS.items():
        if known == name:
            return bit
    raise ValueError(f"unknown HerkuleX fault {name!r}; known: {', '.join(FAULT_NAMES)}")


# ---- requests ----------------------------------------------------------------------------------

def _check_register(address: int, length: int) -> None:
    if not 0 <= address <= 0xFF or not 0 <= length <= 0xFF:
        raise ValueError(f"register {address} length {length} out of range")


def eep_write(servo_id: int, address: int, value: bytes) -> bytes:
    _check_register(address, len(value))
    return build(servo_id, Command.EEP_WRITE, bytes((address, len(value))) + bytes(value))


def eep_read(servo_id: int, address: int, length: int) -> bytes:
    _check_register(address, length)
    return build(servo_id, Command.EEP_READ, bytes((address, length)))


def ram_write(servo_id: int, address: int, value: bytes) -> bytes:
    _check_register(address, len(value))
    return build(servo_id, Command.RAM_WRITE, bytes((address, len(value))) + bytes(value))


def ram_read(servo_id: int, address: int, length: int) -> bytes:
    _check_register(address, length)
    return build(servo_id, Command.RAM_READ, bytes((address, length)))


@dataclass(frozen=True)
class Jog:
    """One servo's part of an I_JOG or S_JOG: target count, SET flags and (I_JOG) its playtime."""
    servo_id: int
    position: int
    set_flags: int = SET_LED_GREEN
    playtime: int = 0

    def __post_init__(self):
        if not 0 <= self.position <= 0x7FFF:
            raise ValueError(f"jog position {self.position} out of range")
        if not 0 <= self.playtime <= MAX_PLAYTIME or not 0 <= self.set_flags <= 0xFF:
            raise ValueError("jog playtime and SET must be bytes")
        if not 0 <= self.servo_id <= MAX_ID:
            raise ValueError(f"servo id {self.servo_id} outside 0..{MAX_ID}")


def i_jog(jogs: list[Jog], servo_id: int = BROADCAST_ID) -> bytes:
    """Each servo its own playtime: pos LSB, pos MSB, SET, id, playtime per servo."""
    data = b"".join(bytes((j.position & 0xFF, j.position >> 8, j.set_flags, j.servo_id, j.playtime))
                    for j in jogs)
    return build(servo_id, Command.I_JOG, data)


def s_jog(playtime: int, jogs: list[Jog], servo_id: int = BROADCAST_ID) -> bytes:
    """One playtime for all: playtime, then pos LSB, pos MSB, SET, id per servo."""
    if not 0 <= playtime <= MAX_PLAYTIME:
        raise ValueError(f"playtime {playtime} outside 0..{MAX_PLAYTIME}")
    data = bytes((playtime,)) + b"".join(
        bytes((j.position & 0xFF, j.position >> 8, j.set_flags, j.servo_id)) for j in jogs)
    return build(servo_id, Command.S_JOG, data)


def decode_jogs(packet: Packet) -> list[Jog]:
    """The per-servo targets of an I_JOG or S_JOG packet.

    Raises ProtocolError (and nothing else) when the packet is not a jog or its data is not a
    whole number of entries. An entry naming id 0xFF, which no servo can have, is left out, as
    every servo passes over the entries that do not name it.
    """
    d = packet.data
    if packet.cmd == Command.I_JOG:
        if len(d) % 5:
            raise ProtocolError("I_JOG data is not a multiple of 5 bytes")
        entries = [(d[i + 3], d[i] | d[i + 1] << 8, d[i + 2], d[i + 4]) for i in range(0, len(d), 5)]
    elif packet.cmd == Command.S_JOG:
        if not d or (len(d) - 1) % 4:
            raise ProtocolError("S_JOG data is not playtime + 4 bytes per servo")
        entries = [(d[i + 3], d[i] | d[i + 1] << 8, d[i + 2], d[0]) for i in range(1, len(d), 4)]
    else:
        raise ProtocolError(f"cmd 0x{packet.cmd:02x} is not a jog")
    return [Jog(servo_id, position & 0x7FFF, flags, playtime)
            for servo_id, position, flags, playtime in entries if servo_id <= MAX_ID]


def stat(servo_id: int) -> bytes:
    return build(servo_id, Command.STAT)


def rollback(servo_id: int, keep_id: bool = True, keep_baud: bool = True) -> bytes:
    """Factory reset; the two flags spare the id and the baud rate."""
    return build(servo_id, Command.ROLLBACK, bytes((int(keep_id), int(keep_baud))))


def reboot(servo_id: int) -> bytes:
    return build(servo_id, Command.REBOOT)


def torque(servo_id: int, mode: Torque) -> bytes:
    return ram_write(servo_id, Ram.TORQUE_CONTROL, bytes((int(mode),)))


def clear_errors(servo_id: int) -> bytes:
    """Write 0 to status error and status detail (RAM 48, 49)."""
    return ram_write(servo_id, Ram.STATUS_ERROR, b"\x00\x00")


# ---- values ------------------------------------------------------------------------------------

def angle_to_count(angle_deg: float) -> int:
    """Degrees from centre to a position count, rounded and clamped to 0..1023."""
    count = round(COUNT_CENTRE + angle_deg / DEG_PER_COUNT)
    return max(COUNT_MIN, min(COUNT_MAX, count))


def count_to_angle(count: int) -> float:
    return (count - COUNT_CENTRE) * DEG_PER_COUNT


def position_from_bytes(value: bytes) -> int:
    """A 2-byte little-endian calibrated position, masked to its 10 significant bits."""
    if len(value) != 2:
        raise ProtocolError(f"position needs 2 bytes, got {len(value)}")
    return (value[0] | value[1] << 8) & 0x3FF


def u16(value: int) -> bytes:
    return bytes((value & 0xFF, (value >> 8) & 0xFF))


def playtime_for(distance_deg: float, speed_dps: float) -> int:
    """Playtime units for a move of this size at this speed (at least 1, at most 255)."""
    units = round(abs(distance_deg) / max(speed_dps, 1e-6) / PLAYTIME_S)
    return max(1, min(MAX_PLAYTIME, units))


# ---- streaming ---------------------------------------------------------------------------------

@dataclass
class PacketParser(Resynchroniser):
    """Splits a byte stream into packets, resynchronising on garbage (rig.protocols.resync): a
    candidate header whose size or checksum is wrong costs one byte and the search goes on, and a
    candidate still waiting for the bytes its size promises is given up as soon as a whole, valid
    packet starts inside it (a stray `FF FF size` never holds back a packet that has arrived)."""
    sync: ClassVar[bytes] = HEADER

    def item_size(self, length_byte: int) -> int | None:
        return length_byte if MIN_SIZE <= length_byte <= MAX_SIZE else None

    def parse_item(self, raw: bytes) -> Packet:
        return parse(raw)
