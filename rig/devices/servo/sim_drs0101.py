"""A simulated HerkuleX DRS-0101 that speaks the real packet protocol on a pty.

It keeps the servo's EEPROM and RAM register maps (RAM 0..47 loaded from EEPROM 6..53 at boot),
answers according to its ACK policy (factory default: READ and STAT only, never to broadcast),
moves at a finite speed over the commanded playtime and comes to rest as an unloaded one does (at
most a count short of the goal; a goal where it is already is no move), reports "in position"
within its in-position margin of the goal (RAM 44, factory 3 counts), moving and motor on,
refuses targets outside its position limits (pot limit), and can be told to raise any fault.
Faults in the torque policy (voltage, overheating, overload, driver) free the motor, as the real
servo does.
"""

from __future__ import annotations

import random
import time

from rig.devices.servo.pty_twin import PtyTwin
from rig.errors import ProtocolError
from rig.protocols import herkulex as hx

EEP_SIZE = 54
RAM_SIZE = 74
MAX_SPEED_DPS = 360.0           # DRS-0101 no-load ≈ 0.166 s / 60°
IN_POSITION_MARGIN = 3          # counts: the factory in-position margin (EEPROM 50, RAM 44)
# How far from a commanded angle a move may end: half a count of rounding plus the margin.
ARRIVAL_DEG = (IN_POSITION_MARGIN + 0.5) * hx.DEG_PER_COUNT
BAUD_CODES = hx.BAUD_RATES    # EEPROM 4; the rate applies from the next boot
TORQUE_POLICY_DEFAULT = 0x35    # voltage | overheating | overload | driver fault free the motor


def factory_eeprom(servo_id: int = hx.DEFAULT_ID) -> bytearray:
    eep = bytearray(EEP_SIZE)
    eep[hx.Eep.MODEL_1], eep[hx.Eep.MODEL_2] = 0x01, 0x01
    eep[hx.Eep.VERSION_1], eep[hx.Eep.VERSION_2] = 0x01, 0x05
    eep[hx.Eep.BAUD_RATE] = 0x10                   # 115200
    eep[hx.Eep.ID] = servo_id
    eep[hx.Eep.ACK_POLICY] = hx.AckPolicy.READ_ONLY
    eep[8] = 0x7F                                  # alarm LED policy
    eep[9] = TORQUE_POLICY_DEFAULT
    eep[11], eep[12], eep[13] = 0xDF, 0x5B, 0x89   # max temperature, min / max voltage
    eep[hx.Eep.INPOSITION_MARGIN] = IN_POSITION_MARGIN
    eep[hx.Eep.MIN_POSITION:hx.Eep.MIN_POSITION + 2] = hx.u16(21)
    eep[hx.Eep.MAX_POSITION:hx.Eep.MAX_POSITION + 2] = hx.u16(1002)
    return eep


