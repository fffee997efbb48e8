"""Control-loop figures of the whole station against emulated vehicles, per fleet size and loop rate.

For 4, 16 and 64 vehicles (sim_stub in a subprocess, real MAVSDK client) at 20 and 50 Hz: take off, fly a square
formation holding its place, then measure over a window: tick lateness p50/p99/max, compute time per tick,
overruns, setpoints per vehicle per second as counted by the emulator, the share of the loop's setpoints that
arrived, and the ground station's CPU (process CPU time / wall time, in % of one core).

Usage: python bench/loop.py [--json] [--window S] [--sizes 4,16,64] [--rates 20,50]
Targets: 4 vehicles at 50 Hz with p99 lateness < 2 ms and >= 99 % of setpoints delivered; 64 at 20 Hz, no overrun.
At 20 Hz MAVSDK's own 20 Hz resend adds wire messages (delivered > 100 %); at 50 Hz the wire rate is the loop's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time

from groundstation.engine.station import Station
from groundstation.headless import with_gcs_ports
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.mission.convert import flight_plan
from groundstation.mission.schema import Mission
from sim_stub import SwarmConfig, SwarmProcess, free_port_blocks

SPACING_M = 5.0


def bench_mission(n: int, rate_hz: float) -> tuple[Mission, list[tuple[float, float]]]:
    """A square of n vehicles (n = k * k) hovering at 5 m, and the start layout that puts each on its slot
    (offsets from vehicle 1, whose home is the common origin)."""
    from groundstation.mission.reference import Reference

    fleet = [{"system_id": i + 1, "connection": f"udpin://127.0.0.1:{14540 + i}",
              "role": "leader" if i < 3 else "follower"} for i in range(n)]  # fmt: skip
    spec = {
        "name": f"bench-{n}", "altitude_m": 5.0, "spacing_m": SPACING_M, "rate_hz": rate_hz, "fleet": fleet,
        "limits": {"min_separation_m": 1.5, "separation_influence_m": 3.0},
        "steps": ["takeoff", {"formation": "square"}, {"hold": 3600}],
    }  # fmt: skip
    slots = Reference.from_plan(flight_plan(Mission.model_validate(spec))).at(0.0).slots_ne_m  # around (0, 0)
    layout = [(float(n_ - slots[0, 0]), float(e - slots[0, 1])) for n_, e in slots]
    mission = Mission.model_validate(
        {**spec, "start_center_ne_m": (-float(slots[0, 0]), -float(slots[0, 1]))}
    )
    return mission, layout


async def measure(n: int, rate_hz: float, window_s: float) -> dict[str, float]:
    mission, layout = bench_mission(n, rate_hz)
    gcs, veh = free_port_blocks(n)
    config = SwarmConfig(count=n, gcs_base_port=gcs, vehicle_base_port=veh, layout_ne_m=layout,
                         profile="px4" if n <= 16 else "light")  # fmt: skip
    with SwarmProcess(config) as swarm:
        mission = with_gcs_ports(mission, gcs)
        async with Station(flight_plan(mission), link_factory=MavsdkFleetLink) as station:
            await station.connect(timeout_s=60.0)
            await station.run_mission()
            deadline = time.monotonic() + 120.0
            while "hold" not in station.snapshot().mission_step:
                if (
                    station.snapshot().mission_state not in ("running", "paused")
                    or time.monotonic() > deadline
                ):
                    raise RuntimeError(
                        f"{n} vehicles: mission did not reach the hold ({station.mission_result()})"
                    )
                await asyncio.sleep(0.2)
            await asyncio.sleep(2.0)  # settle
            before = {t.system_id: t.setpoints_received for t in await asyncio.to_thread(swarm.truth)}
            station.reset_statistics()
            cpu0, wall0 = time.process_time(), time.monotonic()
            await asyncio.sleep(window_s)
            cpu1, wall1 = time.process_time(), time.monotonic()
            stats = station.snapshot().loop
            after = {t.system_id: t.setpoints_received for t in await asyncio.to_thread(swarm.truth)}
            if station.check("mission_abort") is not None:
                failsafes = [e.text for e in station.snapshot().events if e.level != "info"]
                raise RuntimeError(f"{n} vehicles at {rate_hz:g} Hz: the hold ended early: {failsafes[-5:]}")
            await station.abort_mission()
    wall = wall1 - wall0
    rates = [(after[i] - before[i]) / wall for i in after]
    sent_per_vehicle = stats.ticks / wall
    return {
        "vehicles": n, "rate_hz": rate_hz, "window_s": round(wall, 2), "ticks": stats.ticks,
        "overruns": stats.overruns, "lateness_p50_ms": stats.lateness_p50_s * 1e3,
        "lateness_p99_ms": stats.lateness_p99_s * 1e3, "lateness_max_ms": stats.lateness_max_s * 1e3,
        "compute_p50_ms": stats.compute_p50_s * 1e3, "compute_max_ms": stats.compute_max_s * 1e3,
        "setpoints_per_vehicle_hz_min": min(rates), "setpoints_per_vehicle_hz_mean": sum(rates) / len(rates),
        "delivered_pct_min": 100.0 * min(rates) / sent_per_vehicle, "gcs_cpu_pct": 100.0 * (cpu1 - cpu0) / wall,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--window", type=float, default=10.0, help="measurement window, seconds")
    parser.add_argument("--sizes", default="4,16,64")
    parser.add_argument("--rates", default="20,50")
    args = parser.parse_args()
    rows = []
    for n in (int(x) for x in args.sizes.split(",")):
        for rate in (float(x) for x in args.rates.split(",")):
            rows.append(asyncio.run(measure(n, rate, args.window)))
            if not args.json:
                r = rows[-1]
                print(f"{n:3d} vehicles {rate:4.0f} Hz: lateness p50 {r['lateness_p50_ms']:.2f} p99 "
                      f"{r['lateness_p99_ms']:.2f} max {r['lateness_max_ms']:.2f} ms, compute p50 "
                      f"{r['compute_p50_ms']:.2f} max {r['compute_max_ms']:.2f} ms, {r['overruns']} overruns, "
                      f"setpoints {r['setpoints_per_vehicle_hz_min']:.1f}-{r['setpoints_per_vehicle_hz_mean']:.1f} Hz "
                      f"per vehicle ({r['delivered_pct_min']:.1f} % min delivered), GCS CPU {r['gcs_cpu_pct']:.0f} %",
                      flush=True)  # fmt: skip
    if args.json:
        print(json.dumps({"loop": rows}))


if __name__ == "__main__":
    main()
