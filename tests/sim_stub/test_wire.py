"""The fast framer produces exactly pymavlink's MAVLink 2 bytes; batched datagrams parse back message by message."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sim_stub.wire import MAX_DATAGRAM_BYTES, Framer, Outbox

MESSAGES = [
    mavlink.MAVLink_global_position_int_message(1, 473977420, 85455940, 488000, 5000, -100, 20, 0, 35999),
    mavlink.MAVLink_statustext_message(2, b"Arming denied: no GPS lock"),  # has a field named `id`
    mavlink.MAVLink_battery_status_message(0, 0, 1, 0x7FFF, [4100] * 4 + [0xFFFF] * 6, 1500, -1, -1, 87),
    mavlink.MAVLink_param_value_message(b"COM_OBL_RC_ACT", 7e-45, 6, 24, 3),
    mavlink.MAVLink_extended_sys_state_message(0, 0),  # all-zero payload keeps one byte
]


def test_frames_are_byte_identical_to_pymavlink():
    reference = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    framer = Framer(7, 1)
    for msg in MESSAGES * 2:
        expected = msg.pack(reference)
        reference.seq = (reference.seq + 1) & 0xFF
        assert framer.frame(msg) == expected


def test_outbox_batches_frames_into_bounded_datagrams_that_parse_back():
    framer, outbox = Framer(3, 1), Outbox()
    for _ in range(60):
        for msg in MESSAGES:
            outbox.add(framer.frame(msg))
    datagrams = outbox.take()
    assert len(datagrams) > 1 and all(len(d) <= MAX_DATAGRAM_BYTES for d in datagrams)
    parser = mavlink.MAVLink(None)
    parsed = [m for d in datagrams for m in parser.parse_buffer(d) or []]
    assert [m.get_type() for m in parsed] == [m.get_type() for m in MESSAGES] * 60
    assert [m.get_seq() for m in parsed[:3]] == [0, 1, 2] and outbox.take() == []
