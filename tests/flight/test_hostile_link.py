"""Hostile senders on loopback during a formation flight (issue 11): a spoofer using vehicle 1's system id, a
stranger, and a program trying to take vehicle 1's port. Judged by the emulator's truth."""

from __future__ import annotations

import asyncio
import errno
import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from groundstation.mission.schema import Mission
from tests.flight.harness import Flight, mission

SPOOF_OFFSET_NED_M = (56.0, 38.0, -10.0)  # what the spoofer claims vehicle 1 is: 56 m N, 38 m E, 10 m up


class Sender(threading.Thread):
    """Sends HEARTBEAT + GLOBAL_POSITION_INT as ``system_id`` at 20 Hz to a port; counts what comes back."""

    def __init__(self, system_id: int, port: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.name_on_the_wire = f"udp 127.0.0.1:{self.sock.getsockname()[1]}"  # as the station's events name it
        self.port, self.received, self.stop = port, 0, threading.Event()
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.position = (int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000))

    def run(self) -> None:
        lat, lon, alt = self.position
        while not self.stop.is_set():
            heartbeat = self.mav.heartbeat_encode(2, 12, 1 | 128, 6 << 16, 4).pack(self.mav)
            position = self.mav.global_position_int_encode(0, lat, lon, alt, 15_000, 0, 0, 0, 0).pack(self.mav)
            self.sock.sendto(heartbeat + position, ("127.0.0.1", self.port))
            deadline = time.monotonic() + 0.05
            while time.monotonic() < deadline:
                try:
                    self.received += len(self.sock.recv(65536)) > 0
                except (TimeoutError, OSError):
                    pass

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2)
        self.sock.close()


def short_demo() -> Mission:
    demo = mission("demo.yaml")
    return demo.model_copy(update={"steps": [demo.steps[0], demo.steps[1], demo.steps[-1]]})  # take off, square, land


async def test_spoofer_stranger_and_port_thief_are_refused_and_the_formation_flies_by_truth() -> None:
    plan = short_demo()
    async with Flight(plan) as flight:
        port = flight.swarm.gcs_ports[0]
        home = flight.swarm.config.home
        north, east, down = SPOOF_OFFSET_NED_M
        lat = home.lat_deg + math.degrees(north / 6_378_137.0)
        lon = home.lon_deg + math.degrees(east / (6_378_137.0 * math.cos(math.radians(home.lat_deg))))
        spoofer = Sender(1, port, lat, lon, home.alt_m - down)
        stranger = Sender(77, port, lat, lon, home.alt_m)
        for sender in (spoofer, stranger):
            sender.start()
        try:
            for options in ((socket.SO_REUSEADDR,), (socket.SO_REUSEADDR, socket.SO_REUSEPORT)):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as thief, pytest.raises(OSError) as refused:
                    for option in options:
                        thief.setsockopt(socket.SOL_SOCKET, option, 1)
                    thief.bind(("127.0.0.1", port))
                assert refused.value.errno == errno.EADDRINUSE
            await flight.station.run_mission()
            result = await asyncio.wait_for(flight.station.wait_mission(), 120)
            events = [e for e in flight.station.snapshot().events if e.kind == "link"]
            counters = flight.station.link.relay_counters()
        finally:
            for sender in (spoofer, stranger):
                sender.close()
    # by truth: vehicle 1 was never commanded down while the station steered it (in OFFBOARD: not while PX4 lands
    # it, in its landing wave), the station's view of it was its own, separation held
    flying = [s for s in flight.samples if s.flying[0] and s.snap.formation_active and s.truth[0].mode == "OFFBOARD"]
    assert flying, "no formation flight recorded"
    assert min(s.truth[0].altitude_m for s in flying) > plan.altitude_m - 1.5
    for s in flying:
        seen = s.snap.vehicles[0].pos_ned_m
        assert seen is not None and np.linalg.norm(np.array(seen) - s.truth[0].pos_ned_m) < 2.0, (seen, s.truth[0])
    assert flight.min_pair_distance_m() >= plan.limits.min_separation_m
    assert result.ok, result
    assert spoofer.received == 0 and stranger.received == 0  # no setpoint, command or heartbeat leaked
    assert counters["spoofer"] > 100 and counters["stranger"] > 100
    texts = [e.text for e in events]
    assert any(f"rejected a spoofer: system 1 from {spoofer.name_on_the_wire}" in t and e.level == "warning"
               for t, e in zip(texts, events)), texts
    assert any(f"rejected a stranger: system 77 from {stranger.name_on_the_wire}" in t for t in texts), texts
    assert any(f"still rejecting a spoofer: system 1 from {spoofer.name_on_the_wire}" in t for t in texts), texts
