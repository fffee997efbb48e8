"""Every kind of link a field uses, flown end to end: the real MAVSDK client, through the station's relay, to the
emulator speaking that link; judged by the emulator's truth. Two vehicles share each link (a radio, a router)
except udpout, where the station reaches each vehicle's own port."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from groundstation.errors import LinkError
from groundstation.events import Event
from groundstation.link import MavsdkFleetLink, VehicleLinkSpec
from sim_stub import Swarm, free_port_blocks
from tests.link.test_fleet import truth_until

KEY = bytes.fromhex("7f" * 16 + "a5" * 16)
VELOCITIES = {1: (1.0, 0.0, 0.0), 2: (0.0, 1.0, 0.0)}  # NED m/s: 1 flies north, 2 east


def connections(kind: str, swarm: Swarm, gcs: int, veh: int) -> list[str]:
    """The station's connection of each vehicle for the emulator's link kind."""
    if kind == "udp":
        return [f"udpout://127.0.0.1:{veh + i}" for i in range(2)]
    shared = {
        "udp-shared": f"udpin://127.0.0.1:{gcs}",
        "tcp-server": f"tcpout://127.0.0.1:{veh}",
        "tcp-client": f"tcpin://127.0.0.1:{gcs}",
        "pty": f"serial://{swarm.link_path}:57600",
    }[kind]
    return [shared, shared]


async def short_flight(fleet: MavsdkFleetLink, swarm: Swarm) -> None:
    """Both vehicles: arm, take off to 1.5 m, 1.5 s of offboard velocity (each its own direction), land."""
    async def take_off(sid: int) -> None:
        await fleet.arm(sid)
        await fleet.takeoff(sid, 1.5)
        await truth_until(swarm, sid, lambda t: t.altitude_m > 1.2, 15, "1.5 m")

    assert await fleet.for_all(take_off) == {1: None, 2: None}
    for sid, velocity in VELOCITIES.items():
        fleet.send_velocity_ned_nowait(sid, velocity, 0.0)
    assert await fleet.for_all(fleet.start_offboard) == {1: None, 2: None}
    start = {sid: np.array(swarm.vehicle(sid).pos_ned_m) for sid in VELOCITIES}
    for _ in range(30):
        for sid, velocity in VELOCITIES.items():
            fleet.send_velocity_ned_nowait(sid, velocity, 0.0)
        await asyncio.sleep(0.05)
    for sid, velocity in VELOCITIES.items():
        moved_m = np.array(swarm.vehicle(sid).pos_ned_m) - start[sid]
        assert np.dot(moved_m, velocity) > 0.8, f"vehicle {sid} moved {moved_m}"  # its own setpoints, not the other's
        assert abs(moved_m[2]) < 0.3
    assert await fleet.for_all(fleet.land) == {1: None, 2: None}
    for sid in VELOCITIES:
        await truth_until(swarm, sid, lambda t: t.landed and not t.armed, 20, "landed and disarmed")


KINDS = {"udp-shared": False, "udp": False, "tcp-server": False, "tcp-client": True, "pty": True}  # kind: signed


async def fly_over(kind: str, signed: bool) -> dict[str, int]:
    """One short flight of two vehicles over one kind of link; the relay's counters afterwards."""
    gcs, veh = free_port_blocks(2)
    key = KEY if signed else None
    with Swarm(count=2, gcs_base_port=gcs, vehicle_base_port=veh, response="fast", link=kind, profile="light",
               signing_key=key, params={"COM_DISARM_LAND": 0.5}) as swarm:
        specs = [VehicleLinkSpec(sid, url) for sid, url in zip((1, 2), connections(kind, swarm, gcs, veh))]
        async with MavsdkFleetLink(specs, signing_key=key) as fleet:
            await fleet.connect(timeout_s=15, require_healthy=True)
            await short_flight(fleet, swarm)
            counters = fleet.relay_counters()
        assert swarm.statistics()["unsigned_refused"] == 0
    return counters


async def test_each_link_kind_flies_end_to_end() -> None:
    """All five kinds at once (each its own emulator and MAVSDK instance), to keep the suite short."""
    results = await asyncio.gather(*(fly_over(kind, signed) for kind, signed in KINDS.items()),
                                   return_exceptions=True)
    failures = {kind: repr(r) for kind, r in zip(KINDS, results) if isinstance(r, BaseException)}
    assert not failures, failures
    for kind, counters in zip(KINDS, results):
        assert isinstance(counters, dict)
        assert counters.get("unsigned", 0) == 0 and counters.get("spoofer", 0) == 0, (kind, counters)
        assert counters["to_station"] > 0 and counters["to_vehicles"] > 0, (kind, counters)


async def test_a_wrong_signing_key_is_refused_by_both_sides() -> None:
    gcs, veh = free_port_blocks(1)
    with Swarm(count=1, gcs_base_port=gcs, vehicle_base_port=veh, response="fast", signing_key=KEY) as swarm:
        events: list[Event] = []
        async with MavsdkFleetLink([VehicleLinkSpec(1, f"udpout://127.0.0.1:{veh}")], on_event=events.append,
                             signing_key=bytes(32)) as fleet:
            with pytest.raises(LinkError, match="vehicle 1 not found .*unsigned or wrongly signed"):
                await fleet.connect(timeout_s=2)
        assert swarm.statistics()["unsigned_refused"] > 0  # the station's heartbeats, signed with the wrong key
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as unsigned:  # an unsigned arm: not obeyed
            gcs_mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
            arm = gcs_mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            refused_before = swarm.statistics()["unsigned_refused"]
            for _ in range(3):
                unsigned.sendto(arm.pack(gcs_mav), ("127.0.0.1", veh))
            await truth_until(swarm, 1, lambda _t: swarm.statistics()["unsigned_refused"] >= refused_before + 3, 5,
                              "unsigned arm refused")
        assert not swarm.vehicle(1).armed
    assert any(e.level == "warning" and "rejected unauthenticated system 1" in e.text for e in events)
