"""The relay's framing and signing, in process: frames found in garbage however the bytes arrive, and MAVLink 2
signatures interoperating with pymavlink's in both directions, replays and tampering refused."""

from __future__ import annotations

import random
import time

from pymavlink.dialects.v20 import common as mavlink

from groundstation.link.frames import FrameReader, Signing, decode

KEY = bytes(range(100, 132))


def _mav(system_id: int, key: bytes | None = None, v1: bool = False) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    if v1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
    return mav


def _frames(rng: random.Random, n: int) -> list[bytes]:
    kinds = [_mav(1), _mav(2, KEY), _mav(3)]
    out = []
    for i in range(n):
        mav = rng.choice(kinds)
        if rng.random() < 0.5:
            msg = mav.heartbeat_encode(2, 12, 129, 393216, 4)
        else:
            msg = mav.global_position_int_encode(i, 473977420 + i, 85455940, 488000, 5000, 0, 0, 0, 0)
        out.append(msg.pack(mav, force_mavlink1=mav is kinds[2]))
    return out


def test_every_frame_is_found_in_garbage_whether_datagrams_or_a_chopped_stream() -> None:
    rng = random.Random(11)
    for _trial in range(20):
        frames = _frames(rng, 30)
        garbage = [bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 40))) for _ in frames]
        # a stream waits for a frame a stray magic byte announces, until enough bytes came: pad the end
        wire = b"".join(g + f for g, f in zip(garbage, frames)) + bytes(300)
        stream, found = FrameReader(), []
        i = 0
        while i < len(wire):  # chopped anywhere, as serial and TCP deliver
            step = rng.randrange(1, 64)
            found += stream.stream(wire[i:i + step])
            i += step
        assert [f.data for f in found] == frames
        one_datagram = FrameReader().datagram(wire)
        assert [f.data for f in one_datagram] == frames
        assert {f.system_id for f in found} == {1, 2, 3} and all(f.signed == (f.system_id == 2) for f in found)
    flood = FrameReader()
    for _ in range(2000):  # random bytes, as a flood delivers: never an exception, never a frame of ours
        flood.datagram(rng.randbytes(rng.randrange(1, 300)))
    assert flood.skipped_bytes > 0


def test_signatures_interoperate_with_pymavlink_and_replays_are_refused() -> None:
    vehicle = _mav(1, KEY)
    signing = Signing(KEY)
    signed = FrameReader().datagram(vehicle.heartbeat_encode(2, 12, 129, 0, 4).pack(vehicle))[0]
    assert signing.verify(signed)
    assert not signing.verify(signed)  # the same frame again: a replay
    later = FrameReader().datagram(vehicle.heartbeat_encode(2, 12, 129, 0, 4).pack(vehicle))[0]
    tampered = later._replace(data=later.data[:-1] + bytes([later.data[-1] ^ 1]))
    assert not signing.verify(tampered)
    wrong_key = _mav(1, bytes(32))
    assert not signing.verify(FrameReader().datagram(wrong_key.heartbeat_encode(2, 12, 0, 0, 4).pack(wrong_key))[0])
    unsigned = _mav(1)
    assert not signing.verify(FrameReader().datagram(unsigned.heartbeat_encode(2, 12, 0, 0, 4).pack(unsigned))[0])

    station = _mav(245)  # what MAVSDK sends, unsigned; the relay signs it; the vehicle (pymavlink) verifies it
    setpoint = station.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    frame = FrameReader().datagram(setpoint.pack(station))[0]
    msg = decode(mavlink.MAVLink(None), frame)
    assert msg is not None
    at_vehicle = mavlink.MAVLink(None)
    at_vehicle.signing.secret_key = KEY
    at_vehicle.signing.allow_unsigned_callback = lambda _mav, _id: False
    received = at_vehicle.parse_buffer(signing.sign(msg))
    assert [m.get_type() for m in received] == ["SET_POSITION_TARGET_LOCAL_NED"] and received[0].vx == 1
    assert received[0].get_srcSystem() == 245 and at_vehicle.signing.goodsig_count == 1
