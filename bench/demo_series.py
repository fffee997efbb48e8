"""The demo flown N times in real time through the real MAVSDK client against the PX4-faithful emulator, judged on
the emulator's truth (issue 8's "10 runs in real time" target).

Per run: mission result, truth minimum separation (flying vehicles, horizontal, m), truth minimum clearance to an
obstacle's collision radius (m), and the settled formation error p95 (m; truth vs slots, and what the station
believed) moving at 2 m/s and hovering, with the samples and rules of ``tests/flight/test_demo.py``.

    python bench/demo_series.py [--runs N] [--mission demo.yaml] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.flight.harness import Flight, mission
from tests.flight.test_demo import settled_p95


async def one_run(name: str, seed: int) -> dict[str, object]:
    plan = mission(name)
    started = time.monotonic()
    async with Flight(plan, seed=seed) as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
    figures = {f"p95_{'moving' if moving else 'hover'}_{'believed' if believed else 'truth'}_m":
               round(settled_p95(flight.samples, moving, believed), 3)
               for moving in (True, False) for believed in (False, True)}  # fmt: skip
    return {"seed": seed, "done": result.ok and result.steps_done == len(plan.steps), "state": result.state,
            "min_separation_truth_m": round(flight.min_pair_distance_m(), 3),
            "min_obstacle_clearance_truth_m": round(flight.min_obstacle_clearance_m(), 3),
            **figures, "wall_s": round(time.monotonic() - started, 1)}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--mission", default="demo.yaml")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    runs = []
    for k in range(args.runs):
        runs.append(asyncio.run(one_run(args.mission, seed=k + 1)))
        if not args.json:
            print(json.dumps(runs[-1]), flush=True)
    summary = {"runs": len(runs), "done": sum(bool(r["done"]) for r in runs),
               "min_separation_truth_m": min(r["min_separation_truth_m"] for r in runs),
               **{key: max(r[key] for r in runs) for key in runs[0] if key.startswith("p95_")}}  # fmt: skip
    print(json.dumps({"summary": summary, "runs": runs} if args.json else {"summary (worst of runs)": summary}))


if __name__ == "__main__":
    main()
