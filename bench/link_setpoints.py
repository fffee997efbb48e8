"""Loop-side cost of the fleet link's per-tick calls, with all links up and with one link down.

Usage: python bench/link_setpoints.py [--json] [--seconds S] [--rate-hz R] [--vehicles N] [--telemetry-hz T]
An emulated swarm runs in a child process (`python -m sim_stub`); a 50 Hz loop reads all_telemetry() and
sends a velocity setpoint to every vehicle. Phase "down" takes vehicle 2's link down and keeps 8 commands to
it in flight (each holds an executor thread for MAVSDK's 2 s timeout: pitfall 7). Printed per phase:
- call time of send_velocity_ned_nowait and all_telemetry (us): what the control loop pays;
- handover (ms) of the healthy vehicles: from the nowait call until MAVSDK accepted the setpoint;
- setpoints the healthy vehicles received per second (MAVSDK also resends the last one at 20 Hz);
- position updates per second seen in the link's telemetry; and the time to connect until healthy.
Target: nowait call p99 < 100 us and healthy handover p99 < 10 ms in both phases, i.e. no setpoint of a
healthy vehicle waits behind the dead one.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import time

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.link import MavsdkFleetLink, VehicleLinkSpec
from sim_stub import SwarmProcess, free_port_blocks

SLOW_COMMANDS = 8
DOWN_ID = 2


async def _keep_refused(fleet: MavsdkFleetLink, system_id: int, stop: asyncio.Event) -> None:
    """Re-send a command the dead vehicle never answers, until ``stop``."""
    while not stop.is_set():
        with contextlib.suppress(GroundStationError):
            await fleet.hold(system_id)


async def _phase(fleet: MavsdkFleetLink, swarm: SwarmProcess, seconds: float, rate_hz: float, down: bool) -> dict:
    ids = fleet.system_ids
    healthy = [sid for sid in ids if not (down and sid == DOWN_ID)]
    stop = asyncio.Event()
    slow = [
        asyncio.create_task(_keep_refused(fleet, DOWN_ID, stop)) for _ in range(SLOW_COMMANDS if down else 0)
    ]
    received_before = {t.system_id: t.setpoints_received for t in swarm.truth()}
    calls_s: list[float] = []
    handovers_s: list[float] = []
    sent_at = {sid: math.nan for sid in ids}
    position_times = {sid: set() for sid in healthy}  # distinct arrival times seen (sampled at the loop rate)
    reads_s: list[float] = []
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    start = next_tick = loop.time()
    while loop.time() < start + seconds:
        for sid in healthy:  # accepted at (now - age): the previous call's handover
            handovers_s.append(time.monotonic() - fleet.setpoint_age_s(sid) - sent_at[sid])
        t0 = time.perf_counter()
        telemetry = fleet.all_telemetry()
        reads_s.append(time.perf_counter() - t0)
        for sid in healthy:
            position_times[sid].add(telemetry[sid].position_time_s)
        for k, sid in enumerate(ids):
            t0 = time.perf_counter()
            sent_at[sid] = time.monotonic()
            fleet.send_velocity_ned_nowait(sid, (0.0, 0.0, 0.0), 90.0 * k)
            calls_s.append(time.perf_counter() - t0)
        next_tick += period
        await asyncio.sleep(max(0.0, next_tick - loop.time()))
    elapsed = loop.time() - start
    received_after = {t.system_id: t.setpoints_received for t in swarm.truth()}
    stop.set()
    for task in slow:
        task.cancel()
    await asyncio.gather(*slow, return_exceptions=True)
    calls_us = np.array(calls_s) * 1e6
    reads_us = np.array(reads_s) * 1e6
    handovers_ms = np.array([h for h in handovers_s if not math.isnan(h)]) * 1e3
    rates = [(received_after[sid] - received_before[sid]) / elapsed for sid in healthy]
    return {
        "phase": "one link down, 8 slow commands" if down else "all links up",
        "calls": len(calls_s),
        "call_p50_us": float(np.percentile(calls_us, 50)),
        "call_p99_us": float(np.percentile(calls_us, 99)),
        "call_max_us": float(calls_us.max()),
        "all_telemetry_p50_us": float(np.percentile(reads_us, 50)),
        "all_telemetry_p99_us": float(np.percentile(reads_us, 99)),
        "healthy_handover_p50_ms": float(np.percentile(handovers_ms, 50)),
        "healthy_handover_p99_ms": float(np.percentile(handovers_ms, 99)),
        "healthy_handover_max_ms": float(handovers_ms.max()),
        "healthy_received_hz_min": float(min(rates)),
        "healthy_position_updates_hz_min": min(len(times) for times in position_times.values()) / elapsed,
    }


async def run(vehicles: int, seconds: float, rate_hz: float, telemetry_hz: float) -> list[dict]:
    gcs, veh = free_port_blocks(vehicles)
    with SwarmProcess(count=vehicles, gcs_base_port=gcs, vehicle_base_port=veh) as swarm:
        specs = [
            VehicleLinkSpec(sid, f"udpin://127.0.0.1:{p}")
            for sid, p in zip(swarm.system_ids, swarm.gcs_ports)
        ]
        t0 = time.perf_counter()
        async with MavsdkFleetLink(specs, telemetry_rate_hz=telemetry_hz) as fleet:
            await fleet.connect(timeout_s=15, require_healthy=True)
            connect_s = time.perf_counter() - t0
            results = [await _phase(fleet, swarm, seconds, rate_hz, down=False)]
            swarm.inject(DOWN_ID, "link_down")
            results.append(await _phase(fleet, swarm, seconds, rate_hz, down=True))
            swarm.inject(DOWN_ID, "link_up")
    for result in results:
        result["connect_healthy_s"] = connect_s
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--seconds", type=float, default=8.0, help="length of each phase")
    parser.add_argument("--rate-hz", type=float, default=50.0, help="setpoint rate per vehicle")
    parser.add_argument("--vehicles", type=int, default=4)
    parser.add_argument(
        "--telemetry-hz", type=float, default=20.0, help="position rate asked of each vehicle"
    )
    args = parser.parse_args()
    results = asyncio.run(run(args.vehicles, args.seconds, args.rate_hz, args.telemetry_hz))
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"connect + healthy ({args.vehicles} vehicles): {results[0]['connect_healthy_s']:.2f} s")
    for r in results:
        print(
            f"{r['phase']}: {r['calls']} calls\n"
            f"  send_velocity_ned_nowait p50 {r['call_p50_us']:.1f} us, p99 {r['call_p99_us']:.1f} us, "
            f"max {r['call_max_us']:.1f} us\n"
            f"  all_telemetry p50 {r['all_telemetry_p50_us']:.0f} us, "
            f"p99 {r['all_telemetry_p99_us']:.0f} us\n"
            f"  healthy handover p50 {r['healthy_handover_p50_ms']:.2f} ms, "
            f"p99 {r['healthy_handover_p99_ms']:.2f} ms, max {r['healthy_handover_max_ms']:.2f} ms\n"
            f"  healthy vehicles received >= {r['healthy_received_hz_min']:.1f} setpoints/s, "
            f"link saw >= {r['healthy_position_updates_hz_min']:.1f} positions/s"
        )


if __name__ == "__main__":
    main()
