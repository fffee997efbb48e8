"""MAVLink framing for the relay: split bytes into CRC-checked frames; sign and verify MAVLink 2 frames.

The split is done here (header fields and the C CRC only, no message objects) because every telemetry frame of
every vehicle passes through it; signing and verification use pymavlink's implementation of the MAVLink 2
signing spec (HMAC-like SHA-256 over key + frame, 48-bit timestamps, per-stream replay protection).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

_crc16: Callable[[bytes], int] = (
    (lambda data: mavlink.mcrf4xx(data, 0xFFFF)) if getattr(mavlink, "mcrf4xx", None)  # fastcrc's C CRC
    else (lambda data: mavlink.x25crc(data).crc))
_V2, _V1 = 0xFD, 0xFE
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = 13
_MAX_BUFFER = 4096  # a stream that never frames is garbage: keep at most this much of it
_EPOCH_2015_S = 1420070400  # MAVLink signing timestamps count 10 us units since 2015-01-01 UTC


class Frame(NamedTuple):
    """One CRC-checked MAVLink frame, as received."""

    data: bytes
    system_id: int
    component_id: int
    msg_id: int
    signed: bool


class FrameReader:
    """Splits received bytes into frames; garbage and frames with a bad CRC or an unknown id are skipped."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0

    def datagram(self, data: bytes) -> list[Frame]:
        """The frames of one UDP datagram (a frame never spans datagrams)."""
        self._buf = bytearray(data)
        frames = self._split(whole=True)
        self.skipped_bytes += len(self._buf)
        self._buf.clear()
        return frames

    def stream(self, data: bytes) -> list[Frame]:
        """The frames completed by these bytes of a stream (TCP, serial); an incomplete tail is kept."""
        self._buf += data
        frames = self._split(whole=False)
        if len(self._buf) > _MAX_BUFFER:
            self.skipped_bytes += len(self._buf)
            self._buf.clear()
        return frames

    def _split(self, whole: bool) -> list[Frame]:
        """Frames in the buffer; ``whole``: nothing more will come, so a frame cut short was never one."""
        buf, out, i, end = self._buf, [], 0, len(self._buf)
        while i < end:
            magic = buf[i]
            if magic not in (_V2, _V1):
                nxt = min((j for j in (buf.find(_V2, i), buf.find(_V1, i)) if j >= 0), default=end)
                self.skipped_bytes += nxt - i
                i = nxt
                continue
            if end - i < (10 if magic == _V2 else 6):  # the header is not all here (yet)
                if whole:
                    self.skipped_bytes += 1
                    i += 1
                    continue
                break
            length = buf[i + 1]
            if magic == _V2:
                signed = bool(buf[i + 2] & _SIGNED)
                size = 12 + length + (_SIGNATURE_LEN if signed else 0)
                crc_end, sysid, compid = i + 10 + length, buf[i + 5], buf[i + 6]
                msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            else:
                signed, size = False, 8 + length
                crc_end, sysid, compid, msg_id = i + 6 + length, buf[i + 3], buf[i + 4], buf[i + 5]
            if end - i < size:
                if whole:
                    self.skipped_bytes += 1
                    i += 1
                    continue
                break
            cls = mavlink.mavlink_map.get(msg_id)
            if cls is None or _crc16(bytes(buf[i + 1:crc_end]) + bytes((cls.crc_extra,))) != (
                buf[crc_end] | buf[crc_end + 1] << 8
            ):
                self.skipped_bytes += 1
                i += 1  # not a frame after all: resynchronise on the next magic byte
                continue
            out.append(Frame(bytes(buf[i:i + size]), sysid, compid, msg_id, signed))
            i += size
        del buf[:i]
        return out


def signing_timestamp() -> int:
    """Now, in MAVLink signing units (10 us since 2015-01-01 UTC)."""
    return int((time.time() - _EPOCH_2015_S) * 100_000)


class Signing:
    """MAVLink 2 signing with one 32-byte secret key: verify received frames, sign frames to send.

    Verification keeps one timestamp per (link id, system, component) stream across all endpoints, so a frame
    replayed from anywhere is refused; a new stream must be at most one minute old.
    """

    def __init__(self, key: bytes, link_id: int = 0) -> None:
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self._verifier = mavlink.MAVLink(None)
        self._signer = mavlink.MAVLink(None)
        for mav in (self._verifier, self._signer):
            mav.signing.secret_key = key
            mav.signing.timestamp = signing_timestamp()
        self._signer.signing.sign_outgoing = True
        self._signer.signing.link_id = link_id

    def verify(self, frame: Frame) -> bool:
        """True for a signed frame whose signature and timestamp are valid."""
        return frame.signed and self._verifier.check_signature(
            bytearray(frame.data), frame.system_id, frame.component_id)

    def sign(self, msg: mavlink.MAVLink_message) -> bytes:
        """The message framed again as MAVLink 2 with a signature (same source ids and sequence number)."""
        signer = self._signer
        signer.srcSystem, signer.srcComponent, signer.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
        signer.signing.timestamp = max(signer.signing.timestamp, signing_timestamp())
        return msg.pack(signer)


def decode(decoder: mavlink.MAVLink, frame: Frame) -> mavlink.MAVLink_message | None:
    """The message of a CRC-checked frame (None if pymavlink cannot decode it)."""
    try:
        return decoder.decode(bytearray(frame.data))
    except (mavlink.MAVError, ValueError, IndexError):
        return None
