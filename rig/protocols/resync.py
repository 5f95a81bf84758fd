"""The one resynchronising parser of the serial protocols: a byte stream split into messages.

Both wire formats here start with a two-byte sync marker followed by a length byte, and carry a
check (a checksum, a CRC) that `parse_item` verifies. A candidate whose length or check is
wrong costs one byte, then the search for the next marker goes on, so noise, a half message or a
stray sync byte never hides the message after it. A candidate still waiting for the bytes its
length promises is given up as soon as a whole, valid message starts inside it: a stray
`sync len` never holds back a message that has arrived. Pure, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from rig.errors import ProtocolError


@dataclass
class Resynchroniser:
    """Splits a byte stream into messages (see the module). A protocol says its `sync` marker,
    the whole message's size from its length byte (`item_size`, None for a length no message
    has) and how one message is parsed (`parse_item`, raising ProtocolError when it is none).
    `discarded` counts the bytes given up."""
    buffer: bytearray = field(default_factory=bytearray)
    discarded: int = 0
    sync: ClassVar[bytes] = b""

    def item_size(self, length_byte: int) -> int | None:
        raise NotImplementedError

    def parse_item(self, raw: bytes):
        raise NotImplementedError

    def feed(self, data: bytes) -> list:
        """The messages completed by `data`, in order; the bytes of an incomplete one are kept."""
        self.buffer.extend(data)
        items = []
        length_at = len(self.sync)
        while True:
            start = self.buffer.find(self.sync)
            if start < 0:
                keep = 1 if self.buffer.endswith(self.sync[:1]) else 0
                self._drop(len(self.buffer) - keep)
                return items
            self._drop(start)
            if len(self.buffer) <= length_at:
                return items
            size = self.item_size(self.buffer[length_at])
            if size is None:
                self._drop(1)
                continue
            if len(self.buffer) < size:
                later = self._whole_item_after(1)
                if later is None:
                    return items
                self._drop(later)
                continue
            try:
                items.append(self.parse_item(bytes(self.buffer[:size])))
            except ProtocolError:
                self._drop(1)
                continue
            del self.buffer[:size]

    def _whole_item_after(self, start: int) -> int | None:
        """Where the first complete, valid message at or after `start` begins, or None."""
        length_at = len(self.sync)
        at = self.buffer.find(self.sync, start)
        while at >= 0 and at + length_at < len(self.buffer):
            size = self.item_size(self.buffer[at + length_at])
            if size is not None and at + size <= len(self.buffer):
                try:
                    self.parse_item(bytes(self.buffer[at:at + size]))
                    return at
                except ProtocolError:
                    pass
            at = self.buffer.find(self.sync, at + 1)
        return None

    def _drop(self, n: int) -> None:
        if n > 0:
            del self.buffer[:n]
            self.discarded += n
