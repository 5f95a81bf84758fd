"""The herkulex-bridge link: HerkuleX packets carried through the Arduino Uno bridge firmware.

Each HerkuleX packet travels in a SERVO frame (rig.protocols.bridge) with its own sequence number
and a servo reply timeout; the firmware answers with the servo's reply, an empty acknowledgement,
or an error frame. A lost or corrupted frame is sent again with the same sequence number, which
the firmware answers from its cache instead of acting twice. Opening the port resets an Uno
(DTR), so the version handshake keeps asking until the bootloader has handed over.
"""

from __future__ import annotations

import logging
import time

from rig.devices.base import ServoTimeout
from rig.errors import DeviceError, ProtocolError
from rig.protocols import bridge as br
from rig.protocols import herkulex as hx
from rig.protocols.bridge_spec import HOST_BAUD, MAX_SERVO_TIMEOUT_MS, VERSION, Error, Type

log = logging.getLogger(__name__)

HELLO_INTERVAL_S = 0.25
LINK_MARGIN_S = 0.4      # USB latency and firmware time on top of the servo's own timeout


class BridgeLink:
    """A HerkulexLink over the bridge protocol on an open pyserial port."""

    def __init__(self, port, description: str = "", handshake_timeout_s: float = 3.0, retries: int = 2,
                 servo_baud: int | None = None):
        """servo_baud: the servo UART rate the config expects; the firmware's own must match."""
        self.port = port
        self.description = description or getattr(port, "port", "") or "bridge port"
        self.retries = retries
        self._decoder = br.FrameDecoder()
        self._seq = 0
        try:
            self.info = self._handshake(handshake_timeout_s)
            if servo_baud is not None and self.info.servo_baud != servo_baud:
                raise DeviceError(f"the bridge firmware on {self.description} drives the servo at "
                                  f"{self.info.servo_baud} baud, but [servo] baudrate is {servo_baud}: set "
                                  f"[servo] baudrate = {self.info.servo_baud}, or flash a firmware "
                                  f"built with servo_baud = {servo_baud} in arduino/protocol/bridge.toml")
        except BaseException:
            port.close()
            raise
        log.info("bridge on %s: protocol v%d, firmware %d.%d, servo link %d baud",
                 self.description, self.info.version, *self.info.firmware, self.info.servo_baud)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _handshake(self, timeout_s: float) -> br.HelloReply:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seq = self._next_seq()
            self.port.write(br.hello(seq))
            frame = self._await(seq, min(HELLO_INTERVAL_S, max(0.0, deadline - time.monotonic())))
            if frame is None:
                continue
            if frame.type == Type.ERROR:
                code, detail = br.error_of(frame)
                if code == Error.VERSION_MISMATCH:
                    raise DeviceError(f"bridge on {self.description} runs protocol v{detail}, this host speaks "
                                      f"v{VERSION}: flash the firmware in arduino/herkulex_bridge")
                continue
            if frame.type == Type.HELLO_REPLY:
                return br.HelloReply.parse(frame.payload)
        baud = getattr(self.port, "baudrate", None)
        raise ServoTimeout(f"no bridge firmware answers on {self.description} at {baud} baud within "
                           f"{timeout_s:.1f} s (the firmware's USB serial runs at {HOST_BAUD}: "
                           "[servo] bridge_baudrate)")

    def _await(self, seq: int, timeout_s: float) -> br.Frame | None:
        """The next frame answering `seq`, or None at the deadline; other frames are stale."""
        deadline = time.monotonic() + timeout_s
        while True:
            chunk = self.port.read(max(1, self.port.in_waiting))
            for frame in self._decoder.feed(chunk):
                if frame.seq == seq:
                    return frame
                log.debug("dropping stale bridge frame %s", frame)
            if time.monotonic() >= deadline:
                return None

    def _request(self, frame: bytes, seq: int, timeout_s: float) -> br.Frame:
        for attempt in range(self.retries + 1):
            if attempt:
                log.debug("bridge: resending seq %d (attempt %d)", seq, attempt + 1)
            self.port.write(frame)
            deadline = time.monotonic() + timeout_s
            while (remaining := deadline - time.monotonic()) > 0:
                reply = self._await(seq, remaining)
                if reply is None:
                    break
                if reply.type == Type.ERROR and br.error_of(reply)[0] == Error.BUSY:
                    continue        # still serving this seq: its answer is on the way
                if reply.type == Type.ERROR and br.error_of(reply)[0] == Error.BAD_CRC:
                    break           # the frame was damaged on the way: send it again
                return reply
        raise ServoTimeout(f"bridge on {self.description} did not answer seq {seq} "
                           f"after {self.retries + 1} tries")

    def exchange(self, packet: bytes, expect_reply: bool, timeout_s: float) -> hx.Reply | None:
        timeout_ms = min(MAX_SERVO_TIMEOUT_MS, max(1, round(timeout_s * 1000)))
        seq = self._next_seq()
        frame = br.servo(seq, packet, expect_reply, timeout_ms)
        reply = self._request(frame, seq, timeout_ms / 1000 + LINK_MARGIN_S)
        if reply.type == Type.ERROR:
            code, detail = br.error_of(reply)
            if code == Error.SERVO_TIMEOUT:
                raise ServoTimeout(f"servo behind the bridge on {self.description} did not answer within "
                                   f"{timeout_ms} ms ({detail} bytes received)")
            name = code.name if isinstance(code, Error) else str(code)
            raise ProtocolError(f"bridge on {self.description} refused the request: {name} (detail {detail})")
        if reply.type != Type.SERVO_REPLY:
            raise ProtocolError(f"bridge answered a SERVO request with frame type 0x{reply.type:02x}")
        if not expect_reply:
            return None
        return hx.parse(reply.payload).reply()

    def close(self) -> None:
        self.port.close()
