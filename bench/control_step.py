"""Median CPU time of one control step (acceleration + integration) per swarm size and obstacle count.

Three ways a caller pays for a step: the plain law ``control_accel`` + ``integrate`` (the source of truth, dense
over all pairs), a held ``ControlStep``'s ``advance`` (both in one call), and ``ControlStep.run`` over a whole
trajectory (the offline simulator's path), per step.

Usage: python bench/control_step.py [--json] [--repeats N]
Targets on a 2-core machine: ``advance`` < 25 us at n = 4 and < 400 us at n = 256 with 30 obstacles; the paper
scenario (n = 6, 3 obstacles, 43 000 steps) in < 1.5 s.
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
WAYS = ("plain", "advance", "run")


def bench_case(n: int, m: int, repeats: int, way: str, free: bool = False) -> float:
    """Median CPU seconds of one step for ``n`` vehicles among ``m`` obstacles: some vehicles inside the influence
    bands, or with ``free`` none (obstacles moved 100 km away: the common case in flight), the ``way`` of WAYS."""
    rng = np.random.default_rng(n * 100 + m)
    f = make_formation("triangle" if n == 6 else "square", n, 250.0)
    params = ControlParams.paper()
    slots = slot_positions_ne(f, [0.0, 0.0], 0.3)
    slot_vel = np.tile([45.0, 0.0], (n, 1))
    pos = slots + rng.normal(scale=30.0, size=(n, 2))
    vel = rng.normal(scale=10.0, size=(n, 2))
    span = np.ptp(slots, axis=0).max() + 500.0
    centers = rng.uniform(-span / 2, span / 2, (m, 2)) + (1e5 if free else 0.0)
    obstacles = Obstacles(centers, np.full(m, 100.0), np.full(m, 300.0))
    dt, batch = 0.01, 20
    step = ControlStep(f, obstacles, params)
    # run: the same state repeated along a fixed slot (a trajectory of ``batch`` steps per sample)
    traj_pos, traj_vel = np.repeat(pos[None], batch + 1, axis=0), np.repeat(vel[None], batch + 1, axis=0)
    traj_slots, traj_slot_vel = (
        np.repeat(slots[None], batch, axis=0),
        np.repeat(slot_vel[None], batch, axis=0),
    )
    samples = np.empty(max(repeats // batch, 5))
    for k in range(samples.size):
        t0 = time.thread_time()  # CPU time of this thread: other processes on the machine do not count
        if way == "run":
            step.run(traj_pos, traj_vel, traj_slots, traj_slot_vel, dt)
        elif way == "advance":
            for _ in range(batch):
                step.advance(pos, vel, slots, slot_vel, dt)
        else:
            for _ in range(batch):
                integrate(
                    pos, vel, control_accel(pos, vel, slots, slot_vel, f, obstacles, params), dt, params, f
                )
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
    results = []
    for n in SIZES:
        for m in OBSTACLE_COUNTS:
            row = {"n": n, "obstacles": m}
            for way in WAYS:
                row[f"{way}_us"] = round(bench_case(n, m, args.repeats, way) * 1e6, 2)
                row[f"{way}_free_us"] = round(bench_case(n, m, args.repeats, way, free=True) * 1e6, 2)
            results.append(row)
    paper = next(r for r in results if r["n"] == 6 and r["obstacles"] == 3)
    summary = {
        "steps": results,
        **{f"paper_scenario_43000_{way}_s": round(paper[f"{way}_us"] * 43000 / 1e6, 3) for way in WAYS},
        "numpy_call_us": round(numpy_call_cost() * 1e6, 3),
    }
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{'':15}" + "".join(f"{way:>22}" for way in WAYS))
    print(f"{'n':>5} {'obstacles':>9}" + f" {'in bands us':>12} {'free us':>8}" * len(WAYS))
    for r in results:
        cells = "".join(f" {r[f'{way}_us']:>12.1f} {r[f'{way}_free_us']:>8.1f}" for way in WAYS)
        print(f"{r['n']:>5} {r['obstacles']:>9}{cells}")
    per_way = ", ".join(f"{way} {summary[f'paper_scenario_43000_{way}_s']} s" for way in WAYS)
    print(f"paper scenario (n=6, 3 obstacles, 43000 steps, all in bands): {per_way}")
    print(f"one tiny numpy call on this machine: {summary['numpy_call_us']} us")


if __name__ == "__main__":
    main()