class SimulatedDRS0101(PtyTwin):
    """The twin. `inject_fault("overload")` raises a fault; `port` is the serial device to open."""

    name = "simulated DRS-0101"
    FAULTS = ("overload", "overheating", "input voltage", "pot limit")

    def __init__(self, servo_id: int = hx.DEFAULT_ID, max_speed_dps: float = MAX_SPEED_DPS,
                 start_count: int = hx.COUNT_CENTRE, park_counts: int | None = None, seed: int = 0,
                 clock=time.monotonic, baud: int = 115_200):
        """park_counts: where a move stops relative to its goal; None: as an unloaded servo
        does (`_settling_error`, the one count of friction at random, seeded). baud: the rate in its EEPROM (115200
        from the factory)."""
        super().__init__()
        self.clock = clock
        self.max_speed_dps = max_speed_dps
        self.park_counts = park_counts
        self._rng = random.Random(seed)
        self._parser = hx.PacketParser()
        self.eeprom = factory_eeprom(servo_id)
        self.eeprom[hx.Eep.BAUD_RATE] = {rate: code for code, rate in BAUD_CODES.items()}[baud]
        self.received: list[hx.Packet] = []       # every valid packet, for tests to assert on
        self._boot(float(start_count))

    # ---- state -------------------------------------------------------------------------------

    def _boot(self, position: float) -> None:
        self._uart_baud = BAUD_CODES.get(self.eeprom[hx.Eep.BAUD_RATE], 115_200)
        self.ram = bytearray(RAM_SIZE)
        self.ram[0:48] = self.eeprom[hx.EEP_TO_RAM_OFFSET:hx.EEP_TO_RAM_OFFSET + 48]
        self.ram[hx.Ram.VOLTAGE] = 100                   # ≈ 7.4 V
        self.ram[hx.Ram.TEMPERATURE] = 0x50
        self.status_error = 0
        self.torque = hx.Torque.FREE
        self._move_from = self._goal = self._rest = position
        self._move_start = self._move_end = self.clock()

    def device_baud(self) -> int:
        """The UART rate it booted with (EEPROM 4); a new value there counts after a reboot."""
        return self._uart_baud

    @property
    def servo_id(self) -> int:
        return self.ram[hx.Ram.ID]

    def limits(self) -> tuple[int, int]:
        low = self.ram[hx.Ram.MIN_POSITION] | self.ram[hx.Ram.MIN_POSITION + 1] << 8
        high = self.ram[hx.Ram.MAX_POSITION] | self.ram[hx.Ram.MAX_POSITION + 1] << 8
        return low, high

    def position(self) -> float:
        """Where the horn is now (counts), moving linearly from the last start to where it stops."""
        now = self.clock()
        if now >= self._move_end:
            return self._rest
        fraction = (now - self._move_start) / (self._move_end - self._move_start)
        return self._move_from + (self._rest - self._move_from) * fraction

    def moving(self) -> bool:
        return self.clock() < self._move_end

    def in_position_margin(self) -> int:
        return self.ram[hx.Ram.INPOSITION_MARGIN]

    def measured_count(self) -> int:
        return max(0, min(1023, round(self.position())))

    def status_detail(self) -> int:
        detail = 0
        if self.moving():
            detail |= hx.DETAIL_MOVING
        elif self.torque == hx.Torque.ON and abs(self.position() - self._goal) <= self.in_position_margin():
            detail |= hx.DETAIL_IN_POSITION
        if self.torque == hx.Torque.ON:
            detail |= hx.DETAIL_MOTOR_ON
        return detail | self._detail_flags

    _detail_flags = 0

    def inject_fault(self, name: str) -> None:
        """Raise a fault by its plain name ("overload", "overheating", "input voltage", "pot limit", ...)."""
        with self.lock:
            self._raise(hx.error_bit(name))

    def _raise(self, bit: int) -> None:
        self.status_error |= bit
        if bit & self.ram[hx.Ram.TORQUE_POLICY]:
            self._halt()
            self.torque = hx.Torque.FREE

    def _halt(self) -> None:
        here = self.position()
        self._move_from = self._goal = self._rest = here
        self._move_end = self._move_start = self.clock()

    # ---- protocol ----------------------------------------------------------------------------

    muted = False   # True: packets are taken in but never answered (a cut wire, a dead servo)

    def position_deg(self) -> float:
        return hx.count_to_angle(self.position())

    def on_bytes(self, data: bytes) -> bytes:
        before = self._parser.discarded
        packets = self._parser.feed(data)
        if self._parser.discarded > before:
            self.status_error |= 0x08                    # invalid packet
            self._detail_flags |= hx.DETAIL_GARBAGE
        out = b""
        for packet in packets:
            if packet.is_reply or packet.servo_id not in (self.servo_id, hx.BROADCAST_ID):
                continue
            self.received.append(packet)
            out += self._handle(packet)
        return b"" if self.muted else out

    def _handle(self, packet: hx.Packet) -> bytes:
        handlers = {
            hx.Command.EEP_WRITE: self._eep_write, hx.Command.EEP_READ: self._eep_read,
            hx.Command.RAM_WRITE: self._ram_write, hx.Command.RAM_READ: self._ram_read,
            hx.Command.I_JOG: self._jog, hx.Command.S_JOG: self._jog,
            hx.Command.STAT: lambda p: b"", hx.Command.ROLLBACK: self._rollback,
            hx.Command.REBOOT: self._reboot,
        }
        handler = handlers.get(packet.cmd)
        if handler is None:
            self.status_error |= 0x08
            self._detail_flags |= hx.DETAIL_UNKNOWN_COMMAND
            return b""
        try:
            payload = handler(packet)
        except _RangeError:
            self.status_error |= 0x08
            self._detail_flags |= hx.DETAIL_REGISTER_RANGE
            payload = b""
        except ProtocolError:        # a jog whose data is not whole entries: an invalid packet
            self.status_error |= 0x08
            self._detail_flags |= hx.DETAIL_GARBAGE
            payload = b""
        return self._ack(packet, payload)

    def _ack(self, packet: hx.Packet, payload: bytes) -> bytes:
        policy = self.ram[hx.Ram.ACK_POLICY]
        is_query = packet.cmd in (hx.Command.EEP_READ, hx.Command.RAM_READ, hx.Command.STAT)
        if packet.servo_id == hx.BROADCAST_ID or policy == hx.AckPolicy.NONE:
            return b""
        if not is_query and policy != hx.AckPolicy.ALL:
            return b""
        if packet.cmd == hx.Command.REBOOT:
            return b""
        return hx.encode_reply(self.servo_id, packet.cmd, payload, self.status_error, self.status_detail())

    def _region(self, packet: hx.Packet, memory: bytearray) -> tuple[int, int]:
        if len(packet.data) < 2:
            raise _RangeError
        address, length = packet.data[0], packet.data[1]
        if address + length > len(memory):
            raise _RangeError
        return address, length

    def _eep_read(self, packet):
        address, length = self._region(packet, self.eeprom)
        return bytes((address, length)) + bytes(self.eeprom[address:address + length])

    def _eep_write(self, packet):
        address, length = self._region(packet, self.eeprom)
        if len(packet.data) != 2 + length:
            raise _RangeError
        self.eeprom[address:address + length] = packet.data[2:]
        return b""

    def _ram_read(self, packet):
        address, length = self._region(packet, self.ram)
        self._refresh_ram()
        return bytes((address, length)) + bytes(self.ram[address:address + length])

    def _refresh_ram(self) -> None:
        self.ram[hx.Ram.STATUS_ERROR] = self.status_error
        self.ram[hx.Ram.STATUS_DETAIL] = self.status_detail()
        self.ram[hx.Ram.TORQUE_CONTROL] = self.torque
        count = self.measured_count()
        self.ram[hx.Ram.CALIBRATED_POSITION:hx.Ram.CALIBRATED_POSITION + 2] = hx.u16(count)
        self.ram[hx.Ram.ABSOLUTE_POSITION:hx.Ram.ABSOLUTE_POSITION + 2] = hx.u16(count)
        self.ram[hx.Ram.GOAL_POSITION:hx.Ram.GOAL_POSITION + 2] = hx.u16(round(self._goal))

    def _ram_write(self, packet):
        address, length = self._region(packet, self.ram)
        value = packet.data[2:]
        if len(value) != length:
            raise _RangeError
        for offset, byte in enumerate(value):
            self._write_ram_byte(address + offset, byte)
        return b""

    def _write_ram_byte(self, address: int, byte: int) -> None:
        if address == hx.Ram.STATUS_ERROR:
            self.status_error = byte
        elif address == hx.Ram.STATUS_DETAIL:
            self._detail_flags = byte & (hx.DETAIL_CHECKSUM_ERROR | hx.DETAIL_UNKNOWN_COMMAND
                                         | hx.DETAIL_REGISTER_RANGE | hx.DETAIL_GARBAGE)
        elif address == hx.Ram.TORQUE_CONTROL:
            self._set_torque(byte)
        else:
            self.ram[address] = byte

    def _set_torque(self, byte: int) -> None:
        if byte == hx.Torque.ON and self.status_error & self.ram[hx.Ram.TORQUE_POLICY]:
            return                                       # the fault must be cleared first
        if byte != hx.Torque.ON:
            self._halt()
        self.torque = hx.Torque(byte) if byte in hx.Torque._value2member_map_ else hx.Torque.FREE

    def _jog(self, packet):
        for jog in hx.decode_jogs(packet):
            if jog.servo_id == self.servo_id and not jog.set_flags & (hx.SET_JOG_INVALID | hx.SET_CONTINUOUS):
                self._start_move(jog)
        return b""

    def _start_move(self, jog: hx.Jog) -> None:
        low, high = self.limits()
        if not low <= jog.position <= high:
            self._raise(0x02)                            # pot limit: the command is refused
            return
        if self.torque != hx.Torque.ON:
            return
        if jog.set_flags & hx.SET_STOP:
            self._halt()
            return
        start = self.position()
        park = self.park_counts if self.park_counts is not None else self._settling_error(start, jog.position)
        stop = float(min(max(jog.position + park, low), high))
        distance_deg = abs(stop - start) * hx.DEG_PER_COUNT
        duration = max(jog.playtime * hx.PLAYTIME_S, distance_deg / self.max_speed_dps)
        self._move_from, self._goal, self._rest = start, float(jog.position), stop
        self._move_start = self.clock()
        self._move_end = self._move_start + duration

    def _settling_error(self, start: float, goal: int) -> float:
        """Where an unloaded DRS-0101 comes to rest, relative to its goal (counts): the position
        loop drives the error into the dead zone (RAM 10, factory 0), and the horn's friction can
        leave one count more, short of the goal on the side it came from. A goal within a count
        of where it rests is already reached: it does not move."""
        if abs(goal - start) <= 1:
            return start - goal
        short = self.ram[hx.Ram.DEAD_ZONE] + self._rng.randint(0, 1)
        return -short if goal > start else short

    def _rollback(self, packet):
        keep_id = bool(packet.data[0]) if packet.data else False
        keep_baud = bool(packet.data[1]) if len(packet.data) > 1 else False
        old = self.eeprom
        self.eeprom = factory_eeprom(old[hx.Eep.ID] if keep_id else hx.DEFAULT_ID)
        if keep_baud:
            self.eeprom[hx.Eep.BAUD_RATE] = old[hx.Eep.BAUD_RATE]
        return b""

    def _reboot(self, packet):
        self._boot(self.position())
        return b""


class _RangeError(Exception):
    """A register access outside the map: the servo flags it and ignores the packet."""
