"""How many vehicles one sim_stub process serves in real time, with PX4-like telemetry and 20 Hz setpoints.

For each swarm size: start `python -m sim_stub --rates px4` and a pymavlink load generator in another process
(binds the ground-station ports, arms every vehicle, switches it to OFFBOARD and streams velocity setpoints at
20 Hz per vehicle, counts the telemetry that comes back). After a warm-up, measure for a few seconds:
tick lateness (p50/p99), tick rate, setpoints delivered, GLOBAL_POSITION_INT rate at the client, memory.
"Real time" = lateness p99 < 10 ms, tick rate >= 97 % of the physics rate, >= 95 % of setpoints delivered and
>= 90 % of the 50 Hz position stream received. `--response` picks the vehicles' velocity response (the emulator's
default, px4 or fast; passed to the child as SIM_STUB_RESPONSE); px4 also turns on the estimate errors.

    python bench/emulator.py [--sizes 16,32,64,96] [--seconds 8] [--response px4|fast] [--json]
    python bench/emulator.py --tick-cost [--sizes 64,128,192] [--response px4|fast]

`--tick-cost` measures only the engine's tick (physics, vehicle logic, telemetry encoding; no sockets, no load
generator) in this process on an injected clock, every vehicle flying offboard: steadier than the real-time figures
on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink

from sim_stub import SwarmProcess, free_port_blocks

SETPOINT_HZ = 20.0
GPI_HZ = 50.0
PHYSICS_HZ = 100.0
VELOCITY_MASK = 0x9C7  # MAVSDK's set_velocity_ned type_mask (vx, vy, vz, yaw)


def count_frames(data: bytes, gpi: dict[int, int]) -> int:
    """Count MAVLink 2 frames in one datagram; tally GLOBAL_POSITION_INT per system id."""
    n, i = 0, 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        length, sysid = data[i + 1], data[i + 5]
        if data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            gpi[sysid] = gpi.get(sysid, 0) + 1
        i += 12 + length + (13 if data[i + 2] & 1 else 0)
        n += 1
    return n


def load_generator(gcs_base: int, vehicle_base: int, count: int, warmup_s: float, seconds: float) -> dict:
    """Act as a ground station for `count` vehicles; returns what it sent and received while measuring."""
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    socks = []
    sel = selectors.DefaultSelector()
    for i in range(count):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", gcs_base + i))
        sock.setblocking(False)
        sel.register(sock, selectors.EVENT_READ)
        socks.append(sock)
    dests = [("127.0.0.1", vehicle_base + i) for i in range(count)]

    def send(i: int, msg: mavlink.MAVLink_message) -> None:
        socks[i].sendto(msg.pack(mav), dests[i])
        mav.seq = (mav.seq + 1) & 0xFF

    # Each vehicle's setpoint and heartbeat timers run at their own phase, as MAVSDK's per-vehicle timers do.
    start = time.monotonic()
    next_sp = [start + 0.5 + i / count / SETPOINT_HZ for i in range(count)]
    next_hb = [start + i / count for i in range(count)]
    commanded = [False] * count
    sent = frames = 0
    gpi: dict[int, int] = {}
    measuring = False
    while (now := time.monotonic()) < start + warmup_s + seconds:
        if not measuring and now >= start + warmup_s:
            measuring, sent, frames, gpi = True, 0, 0, {}
        for i in range(count):
            if now >= next_hb[i]:
                next_hb[i] += 1.0
                send(i, mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                          0, 0, 0, 3))
            if now >= next_sp[i]:
                next_sp[i] += 1.0 / SETPOINT_HZ
                send(i, mavlink.MAVLink_set_position_target_local_ned_message(
                    int((now - start) * 1000), i + 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
                    0, 0, 0, 1.0, 0.0, -0.5, 0, 0, 0, 0.0, 0.0))
                sent += 1
                if not commanded[i]:  # setpoints are streaming: arm, then OFFBOARD
                    commanded[i] = True
                    send(i, mavlink.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                    send(i, mavlink.MAVLink_command_long_message(i + 1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0))
        wake = min(min(next_sp), min(next_hb))
        for key, _ in sel.select(timeout=max(0.0, wake - time.monotonic())):
            while True:
                try:
                    data = key.fileobj.recv(65536)
                except BlockingIOError:
                    break
                frames += count_frames(data, gpi)
    for sock in socks:
        sock.close()
    return {"setpoints_sent": sent, "frames_received": frames,
            "gpi_hz_min": min((gpi.get(i + 1, 0) for i in range(count)), default=0) / seconds}


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def measure(count: int, warmup_s: float, seconds: float) -> dict:
    """One swarm size: emulator + load generator processes; figures over the measuring window."""
    gcs, veh = free_port_blocks(count)
    with SwarmProcess(count=count, gcs_base_port=gcs, vehicle_base_port=veh, profile="px4",
                      physics_hz=PHYSICS_HZ) as swarm:
        # The load generator stands in for a ground station on another machine: run it at a lower priority
        # so that it competes less with the emulator for the 2 cores.
        gen = subprocess.Popen([sys.executable, __file__, "--loadgen", f"{gcs},{veh},{count},{warmup_s},{seconds}"],
                               stdout=subprocess.PIPE, text=True)
        os.setpriority(os.PRIO_PROCESS, gen.pid, 10)
        time.sleep(warmup_s)
        swarm.reset_statistics()
        before, cpu0 = swarm.statistics(), cpu_s(swarm.pid)
        t0 = time.monotonic()
        time.sleep(seconds)
        after, cpu1 = swarm.statistics(), cpu_s(swarm.pid)
        elapsed = time.monotonic() - t0
        memory = rss_mb(swarm.pid)
        out, _ = gen.communicate(timeout=seconds + 30)
        client = json.loads(out)
        flying = sum(t.mode == "OFFBOARD" and t.armed for t in swarm.truth())
    delivered = after["setpoints_received"] - before["setpoints_received"]
    tick_hz = (after["ticks"] - before["ticks"]) / elapsed
    result = {
        "vehicles": count, "offboard_flying": flying, "tick_hz": round(tick_hz, 1),
        "lateness_p50_ms": round(after["lateness_p50_ms"], 2), "lateness_p99_ms": round(after["lateness_p99_ms"], 2),
        "tick_p99_ms": round(after["tick_p99_ms"], 2), "emulator_cpu_pct": round(100 * (cpu1 - cpu0) / elapsed, 1),
        "setpoints_delivered_pct": round(100 * delivered / max(client["setpoints_sent"], 1), 1),
        "gpi_hz_min": round(client["gpi_hz_min"], 1), "rss_mb": round(memory, 1),
    }
    result["real_time"] = bool(result["lateness_p99_ms"] < 10 and tick_hz >= 0.97 * PHYSICS_HZ
                               and result["setpoints_delivered_pct"] >= 95 and client["gpi_hz_min"] >= 0.9 * GPI_HZ)
    return result


def tick_cost(count: int, response: str | None, ticks: int = 200, repeats: int = 5) -> dict:
    """Milliseconds per engine tick (best and median of `repeats` runs of `ticks` ticks), all vehicles in OFFBOARD."""
    from sim_stub import SwarmConfig, SwarmEngine

    config = SwarmConfig(count=count, seed=1) if response is None else SwarmConfig(count=count, seed=1,
                                                                                  response=response)
    engine = SwarmEngine(config)
    t, dt = engine.now_s(), 1.0 / PHYSICS_HZ
    engine.tick(t, dt)

    def setpoints(now: float) -> None:
        for v in engine.vehicles:
            v.handle(mavlink.MAVLink_set_position_target_local_ned_message(
                0, v.system_id, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, 0, 0, 0, 1.0, 0.0, -0.5, 0, 0, 0,
                0.0, 0.0), now)

    for v in engine.vehicles:
        v.handle(mavlink.MAVLink_command_long_message(v.system_id, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), t)
    setpoints(t)
    for v in engine.vehicles:
        v.handle(mavlink.MAVLink_command_long_message(v.system_id, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0), t)
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(ticks):
            t += dt
            if i % int(PHYSICS_HZ / SETPOINT_HZ) == 0:
                setpoints(t)
            engine.tick(t, dt)
        runs.append((time.perf_counter() - start) / ticks * 1000)
    runs.sort()
    return {"vehicles": count, "offboard": sum(v.mode == "OFFBOARD" for v in engine.vehicles),
            "tick_ms_best": round(runs[0], 3), "tick_ms_median": round(runs[len(runs) // 2], 3),
            "cpu_pct_at_physics_rate": round(runs[0] * PHYSICS_HZ / 10, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="16,32,48,64,80,96,128,160,192", help="swarm sizes to try, ascending")
    parser.add_argument("--seconds", type=float, default=8.0, help="measuring window per size")
    parser.add_argument("--warmup", type=float, default=3.0)
    parser.add_argument("--response", choices=["px4", "fast"], help="velocity response (default: the emulator's)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--tick-cost", action="store_true", help="only the in-process tick cost (see above)")
    parser.add_argument("--loadgen", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.tick_cost:
        response = args.response or os.environ.get("SIM_STUB_RESPONSE")
        for size in (int(s) for s in args.sizes.split(",")):
            print(json.dumps({"response": response or "default", **tick_cost(size, response)}), flush=True)
        return
    if args.loadgen:
        gcs, veh, count, warmup, seconds = args.loadgen.split(",")
        print(json.dumps(load_generator(int(gcs), int(veh), int(count), float(warmup), float(seconds))))
        return
    if args.response:
        os.environ["SIM_STUB_RESPONSE"] = args.response  # inherited by the emulator process
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        rows.append(measure(size, args.warmup, args.seconds))
        if not args.json:
            print(json.dumps(rows[-1]), flush=True)
        if not rows[-1]["real_time"]:
            break
    passing = [r for r in rows if r["real_time"]]
    best = max(passing, key=lambda r: r["vehicles"]) if passing else None
    baseline = rows[0]
    per_vehicle = ((rows[-1]["rss_mb"] - baseline["rss_mb"]) / (rows[-1]["vehicles"] - baseline["vehicles"])
                   if len(rows) > 1 else baseline["rss_mb"] / baseline["vehicles"])
    summary = {"max_real_time_vehicles": best["vehicles"] if best else 0, "memory_per_vehicle_mb": round(per_vehicle, 3),
               "cpu_count": os.cpu_count(), "load_average_1min": round(os.getloadavg()[0], 2),
               "setpoint_hz": SETPOINT_HZ, "physics_hz": PHYSICS_HZ,
               "response": os.environ.get("SIM_STUB_RESPONSE", "default"), "runs": rows}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"response {summary['response']}: max vehicles in real time: {summary['max_real_time_vehicles']} "
              f"(target 64); "
              f"memory per vehicle: {summary['memory_per_vehicle_mb']} MB; "
              f"machine load average {summary['load_average_1min']} on {summary['cpu_count']} cores")


if __name__ == "__main__":
    main()
