"""How far PX4's take-off carries a vehicle from its home by truth, before the station steers it: the emulator's
PX4 response (estimate errors on), the demo flown in lockstep, per vehicle the largest horizontal distance of the
true position from its home between the start and the formation's start (AUTO.TAKEOFF, then PX4's hold while the
station primes its setpoints and switches to OFFBOARD).

PX4 holds its *estimated* position there with a P loop (MPC_XY_P) over a velocity loop that flies the EKF's
velocity, so the EKF's slowly varying velocity error moves the truth by about that error / MPC_XY_P plus the
position error. ``limits.takeoff_drift_m`` (default 1.25 m) is this figure's p99; homes closer than
``min_separation_m + 2 takeoff_drift_m`` (``mission.plan.takeoff_clearance_m``) do not take off to one altitude
(``mission.plan.takeoff_layers``).

Usage: python bench/takeoff_drift.py [--seeds N] [--workers W] [--json]
Measured (50 seeds, 200 take-offs): p50 0.50 m, p95 1.03 m, p99 1.22 m, worst 1.37 m.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from groundstation.mission.loader import load_mission
from groundstation.sim.lockstep import run_lockstep

MISSION = ROOT / "missions" / "demo.yaml"


def drifts(seed: int) -> list[float]:
    """Per vehicle (m): the largest horizontal truth distance from its home until the formation started."""
    result = run_lockstep(load_mission(MISSION, flight=True), seed=seed, response="px4")
    started_s = next(e.time_s for e in result.events if e.text.startswith("formation_start"))
    ne = result.truth_pos_ned_m[:, :, :2]
    until = int(np.searchsorted(result.truth_t_s, started_s)) + 1
    return np.linalg.norm(ne[:until] - ne[0], axis=-1).max(axis=0).tolist()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args(argv)
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        values = np.array([d for per_seed in pool.map(drifts, range(args.seeds)) for d in per_seed])
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    report = {"take_offs": int(values.size), "p50_m": round(float(p50), 3), "p95_m": round(float(p95), 3),
              "p99_m": round(float(p99), 3), "max_m": round(float(values.max()), 3)}  # fmt: skip
    if args.json:
        print(json.dumps(report))
        return
    print(f"{report['take_offs']} take-offs (PX4 response, estimate errors on): drift from home by truth until the "
          f"formation starts p50 {p50:.2f} m, p95 {p95:.2f} m, p99 {p99:.2f} m, worst {values.max():.2f} m")


if __name__ == "__main__":
    main()
