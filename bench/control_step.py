"""Median CPU time of one control step (control_accel + integrate) per swarm size and obstacle count.

Two ways a caller pays for a step: the functions ``control_accel`` + ``integrate`` (the live station's path: they
find the prepared ``ControlStep`` of the (formation, obstacles, params) they are given by identity), and a held
``ControlStep``'s ``advance`` (the offline simulator's path: both in one call).

Usage: python bench/control_step.py [--json] [--repeats N]
Targets on a 2-core machine: < 25 us at n = 4 and < 400 us at n = 256 with 30 obstacles; the paper scenario
(n = 6, 3 obstacles, 43 000 steps) in < 1.5 s.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from groundstation.core import (
    ControlParams,
    ControlStep,
    Obstacles,
    control_accel,
    integrate,
    make_formation,
    slot_positions_ne,
)

SIZES = (4, 6, 16, 64, 256)
OBSTACLE_COUNTS = (3, 30)


def _formation(n: int):
    return make_formation("triangle" if n == 6 else "square", n, 250.0)


def bench_case(n: int, m: int, repeats: int, free: bool = False, held: bool = False) -> float:
    """Median CPU seconds of one step for ``n`` vehicles among ``m`` obstacles: some vehicles inside the influence
    bands, or with ``free`` none (obstacles moved 100 km away: the common case in flight). ``held``: a
    ``ControlStep.advance`` call instead of ``control_accel`` + ``integrate``."""
    rng = np.random.default_rng(n * 100 + m)
    f = _formation(n)
    params = ControlParams.paper()
    slots = slot_positions_ne(f, [0.0, 0.0], 0.3)
    slot_vel = np.tile([45.0, 0.0], (n, 1))
    pos = slots + rng.normal(scale=30.0, size=(n, 2))
    vel = rng.normal(scale=10.0, size=(n, 2))
    span = np.ptp(slots, axis=0).max() + 500.0
    centers = rng.uniform(-span / 2, span / 2, (m, 2)) + (1e5 if free else 0.0)
    obstacles = Obstacles(centers, np.full(m, 100.0), np.full(m, 300.0))
    dt = 0.01
    batch = 20
    samples = np.empty(max(repeats // batch, 5))
    advance = ControlStep(f, obstacles, params).advance
    for k in range(samples.size):
        t0 = time.thread_time()  # CPU time of this thread: other processes on the machine do not count
        if held:
            for _ in range(batch):
                advance(pos, vel, slots, slot_vel, dt)
        else:
            for _ in range(batch):
                acc = control_accel(pos, vel, slots, slot_vel, f, obstacles, params)
                integrate(pos, vel, acc, dt, params, f)
        samples[k] = (time.thread_time() - t0) / batch
    return float(np.median(samples))


def numpy_call_cost(repeats: int = 20000) -> float:
    """Median CPU seconds of one tiny numpy call (``np.abs`` of 4 complex numbers): the machine's unit of cost."""
    z = np.ones(4, dtype=complex)
    samples = np.empty(20)
    for k in range(samples.size):
        t0 = time.thread_time()
        for _ in range(repeats // 20):
            np.abs(z)
        samples[k] = (time.thread_time() - t0) / (repeats // 20)
    return float(np.median(samples))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=2000)
    args = parser.parse_args()
    results = [
        {
            "n": n,
            "obstacles": m,
            "median_us": round(bench_case(n, m, args.repeats) * 1e6, 2),
            "free_median_us": round(bench_case(n, m, args.repeats, free=True) * 1e6, 2),
            "advance_median_us": round(bench_case(n, m, args.repeats, held=True) * 1e6, 2),
            "advance_free_median_us": round(bench_case(n, m, args.repeats, free=True, held=True) * 1e6, 2),
        }
        for n in SIZES
        for m in OBSTACLE_COUNTS
    ]
    paper = next(r for r in results if r["n"] == 6 and r["obstacles"] == 3)
    summary = {
        "steps": results,
        "paper_scenario_43000_steps_s": round(paper["median_us"] * 43000 / 1e6, 3),
        "paper_scenario_43000_advance_steps_s": round(paper["advance_median_us"] * 43000 / 1e6, 3),
        "numpy_call_us": round(numpy_call_cost() * 1e6, 3),
    }
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{'':15} {'control_accel + integrate':>25} {'ControlStep.advance':>22}")
    print(f"{'n':>5} {'obstacles':>9} {'in bands us':>12} {'free us':>8} {'in bands us':>12} {'free us':>8}")
    for r in results:
        print(
            f"{r['n']:>5} {r['obstacles']:>9} {r['median_us']:>12.1f} {r['free_median_us']:>8.1f}"
            f" {r['advance_median_us']:>12.1f} {r['advance_free_median_us']:>8.1f}"
        )
    print(
        f"paper scenario (n=6, 3 obstacles, 43000 steps, all in bands): {summary['paper_scenario_43000_steps_s']} s"
        f" (advance: {summary['paper_scenario_43000_advance_steps_s']} s)"
    )
    print(f"one tiny numpy call on this machine: {summary['numpy_call_us']} us")


if __name__ == "__main__":
    main()
