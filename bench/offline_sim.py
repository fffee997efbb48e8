"""Offline simulation cost: the paper run (missions/paper-6uav.yaml, ~444 s at dt = 0.01 s) and the reference.

Usage: python bench/offline_sim.py [--json] [--repeats N] [--mission PATH]
Prints the median CPU time of the integration loop (target: well under 1.5 s for the paper run), and the median
wall time of sampling the reference for every step and of one ``Reference.at`` call (what the live loop pays per
tick), and the run's metrics.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path

import numpy as np

from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from groundstation.mission.reference import Reference
from groundstation.sim import simulate

PAPER = Path(__file__).parents[1] / "missions" / "paper-6uav.yaml"


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--mission", type=Path, default=PAPER)
    args = parser.parse_args()
    mission = load_mission(args.mission)
    reference = Reference.from_plan(flight_plan(mission))
    times = np.arange(int(reference.duration_s / mission.simulation.dt_s) + 1) * mission.simulation.dt_s
    runs = [simulate(mission) for _ in range(args.repeats)]
    figures = {
        "mission": mission.name,
        "steps": runs[0].metrics.steps,
        "loop_s": statistics.median(r.metrics.compute_s for r in runs),
        "reference_sample_s": _median_s(lambda: reference.sample(times), args.repeats),
        "reference_at_us": _median_s(lambda: [reference.at(100.0) for _ in range(1000)], args.repeats) * 1e3,
        "metrics": dataclasses.asdict(runs[0].metrics),
    }
    if args.json:
        print(json.dumps(figures))
        return
    print(f"{figures['mission']}: {figures['steps']} steps, integration loop {figures['loop_s']:.2f} s CPU (median of "
          f"{args.repeats}), reference for every step {figures['reference_sample_s'] * 1e3:.0f} ms, "
          f"Reference.at {figures['reference_at_us']:.0f} us")
    for key, value in figures["metrics"].items():
        print(f"  {key}: {value}")


if __name__ == "__main__":
    main()
