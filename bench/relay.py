"""What the station's MAVLink relay costs: added latency per direction, CPU at PX4 telemetry rates, and the loop
under a garbage flood.

Usage: python bench/relay.py [--json] [--seconds S] [--vehicles N] [--flood-hz F]
1. Latency (no MAVSDK): one frame at a time from a "vehicle" socket through the relay to a "MAVSDK" socket and
   back, against the same sockets talking directly; p50/p99 of the added one-way time, unsigned and signed.
2. Load: N emulated vehicles (`python -m sim_stub`, PX4 rates) through MavsdkFleetLink; the relay thread's CPU (% of
   one core), messages relayed per second, and the lateness p99 of a 50 Hz asyncio ticker (the control loop's
   view).
3. Flood: the same while a child process sends F datagrams/s of random bytes to vehicle 1's port.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from groundstation.link import MavsdkFleetLink, VehicleLinkSpec
from groundstation.link.relay import Relay
from groundstation.link.urls import parse_connection
from sim_stub import SwarmProcess, free_port_blocks, free_udp_ports

KEY = bytes(range(32))
FLOODER = """
import os, socket, sys, time
port, rate = int(sys.argv[1]), float(sys.argv[2])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
period, next_s = 1.0 / rate, time.monotonic()
while True:
    for _ in range(10):
        sock.sendto(os.urandom(200), ("127.0.0.1", port))
    next_s += 10 * period
    time.sleep(max(0.0, next_s - time.monotonic()))
"""


def _udp(port: int = 0) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(1.0)
    return sock


def _one_way_us(src: socket.socket, dst: socket.socket, addr: tuple[str, int], frame: bytes, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        src.sendto(frame, addr)
        dst.recv(65536)
        out[i] = (time.perf_counter() - t0) * 1e6
    return out


def latency(n: int, key: bytes | None) -> dict[str, float]:
    """Added one-way time (us) through the relay, vehicle -> MAVSDK and MAVSDK -> vehicle."""
    vehicle, mavsdk_side = _udp(), _udp()
    station_port = free_udp_ports(1)
    relay = Relay({1: parse_connection(f"udpin://127.0.0.1:{station_port}")}, signing_key=key)
    relay.open()
    try:
        private = ("127.0.0.1", int(relay.mavsdk_url(1).rsplit(":", 1)[1]))
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        if key is not None:
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        telemetry = lambda: mav.global_position_int_encode(1, 473977420, 85455940, 488000, 0, 0, 0, 0, 0).pack(mav)
        setpoint = gcs.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0).pack(
            gcs)
        mavsdk_side.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), private)  # the relay learns MAVSDK
        vehicle.sendto(telemetry(), ("127.0.0.1", station_port))  # ... and binds the vehicle
        mavsdk_side.recv(65536)
        up = np.array([_one_way_us(vehicle, mavsdk_side, ("127.0.0.1", station_port), telemetry(), 1)[0]
                       for _ in range(n)])
        down = _one_way_us(mavsdk_side, vehicle, private, setpoint, n)
        base = _one_way_us(vehicle, mavsdk_side, mavsdk_side.getsockname(), telemetry(), n)
    finally:
        relay.close()
        vehicle.close()
        mavsdk_side.close()
    return {"direct_p50_us": float(np.percentile(base, 50)),
            "to_station_added_p50_us": float(np.percentile(up, 50) - np.percentile(base, 50)),
            "to_station_added_p99_us": float(np.percentile(up, 99) - np.percentile(base, 99)),
            "to_vehicle_added_p50_us": float(np.percentile(down, 50) - np.percentile(base, 50)),
            "to_vehicle_added_p99_us": float(np.percentile(down, 99) - np.percentile(base, 99))}


async def _measure(fleet: MavsdkFleetLink, seconds: float) -> dict[str, float]:
    loop = asyncio.get_running_loop()
    counters0, cpu0, wall0 = fleet.relay_counters(), fleet.relay_cpu_time_s(), time.monotonic()
    late_ms, next_t = [], loop.time()
    while time.monotonic() - wall0 < seconds:
        next_t += 0.02
        await asyncio.sleep(max(0.0, next_t - loop.time()))
        late_ms.append(max(0.0, loop.time() - next_t) * 1000)
        fleet.all_telemetry()
    wall = time.monotonic() - wall0
    counters = fleet.relay_counters()
    rejected = sum(counters.get(k, 0) - counters0.get(k, 0) for k in ("stranger", "spoofer", "unsigned"))
    return {"relay_cpu_pct": 100 * (fleet.relay_cpu_time_s() - cpu0) / wall,
            "to_station_per_s": (counters["to_station"] - counters0.get("to_station", 0)) / wall,
            "rejected_frames_per_s": rejected / wall,
            "field_reads_per_s": (counters["field_reads"] - counters0.get("field_reads", 0)) / wall,
            "ticker_lateness_p99_ms": float(np.percentile(late_ms, 99)),
            "position_age_max_s": max(t.link_age_s(time.monotonic()) for t in fleet.all_telemetry().values())}


async def load_and_flood(vehicles: int, seconds: float, flood_hz: float) -> dict[str, dict[str, float]]:
    gcs, veh = free_port_blocks(vehicles)
    with SwarmProcess(count=vehicles, gcs_base_port=gcs, vehicle_base_port=veh) as swarm:
        specs = [VehicleLinkSpec(sid, f"udpin://127.0.0.1:{port}") for sid, port in zip(swarm.system_ids,
                                                                                          swarm.gcs_ports)]
        async with MavsdkFleetLink(specs) as fleet:
            await fleet.connect(timeout_s=20)
            await asyncio.sleep(1.0)
            load = await _measure(fleet, seconds)
            flooder = await asyncio.create_subprocess_exec(sys.executable, "-c", FLOODER, str(gcs), str(flood_hz))
            try:
                await asyncio.sleep(0.5)
                flood = await _measure(fleet, seconds)
            finally:
                flooder.terminate()
                await flooder.wait()
    return {"load": load, "flood": flood}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--vehicles", type=int, default=4)
    parser.add_argument("--flood-hz", type=float, default=10_000.0)
    parser.add_argument("--latency-n", type=int, default=2000)
    args = parser.parse_args()
    result = {"latency_unsigned": latency(args.latency_n, None), "latency_signed": latency(args.latency_n, KEY),
              **asyncio.run(load_and_flood(args.vehicles, args.seconds, args.flood_hz))}
    if args.json:
        print(json.dumps(result, indent=1))
        return
    for phase, figures in result.items():
        print(f"{phase}: " + ", ".join(f"{k} {v:.3g}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
