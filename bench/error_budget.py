"""Where the demo's settled formation error comes from: the same lockstep flights with the emulator's PX4
estimate errors (sim_stub's model of the SITL data: EKF velocity and position minus SIH truth) switched off, with
the velocity error only (positions reported true), and in full; and the floor that the position-estimate error
alone sets for a station that tracked its believed positions perfectly.

Per mode and seed: settled formation error p95 by truth, moving at 2 m/s and hovering, and hovering as the station
believed it (``LockstepResult``: the largest of the vehicles' slot errors per sample). The floor: the p95 over
time of the largest of four vehicles' horizontal position-estimate errors, from the emulator's estimate model run
alone for an hour (the same draws as a flight, no vehicle).

The bench swaps the emulator's estimate model (``sim_stub.kinematics.estimate_model``) before each mode's
flights; nothing else changes.

    python bench/error_budget.py [--seeds N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.mission.loader import load_mission
from groundstation.sim.lockstep import run_lockstep
from sim_stub import kinematics

FULL = kinematics.estimate_model


def _none(enabled: list[bool]) -> kinematics.EstimateModel:
    return FULL([False] * len(enabled))


def _velocity_only(enabled: list[bool]) -> kinematics.EstimateModel:
    """The velocity error as measured; the position estimate pulled to the truth within ~1 ms."""
    model = FULL(enabled)
    return model._replace(pos_gain_per_s=model.pos_gain_per_s * 1000.0)


MODES: dict[str, Callable[[list[bool]], kinematics.EstimateModel]] = {
    "no estimate errors": _none, "velocity error only": _velocity_only, "full (default)": FULL}  # fmt: skip


def floor_p95_m(vehicles: int = 4, seconds: float = 3600.0, dt_s: float = 0.02, seed: int = 1) -> float:
    """p95 over time of the largest horizontal position-estimate error of ``vehicles`` flying vehicles."""
    model = FULL([True] * vehicles)
    state = kinematics.KinematicState.at_rest(np.zeros((vehicles, 3)), on_ground=False)
    rng = np.random.default_rng(seed)
    steps = int(seconds / dt_s)
    white = rng.standard_normal((steps, vehicles, 3))
    worst = np.empty(steps)
    for k in range(steps):
        state = kinematics.advance_estimate(state, model, dt_s, white[k])
        worst[k] = np.hypot(state.pos_err_m[:, 0], state.pos_err_m[:, 1]).max()
    return float(np.percentile(worst[int(60.0 / dt_s):], 95))  # after the first minute (the process settled)


def flights(seeds: int) -> dict[str, list[dict[str, Any]]]:
    mission = load_mission("missions/demo.yaml", flight=True)
    out: dict[str, list[dict[str, Any]]] = {}
    try:
        for name, model in MODES.items():
            kinematics.estimate_model = model
            runs = out[name] = []
            for seed in range(1, seeds + 1):
                r = run_lockstep(mission, seed=seed, response="px4")
                runs.append({"seed": seed, "done": r.ok, "moving_truth_m": r.settled_moving_p95_m,
                             "hover_truth_m": r.settled_hover_p95_m, "hover_believed_m": r.believed_hover_p95_m,
                             "min_separation_m": r.min_separation_m})  # fmt: skip
    finally:
        kinematics.estimate_model = FULL
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    report = {"floor_p95_m": round(floor_p95_m(), 3), "modes": flights(args.seeds)}
    if args.json:
        print(json.dumps(report))
        return
    print(f"floor (perfect tracking of the believed positions, 4 vehicles): p95 {report['floor_p95_m']:.2f} m")
    for name, runs in report["modes"].items():
        done = sum(r["done"] for r in runs)
        cols = ", ".join(
            f"{key[:-2].replace('_', ' ')} median {np.median([r[key] for r in runs]):.2f} m / worst "
            f"{max(r[key] for r in runs):.2f} m" for key in ("moving_truth_m", "hover_truth_m", "hover_believed_m"))
        print(f"{name:20s} {done}/{len(runs)} done; p95 {cols}")


if __name__ == "__main__":
    main()
