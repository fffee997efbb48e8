"""Fast MAVLink 2 framing of pymavlink message objects (unsigned), and PX4-like datagram batching.

pymavlink's own `msg.pack(mav)` costs ~30 us per message; this framer reuses each message class's struct and
CRC extra and costs a fraction of that, which is what lets one process serve 64+ vehicles. Output is
byte-identical to pymavlink's for unsigned MAVLink 2 (checked in the tests).
"""

from __future__ import annotations

import operator
import struct
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

_crc16: Callable[[bytes], int] = (
    (lambda data: mavlink.mcrf4xx(data, 0xFFFF)) if getattr(mavlink, "mcrf4xx", None)  # fastcrc's C CRC
    else (lambda data: mavlink.x25crc(data).crc))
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


class Framer:
    """MAVLink 2 frames from one (system id, component id), with its own sequence counter."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.seq = 0

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        """Frame one message (trailing zero bytes of the payload stripped, as MAVLink 2 does)."""
        crc_extra, msg_id, pack = _plan(type(msg))
        return self._frame(msg_id, crc_extra, pack(msg))

    def fields_framer(self, cls: type) -> Callable[[tuple], bytes]:
        """A function framing messages of class cls from field values already in wire order, arrays
        flattened (the hot telemetry path: no message object at all)."""
        crc_extra, msg_id, _ = _plan(cls)
        pack, frame = cls.unpacker.pack, self._frame
        return lambda wire_values: frame(msg_id, crc_extra, pack(*wire_values))

    def _frame(self, msg_id: int, crc_extra: bytes, payload: bytes) -> bytes:
        body = payload.rstrip(b"\x00") or b"\x00"
        header = _HEADER.pack(0xFD, len(body), 0, 0, self.seq, self.system_id, self.component_id,
                              msg_id & 0xFFFF, msg_id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        frame = header + body
        return frame + _CRC.pack(_crc16(frame[1:] + crc_extra))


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
        if not self._buf and not self.datagrams:
            return []
        if self._buf:
            self.datagrams.append(bytes(self._buf))
            self._buf.clear()
        out, self.datagrams = self.datagrams, []
        return out


_FAST_IN = {mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, mavlink.MAVLINK_MSG_ID_HEARTBEAT}


def signing_timestamp() -> int:
    """Now in MAVLink signing units: 10 us since 2015-01-01 UTC."""
    return int((time.time() - 1420070400) * 100_000)


def _signing_mav(key: bytes) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key = key
    mav.signing.timestamp = signing_timestamp()
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False  # counts refused frames in reject_count
    return mav


class Signer:
    """Signs the frames of outgoing datagrams with pymavlink's MAVLink 2 signing (as PX4 with signing enabled).

    Costs one pymavlink decode and pack per frame: fine for tests, not for 64 vehicles at PX4 rates."""

    def __init__(self, key: bytes) -> None:
        self._decoder, self._mav = mavlink.MAVLink(None), _signing_mav(key)
        self._mav.signing.sign_outgoing = True

    def sign(self, datagram: bytes) -> bytes:
        out, i, mav = bytearray(), 0, self._mav
        while i < len(datagram):  # our own unsigned MAVLink 2 frames, back to back
            size = 12 + datagram[i + 1]
            msg = self._decoder.decode(bytearray(datagram[i:i + size]))
            mav.srcSystem, mav.srcComponent, mav.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
            out += msg.pack(mav)
            i += size
        return bytes(out)


class Parser:
    """Incoming bytes -> pymavlink messages. Unsigned MAVLink 2 frames of the hot ids (setpoints, heartbeats) in
    datagrams are decoded here directly (CRC checked); everything else goes through pymavlink's parser, which also
    takes a stream (TCP, serial) and, with a signing key, verifies signatures and drops unsigned frames."""

    def __init__(self, signing_key: bytes | None = None, stream: bool = False) -> None:
        self._slow = _signing_mav(signing_key) if signing_key is not None else mavlink.MAVLink(None)
        self._slow.robust_parsing = True
        self._fast = signing_key is None and not stream

    @property
    def rejected(self) -> int:
        """Frames refused for a missing or bad signature."""
        return self._slow.signing.reject_count

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        if not self._fast:
            return [m for m in self._slow.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        out: list[mavlink.MAVLink_message] = []
        i, end = 0, len(data)
        while i < end:
            if data[i] != 0xFD or i + 12 > end or data[i + 2]:  # MAVLink 1, signed, or garbage
                out.extend(m for m in self._slow.parse_buffer(data[i:]) or [] if m.get_type() != "BAD_DATA")
                return out
            length = data[i + 1]
            size = 12 + length
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            frame = data[i:i + size]
            i += size
            cls = mavlink.mavlink_map.get(msg_id)
            if cls is None or len(frame) < size:
                continue
            if msg_id not in _FAST_IN:
                out.extend(m for m in self._slow.parse_buffer(frame) or [] if m.get_type() != "BAD_DATA")
                continue
            if _crc16(frame[1:10 + length] + bytes([cls.crc_extra])) != _CRC.unpack_from(frame, 10 + length)[0]:
                continue
            body = frame[10:10 + length] + bytes(cls.unpacker.size - length)
            msg = cls(**dict(zip(cls.ordered_fieldnames, cls.unpacker.unpack(body[:cls.unpacker.size]))))
            msg._header = mavlink.MAVLink_header(msg_id, 0, 0, length, frame[4], frame[5], frame[6])
            out.append(msg)
        return out
