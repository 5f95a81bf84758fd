"""The Pi <-> Arduino bridge protocol, host side: frames, CRC-16 and a resynchronising decoder.

Pure, no I/O. The constants come from bridge_spec.py, generated from arduino/protocol/bridge.toml
like the firmware's header, so the two sides cannot drift. Frame:
`A5 5A | len | seq | type | payload | crc16 LE`, the CRC (CCITT-FALSE) over len..payload.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import ClassVar

from rig.errors import ProtocolError
from rig.protocols.bridge_spec import CRC_INIT, MAX_PAYLOAD, SYNC, VERSION, Error, Type
from rig.protocols.resync import Resynchroniser

OVERHEAD = 7     # sync 2, len, seq, type, crc 2


def crc16(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); binascii.crc_hqx computes exactly this."""
    return binascii.crc_hqx(bytes(data), crc)


@dataclass(frozen=True)
class Frame:
    seq: int
    type: int
    payload: bytes = b""

    def encode(self) -> bytes:
        return encode(self.seq, self.type, self.payload)


def encode(seq: int, type_: int, payload: bytes = b"") -> bytes:
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"bridge payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    if not 0 <= seq <= 0xFF or not 0 <= type_ <= 0xFF:
        raise ValueError("bridge seq and type are bytes")
    body = bytes((len(payload), seq, type_)) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def decode(raw: bytes) -> Frame:
    """Exactly one frame; ProtocolError on anything else."""
    raw = bytes(raw)
    if len(raw) < OVERHEAD or raw[:2] != SYNC:
        raise ProtocolError(f"not a bridge frame: {raw[:8].hex(' ')}")
    length = raw[2]
    if length > MAX_PAYLOAD or len(raw) != OVERHEAD + length:
        raise ProtocolError(f"bridge frame length byte {length} does not match {len(raw)} bytes")
    body, (crc,) = raw[2:-2], struct.unpack("<H", raw[-2:])
    if crc16(body) != crc:
        raise ProtocolError(f"bridge frame CRC mismatch in {raw.hex(' ')}")
    return Frame(body[1], body[2], body[3:])


@dataclass
class FrameDecoder(Resynchroniser):
    """Splits a byte stream into frames (rig.protocols.resync): a bad candidate costs one byte,
    then the search goes on, and a candidate still waiting for the bytes its length promises is
    given up as soon as a whole frame with a good CRC starts inside it."""
    sync: ClassVar[bytes] = SYNC

    def item_size(self, length_byte: int) -> int | None:
        return OVERHEAD + length_byte if length_byte <= MAX_PAYLOAD else None

    def parse_item(self, raw: bytes) -> Frame:
        return decode(raw)


# ---- messages ----------------------------------------------------------------------------------

def hello(seq: int, version: int = VERSION) -> bytes:
    return encode(seq, Type.HELLO, bytes((version,)))


def ping(seq: int, payload: bytes = b"") -> bytes:
    return encode(seq, Type.PING, payload)


def servo(seq: int, packet: bytes, reply_expected: bool, timeout_ms: int) -> bytes:
    """Pass one HerkuleX packet to the servo; wait timeout_ms for its reply if one is expected."""
    if not 0 <= timeout_ms <= 0xFFFF:
        raise ValueError(f"servo timeout {timeout_ms} ms is not a u16")
    return encode(seq, Type.SERVO, struct.pack("<HB", timeout_ms, int(reply_expected)) + bytes(packet))


def parse_servo_request(payload: bytes) -> tuple[int, bool, bytes]:
    if len(payload) < 3:
        raise ProtocolError("bridge SERVO payload lacks its timeout and flag")
    timeout_ms, expected = struct.unpack("<HB", payload[:3])
    return timeout_ms, bool(expected), payload[3:]


@dataclass(frozen=True)
class HelloReply:
    version: int
    firmware: tuple[int, int]
    max_payload: int
    servo_baud: int          # the rate the firmware's servo link runs at

    @classmethod
    def parse(cls, payload: bytes) -> "HelloReply":
        if len(payload) != 8:
            raise ProtocolError(f"bridge HELLO_REPLY has {len(payload)} bytes, not 8")
        return cls(payload[0], (payload[1], payload[2]), payload[3], int.from_bytes(payload[4:8], "little"))


def error_of(frame: Frame) -> tuple[Error | int, int]:
    """(code, detail) of an ERROR frame; unknown codes are kept as ints."""
    if len(frame.payload) != 2:
        raise ProtocolError(f"bridge ERROR has {len(frame.payload)} bytes, not 2")
    code, detail = frame.payload
    return (Error(code) if code in Error._value2member_map_ else code), detail


def error_frame(seq: int, code: int, detail: int = 0) -> bytes:
    return encode(seq, Type.ERROR, bytes((code, detail)))
