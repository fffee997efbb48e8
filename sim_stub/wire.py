"""Fast MAVLink 2 framing of pymavlink message objects (unsigned), and PX4-like datagram batching.

pymavlink's own `msg.pack(mav)` costs ~30 us per message; this framer reuses each message class's struct and
CRC extra and costs a fraction of that, which is what lets one process serve 64+ vehicles. Output is
byte-identical to pymavlink's for unsigned MAVLink 2 (checked in the tests).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_CRC = struct.Struct("<H")
_Plan = tuple[bytes, int, Callable[[mavlink.MAVLink_message], bytes]]
_plans: dict[type, _Plan] = {}


def _payload_function(cls: type) -> Callable[[mavlink.MAVLink_message], bytes]:
    unpacker = cls.unpacker
    fields = tuple(zip(cls.ordered_fieldnames, cls.array_lengths))
    if not any(length for _, length in fields):  # scalars only: one C-level attrgetter
        getter = operator.attrgetter(*cls.ordered_fieldnames)
        if len(fields) == 1:
            return lambda msg: unpacker.pack(getter(msg))
        return lambda msg: unpacker.pack(*getter(msg))

    def pack(msg: mavlink.MAVLink_message) -> bytes:
        values: list[object] = []
        for name, length in fields:
            value = getattr(msg, name)
            if isinstance(value, str):
                values.append(value.encode())
            elif length and not isinstance(value, bytes):
                values.extend(value)
            else:
                values.append(value)
        return unpacker.pack(*values)

    return pack


def _plan(cls: type) -> _Plan:
    """(CRC extra, message id, payload function) of a message class."""
    plan = _plans.get(cls)
    if plan is None:
        # cls.id is the class attribute: STATUSTEXT instances have an `id` field of their own
        plan = (bytes([cls.crc_extra]), cls.id, _payload_function(cls))
        _plans[cls] = plan
    return plan


def payload(msg: mavlink.MAVLink_message) -> bytes:
    """The message's wire payload (untruncated), fields in MAVLink's size-sorted order."""
    return _plan(type(msg))[2](msg)


class Framer:
    """MAVLink 2 frames from one (system id, component id), with its own sequence counter."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.seq = 0

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        """Frame one message (trailing zero bytes of the payload stripped, as MAVLink 2 does)."""
        crc_extra, msg_id, pack = _plan(type(msg))
        body = pack(msg).rstrip(b"\x00") or b"\x00"
        header = _HEADER.pack(0xFD, len(body), 0, 0, self.seq, self.system_id, self.component_id,
                              msg_id & 0xFFFF, msg_id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        crc = mavlink.x25crc(header[1:] + body + crc_extra).crc
        return header + body + _CRC.pack(crc)


MAX_DATAGRAM_BYTES = 1400  # PX4 fills UDP datagrams up to about the MTU before sending


class Outbox:
    """Frames waiting to go out in as few datagrams as possible (PX4 batches per send cycle)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.datagrams: list[bytes] = []

    def add(self, frame: bytes) -> None:
        if len(self._buf) + len(frame) > MAX_DATAGRAM_BYTES:
            self.datagrams.append(bytes(self._buf))
            self._buf.clear()
        self._buf += frame

    def take(self) -> list[bytes]:
        """All pending datagrams; empties the outbox."""
        if self._buf:
            self.datagrams.append(bytes(self._buf))
            self._buf.clear()
        out, self.datagrams = self.datagrams, []
        return out
