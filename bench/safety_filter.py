"""Per-call time of the safety filter (p50 / p99) for n = 4, 16, 64 vehicles with 2 obstacles and a fence.

Each case flies a closed loop for a few seconds at 20 Hz: the vehicles (the filter's own linear model as the
truth, 0.2 s round trip) start on a 6-m grid, cruising at 3 m/s in random directions, each pulled toward a
random other vehicle, so pairs, obstacles and the fence are all active. ``free`` repeats it with the fleet
spread 100 m apart (nothing near: the common case in flight). Wall time per call (perf_counter: thread_time
costs ~1 ms a call on some containers); run on an idle machine.

Usage: python bench/safety_filter.py [--json] [--ticks N]
Targets on a 2-core machine: < 1 ms per call at n = 4 (1-2 obstacles and a fence), < 5 ms at n = 64.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from groundstation.core import Geofence, Obstacles
from groundstation.core.safety import SafetyFilter
from groundstation.core.vehicle_model import POS, VEL, VehicleModel

SIZES = (4, 16, 64)
DT = 0.05


def bench_case(n: int, ticks: int, spacing: float = 6.0) -> dict:
    rng = np.random.default_rng(n)
    model = VehicleModel(latency_s=0.2)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(i % side, i // side) for i in range(n)], dtype=float) * spacing
    grid -= grid.mean(axis=0)
    span = float(np.abs(grid).max()) + 25.0
    fence = Geofence(polygon_ne_m=np.array([[-span, -span], [span, -span], [span, span], [-span, span]]))
    obstacles = Obstacles(rng.uniform(-span / 2, span / 2, (2, 2)), np.array([2.0, 3.0]), np.array([5.0, 6.0]))
    filt = SafetyFilter(n, model, DT, obstacles=obstacles, fence=fence)
    d = model.discrete(DT)
    heading = rng.uniform(0, 2 * np.pi, n)
    vel = 3.0 * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    z = d.state(grid, vel * 0.3)
    partner = (np.arange(n) + rng.integers(1, max(n, 2), n)) % n
    times = np.empty(ticks)
    modified = active = 0
    for k in range(ticks):
        pos = z[POS] + rng.normal(scale=0.05, size=(n, 2))
        v = z[VEL] + rng.normal(scale=0.2, size=(n, 2))
        to = pos[partner] - pos
        u_des = 0.5 * vel + 2.5 * to / np.maximum(np.linalg.norm(to, axis=1, keepdims=True), 1e-9)
        t0 = time.perf_counter()
        r = filt(pos, v, u_des)
        times[k] = time.perf_counter() - t0
        modified += int(r.modified.any())
        active += r.active_constraints
        z = d.step(z, r.u_ne_mps)
    return {
        "n": n,
        "p50_us": round(float(np.percentile(times, 50)) * 1e6, 1),
        "p99_us": round(float(np.percentile(times, 99)) * 1e6, 1),
        "max_us": round(float(times.max()) * 1e6, 1),
        "ticks_modified": modified,
        "mean_active_rows": round(active / ticks, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--ticks", type=int, default=400)
    args = parser.parse_args()
    results = [dict(bench_case(n, args.ticks), case="encounters") for n in SIZES]
    results += [dict(bench_case(n, args.ticks, spacing=100.0), case="free") for n in SIZES]
    if args.json:
        print(json.dumps({"calls": results, "tick_s": DT}))
        return
    print(f"{'case':>10} {'n':>4} {'p50 us':>8} {'p99 us':>8} {'max us':>8} {'ticks modified':>15} {'rows':>6}")
    for r in results:
        print(
            f"{r['case']:>10} {r['n']:>4} {r['p50_us']:>8.1f} {r['p99_us']:>8.1f} {r['max_us']:>8.1f}"
            f" {r['ticks_modified']:>15} {r['mean_active_rows']:>6}"
        )


if __name__ == "__main__":
    main()
