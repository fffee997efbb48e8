"""The emulator's shared links and signing, seen by a plain pymavlink ground station (no groundstation code)."""

from __future__ import annotations

import re
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from sim_stub import SwarmProcess, free_port_blocks

KEY = bytes.fromhex("5a" * 32)


def test_a_shared_signed_udp_link_carries_every_vehicle_and_obeys_only_signed_commands() -> None:
    gcs, veh = free_port_blocks(2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station, SwarmProcess(
        count=2, gcs_base_port=gcs, vehicle_base_port=veh, link="udp-shared", signing_key=KEY
    ) as swarm:  # the key goes in the child's environment, not on its command line
        station.bind(("127.0.0.1", gcs))
        station.settimeout(0.2)
        assert all("udp 127.0.0.1:" in line for line in swarm.ready_lines if line.startswith("vehicle "))
        listener = mavlink.MAVLink(None)
        listener.signing.secret_key = KEY
        listener.signing.allow_unsigned_callback = lambda _mav, _id: False
        senders: set[int] = set()
        deadline = time.monotonic() + 5
        while senders != {1, 2} and time.monotonic() < deadline:
            try:
                data, addr = station.recvfrom(65536)
            except TimeoutError:
                continue
            senders |= {m.get_srcSystem() for m in listener.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"}
        assert senders == {1, 2} and addr == ("127.0.0.1", veh)  # both vehicles, signed, from one port
        assert listener.signing.goodsig_count > 0 and listener.signing.reject_count == 0

        unsigned = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        signed = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        signed.signing.secret_key, signed.signing.sign_outgoing = KEY, True
        signed.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        for mav in (unsigned, signed):  # arm vehicle 2 only: routed by target system on the shared port
            arm = mav.command_long_encode(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            station.sendto(arm.pack(mav), ("127.0.0.1", veh))
            if mav is unsigned:
                time.sleep(0.5)
                assert not swarm.vehicle(2).armed
        swarm.wait_until(lambda truth: truth[1].armed, 5, "vehicle 2 armed by the signed command")
        assert not swarm.vehicle(1).armed and swarm.statistics()["unsigned_refused"] >= 1


def test_a_pty_link_prints_its_path() -> None:
    gcs, veh = free_port_blocks(1)
    with SwarmProcess(count=1, gcs_base_port=gcs, vehicle_base_port=veh, link="pty") as swarm:
        ready = [line for line in swarm.ready_lines if line.startswith("vehicle 0 ready")]
        assert ready and re.search(r"system id 1, /dev/pts/\d+$", ready[0]), swarm.ready_lines
