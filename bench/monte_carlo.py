"""Monte Carlo of the real station in lockstep with the emulator: random layouts, formation sequences, an obstacle,
per-vehicle response lags and packet loss; judged on the emulator's truth.

Per trial (all drawn from ``--seed`` and the trial number, so every trial is reproducible on its own):

- start layout: 4 vehicles anywhere in a 20 x 20 m field, at least 2 m apart (``MIN_GAP_M``; closer than 4 m: take-off layers; the emulator's
  layout and the mission's start: ``sim.start_offsets_ne_m``, ``start_center_ne_m`` = their centroid, explicit
  ``origin``);
- steps: takeoff, a first formation (square / triangle / line, heading 0-360 deg, spacing 4-8 m), 6 s to assemble
  from the layout, then 4 x (goto 8-14 m at 2 m/s, a formation change), hold 3 s, land;
- an obstacle (collision radius 1 m, influence 3 m) on one goto leg, off the leg's centre line by up to half the
  spacing, placed where ``check`` accepts it (leaders' planned slots clear of it) and clear of the start layout;
- per-vehicle response lag drawn from 0.25-1.5 s: with the emulator's "px4" response the lag knob is the velocity
  loop's P gain MPC_XY_VEL_P_ACC, calibrated here once (63 % rise time of the true velocity after a 1 m/s offboard
  velocity step, per gain) and interpolated; lags outside what the gains reach are clipped to the reachable range
  (reported). With ``--response fast`` (0.25 s first-order lag) the lags cannot be varied: reported as such;
- ``--loss`` % packet loss (default 10) on every link, both ways.

Missions are built as ``Mission`` objects (schema validation + the loader's ``check_mission``), never as YAML.
Prints: success rate, how many trials took off in altitude layers, separation breaches (truth under
``limits.min_separation_m``, horizontal unless a pair is that far apart in altitude) and obstacle collisions (truth
inside a collision radius), p50/p1 of each trial's minimum separation (and of the minimum while landing: a vehicle
of the pair in PX4's AUTO.LAND), the per-trial p95 of the settled formation
error (truth vs slots while the station reports the formation settled: mission running, settled after its last
change, no vehicle near an obstacle, no command changed by the safety filter) moving at 2 m/s and hovering (with
what the station believed in the hovering samples: the gap is PX4's position-estimate error), time per trial.

    python bench/monte_carlo.py [--trials N | --only K,K,...] [--seed S] [--json] [--workers W] [--loss PCT]
                                [--response px4|fast] [--end land|rtl]
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import math
import os
import re
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.distance import pdist

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink

from groundstation.mission.check import check_mission
from groundstation.mission.convert import flight_plan
from groundstation.mission.plan import takeoff_layers
from groundstation.mission.reference import Reference
from groundstation.mission.schema import Mission, ObstacleSpec
from groundstation.sim.lockstep import LockstepResult, run_lockstep
from sim_stub import PX4_HOME, SwarmConfig, SwarmEngine

FIELD_M = 20.0
SHAPES = ("square", "triangle", "line")
CHANGES = 4
LAG_RANGE_S = (0.25, 1.5)
LAG_KNOB = "MPC_XY_VEL_P_ACC"
CALIBRATION_GAINS = (0.8, 1.0, 1.4, 1.8, 2.5, 3.5, 5.0, 7.0, 10.0, 14.0)
MAX_DRAWS = 200

BASE: dict[str, Any] = {  # the demo's fleet, gains and limits (missions/demo.yaml)
    "name": "monte-carlo",
    "origin": {"lat_deg": PX4_HOME.lat_deg, "lon_deg": PX4_HOME.lon_deg, "alt_m": PX4_HOME.alt_m},
    "altitude_m": 5.0,
    "spacing_m": 5.0,
    "rate_hz": 20,
    "fleet": [{"system_id": i + 1, "connection": f"udpin://127.0.0.1:{14540 + i}",
               "role": "leader" if i < 3 else "follower"} for i in range(4)],
    "gains": {"kp": 2.0, "kv": 3.0, "leader_kp": 1.5, "leader_kv": 2.5, "rotation_rule": "clockwise"},
    "limits": {"max_speed_mps": 4, "max_accel_mps2": 3, "min_separation_m": 1.5, "transition_s": 6,
               "separation_influence_m": 3},
}  # fmt: skip
# start layouts at least 2 m apart, as the issue asks: vehicles closer than the take-off clearance
# (``takeoff_clearance_m``: min_separation_m + 2 takeoff_drift_m = 4 m) take off in layers (``takeoff_layers``):
# PX4's take-off holds each vehicle's *estimated* position and the truth drifts with the estimate error before the
# station steers anything (starts 2 m apart at one altitude breached at 1.47 m, seed 2 trial 25)
MIN_GAP_M = 2.0


# -- random missions -----------------------------------------------------------------------------------------

def random_layout(rng: np.random.Generator, n: int = 4) -> list[tuple[float, float]]:
    """n (north, east) points in the field, pairwise at least MIN_GAP_M apart (rejection sampling)."""
    while True:
        pts = rng.uniform(0.0, FIELD_M, size=(n, 2))
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(n, 1)]
        if gaps.min() >= MIN_GAP_M:
            return [(round(float(a), 3), round(float(b), 3)) for a, b in pts]


def _formation(rng: np.random.Generator) -> dict[str, Any]:
    return {"formation": {"shape": str(rng.choice(SHAPES)), "heading_deg": round(float(rng.uniform(0, 360)), 1),
                          "spacing_m": round(float(rng.uniform(4.0, 8.0)), 2)}}  # fmt: skip


def random_mission(rng: np.random.Generator, changes: int = CHANGES,
                   end: str = "land") -> tuple[Mission, list[tuple[float, float]]]:  # fmt: skip
    """A valid random mission (schema + check_mission) with ``changes`` goto + formation changes, ending in
    ``end`` (``land`` or ``rtl``: the same draws either way), and its start layout."""
    for _ in range(MAX_DRAWS):
        layout = random_layout(rng)
        centre = np.mean(layout, axis=0)
        steps: list[Any] = ["takeoff", _formation(rng), {"hold": 6}]
        legs = []
        here = centre
        for _ in range(changes):
            angle, length = rng.uniform(0, 2 * np.pi), rng.uniform(8.0, 14.0)
            there = here + length * np.array([np.cos(angle), np.sin(angle)])
            legs.append((here, there, len(steps)))
            steps += [{"goto": {"waypoints_ne_m": [[round(float(there[0]), 2), round(float(there[1]), 2)]],
                                "speed_mps": 2.0}}, _formation(rng)]  # fmt: skip
            here = there
        steps += [{"hold": 3}, end]
        data = {**BASE, "start_center_ne_m": [float(centre[0]), float(centre[1])], "steps": steps,
                "sim": {"start_offsets_ne_m": [list(p) for p in layout]}}
        try:
            bare = Mission.model_validate(data)
        except ValueError:
            continue
        if check_mission(bare):
            continue
        at = _obstacle_on_a_leg(rng, bare, legs, steps, np.asarray(layout))
        if at is None:
            continue
        mission = bare.model_copy(update={"obstacles": [ObstacleSpec(
            north_m=round(float(at[0]), 2), east_m=round(float(at[1]), 2), collision_radius_m=1.0,
            influence_radius_m=3.0)]})  # fmt: skip
        if not check_mission(mission):
            return mission, layout
    raise RuntimeError(f"no valid random mission in {MAX_DRAWS} draws")


def _obstacle_on_a_leg(rng: np.random.Generator, mission: Mission, legs: list[tuple[np.ndarray, np.ndarray, int]],
                       steps: list[Any], layout_ne_m: np.ndarray) -> np.ndarray | None:
    """A point on one goto leg (35-65 % along it, off its centre line by up to half the spacing) that the
    leaders' planned slots and the start layout (n, 2) clear by the collision radius + margin (what ``check``
    demands), or None."""
    reference = Reference.from_plan(flight_plan(mission))
    times = np.arange(0.0, reference.duration_s + 1e-9, 0.1)
    leaders = reference.sample(times).slots_ne_m[:, list(mission.leader_indices)].reshape(-1, 2)
    points_to_clear = np.vstack([leaders, layout_ne_m])
    need = 1.0 + mission.limits.obstacle_margin_m + 0.1
    for k in rng.permutation(len(legs)):
        a, b, index = legs[k]
        spacing = next(st["formation"]["spacing_m"] for st in reversed(steps[:index]) if isinstance(st, dict)
                       and "formation" in st)  # the formation flying this leg
        unit = (b - a) / np.linalg.norm(b - a)
        along = rng.uniform(0.35, 0.65, size=30)
        side = rng.uniform(-0.5, 0.5, size=30) * spacing
        points = a + (b - a) * along[:, None] + np.array([-unit[1], unit[0]]) * side[:, None]
        clear = np.linalg.norm(points_to_clear[None] - points[:, None], axis=-1).min(axis=1) >= need
        if clear.any():
            return points[np.flatnonzero(clear)[0]]
    return None


# -- response lags -------------------------------------------------------------------------------------------

class _ClockedEngine(SwarmEngine):
    """An emulator engine on a hand-driven clock (no sockets: replies are discarded)."""

    def __init__(self, config: SwarmConfig) -> None:
        self.t_s = 0.0
        super().__init__(config)

    def now_s(self) -> float:
        return self.t_s


def _command(engine: _ClockedEngine, command: int, *params: float) -> None:
    p = [*params, *([math.nan] * (7 - len(params)))]
    for v in engine.vehicles:
        v.handle(mavlink.MAVLink_command_long_message(v.system_id, 1, command, 0, *p), engine.t_s)


def _setpoint(engine: _ClockedEngine, north_mps: float) -> None:
    for v in engine.vehicles:
        v.handle(mavlink.MAVLink_set_position_target_local_ned_message(
            0, v.system_id, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, north_mps, 0, 0, 0, 0, 0, 0, 0), engine.t_s)


@functools.cache
def calibrate_lags(gains: tuple[float, ...] = CALIBRATION_GAINS, hz: float = 100.0) -> tuple[tuple[float, float], ...]:
    """(gain, lag s) for each MPC_XY_VEL_P_ACC: the 63 % rise time of the true north velocity after a 1 m/s
    offboard step from a hover, flown by the emulator's "px4" response without estimate errors (one engine, one
    vehicle per gain)."""
    # the loop's lag, not EKF noise
    config = SwarmConfig(count=len(gains), response="px4", seed=0, estimate_errors=False)
    engine = _ClockedEngine(config)
    for v, gain in zip(engine.vehicles, gains, strict=True):
        engine.set_param(v.system_id, LAG_KNOB, gain)
    dt = 1.0 / hz

    def run(seconds: float, north_mps: float | None = None) -> None:
        for _ in range(round(seconds * hz)):
            engine.t_s += dt
            if north_mps is not None and round(engine.t_s * hz) % max(1, int(hz / 20)) == 0:
                _setpoint(engine, north_mps)
            engine.tick(engine.t_s, dt)

    run(0.5)
    _command(engine, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    _command(engine, mavlink.MAV_CMD_NAV_TAKEOFF)
    run(5.0)
    run(0.5, 0.0)
    _command(engine, mavlink.MAV_CMD_DO_SET_MODE, 1.0 + 128.0, 6.0, 0.0)
    run(2.0, 0.0)
    start = engine.t_s
    lags: list[float | None] = [None] * len(gains)
    while engine.t_s - start < 6.0 and any(lag is None for lag in lags):
        run(dt, 1.0)
        for k, truth in enumerate(engine.truth(engine.t_s)):
            if lags[k] is None and truth.vel_ned_mps[0] >= 0.632:
                lags[k] = engine.t_s - start
    return tuple((g, lag) for g, lag in zip(gains, lags, strict=True) if lag is not None)


def lag_table(response: str) -> tuple[tuple[float, float], ...] | None:
    """The (gain, lag) calibration when the lags can be varied (the "px4" response), else None ("fast")."""
    return calibrate_lags() if response == "px4" else None


def response_plan(rng: np.random.Generator, n: int, response: str,
                  table: tuple[tuple[float, float], ...] | None) -> dict[str, Any]:  # fmt: skip
    """Per-vehicle lags drawn from LAG_RANGE_S and how they are flown (``table``: ``lag_table``)."""
    drawn = [float(x) for x in rng.uniform(*LAG_RANGE_S, size=n)]
    if table is None:
        return {"response": response, "vehicle_params": None, "lags_s": drawn,
                "flown_lags_s": None, "knob": "none (the fast response has no lag knob: lags not varied)"}
    by_lag: dict[float, float] = {}
    for gain, lag in table:  # by lag; the smallest gain reaching each lag
        by_lag[round(lag, 3)] = min(gain, by_lag.get(round(lag, 3), math.inf))
    table = tuple((gain, lag) for lag, gain in sorted(by_lag.items()))
    lags = np.array([lag for _, lag in table])
    log_gains = np.log([gain for gain, _ in table])
    flown = np.clip(drawn, lags[0], lags[-1])
    gains = np.exp(np.interp(flown, lags, log_gains))
    return {"response": "px4", "vehicle_params": {i + 1: {LAG_KNOB: round(float(g), 4)} for i, g in enumerate(gains)},
            "lags_s": drawn, "flown_lags_s": [round(float(x), 3) for x in flown],
            "knob": f"{LAG_KNOB} (calibrated lags {lags[0]:.2f}-{lags[-1]:.2f} s)"}  # fmt: skip


# -- trials --------------------------------------------------------------------------------------------------

def run_trial(trial: int, seed: int, loss_pct: float, response: str,
              table: tuple[tuple[float, float], ...] | None = None, changes: int = CHANGES,
              end: str = "land") -> dict[str, Any]:  # fmt: skip
    """One trial, reproducible from (seed, trial) (and the lag calibration ``table``)."""
    rng = np.random.default_rng([seed, trial])
    mission, layout = random_mission(rng, changes, end)
    plan = response_plan(rng, len(mission.fleet), response, table)
    began = time.perf_counter()
    result: LockstepResult = run_lockstep(
        mission, seed=seed * 100_003 + trial, layout_ne_m=layout, response=plan["response"],
        vehicle_params=plan["vehicle_params"], packet_loss_pct=loss_pct)  # fmt: skip
    wall_s = time.perf_counter() - began
    return {
        "trial": trial, "ok": result.ok, "state": result.mission.state, "reason": result.mission.reason,
        "failed_in": None if result.ok else _step_name(mission, result.mission.steps_done),
        "min_separation_m": result.min_separation_m, "limit_separation_m": mission.limits.min_separation_m,
        "min_landing_separation_m": result.min_landing_separation_m,
        "obstacle_clearance_m": result.min_obstacle_clearance_m,
        "settled_moving_p95_m": result.settled_moving_p95_m, "settled_hover_p95_m": result.settled_hover_p95_m,
        "believed_hover_p95_m": result.believed_hover_p95_m,
        "max_formation_error_m": result.max_formation_error_m, "landed_disarmed": result.landed_disarmed,
        "simulated_s": result.simulated_s, "wall_s": wall_s, "knob": plan["knob"], "lags_s": plan["lags_s"],
        "flown_lags_s": plan["flown_lags_s"],
        "takeoff_layers": int(takeoff_layers(np.asarray(layout), flight_plan(mission).limits).max() + 1),
        "start_min_gap_m": float(pdist(np.asarray(layout)).min()),
    }  # fmt: skip


def _step_name(mission: Mission, steps_done: int) -> str:
    """ "4 goto" for the step a mission stopped in (the first not done); "3 hold" after the first formation is the
    assembly from the start layout."""
    if steps_done >= len(mission.steps):
        return "after the last step"
    step = mission.steps[steps_done]
    return f"{steps_done + 1} {step.kind}" + (" (assembly)" if steps_done == 2 and step.kind == "hold" else "")


def _pct(values: list[float], q: float) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.percentile(finite, q)) if finite else None


def aggregate(trials: list[dict[str, Any]], wall_s: float, workers: int) -> dict[str, Any]:
    n = len(trials)
    seps = [t["min_separation_m"] for t in trials]
    def worst(key: str) -> float | None:
        values = [t[key] for t in trials if t[key] is not None]
        return max(values) if values else None

    reasons = collections.Counter(re.sub(r"\d+(\.\d+)?", "#", t["reason"]) for t in trials if not t["ok"])
    where = collections.Counter(t["failed_in"] for t in trials if not t["ok"])
    return {
        "trials": n, "success_rate": sum(t["ok"] for t in trials) / n if n else None,
        "separation_breaches": sum(t["min_separation_m"] < t["limit_separation_m"] for t in trials),
        "obstacle_collisions": sum(t["obstacle_clearance_m"] < 0.0 for t in trials),
        "min_separation_p50_m": _pct(seps, 50), "min_separation_p1_m": _pct(seps, 1),
        "min_separation_min_m": min(seps) if seps else None,
        "landing_separation_breaches": sum(t["min_landing_separation_m"] < t["limit_separation_m"] for t in trials),
        "min_landing_separation_p1_m": _pct([t["min_landing_separation_m"] for t in trials], 1),
        "min_landing_separation_min_m": min((t["min_landing_separation_m"] for t in trials), default=None),
        "settled_moving_p95_m_median": _pct([t["settled_moving_p95_m"] for t in trials], 50),
        "settled_moving_p95_m_worst": worst("settled_moving_p95_m"),
        "settled_hover_p95_m_median": _pct([t["settled_hover_p95_m"] for t in trials], 50),
        "believed_hover_p95_m_median": _pct([t["believed_hover_p95_m"] for t in trials], 50),
        "landed_disarmed": sum(t["landed_disarmed"] for t in trials),
        "layered_takeoffs": sum(t["takeoff_layers"] > 1 for t in trials),
        "start_min_gap_min_m": min((t["start_min_gap_m"] for t in trials), default=None),
        "trial_wall_s_mean": statistics.fmean(t["wall_s"] for t in trials) if n else None,
        "trial_simulated_s_mean": statistics.fmean(t["simulated_s"] for t in trials) if n else None,
        "wall_s_per_trial": wall_s / n if n else None, "workers": workers, "wall_s": wall_s,
        "lag_knob": trials[0]["knob"] if trials else None, "failures": dict(reasons.most_common(5)),
        "failed_in": dict(sorted(where.items(), key=lambda kv: -kv[1])),
    }  # fmt: skip


def run(trials: int | list[int], seed: int, *, loss_pct: float = 10.0, workers: int = 1, response: str = "px4",
        changes: int = CHANGES, end: str = "land") -> tuple[dict[str, Any], list[dict[str, Any]]]:  # fmt: skip
    """Run trials 0..``trials``-1 (or the trial numbers listed) over ``workers`` processes; (figures, rows)."""
    began = time.perf_counter()
    table = lag_table(response)
    numbers = range(trials) if isinstance(trials, int) else trials
    args = [(k, seed, loss_pct, response, table, changes, end) for k in numbers]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            rows = list(pool.map(run_trial, *zip(*args, strict=True)))
    else:
        rows = [run_trial(*a) for a in args]
    return aggregate(rows, time.perf_counter() - began, workers), rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--loss", type=float, default=10.0, help="packet loss on every link, both ways, %%")
    parser.add_argument("--response", choices=("px4", "fast"), default="px4")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--only", type=lambda text: [int(k) for k in text.split(",")], metavar="K,K,...",
                        help="run these trial numbers (of --seed) instead of 0..trials-1")
    parser.add_argument("--end", choices=("land", "rtl"), default="land",
                        help="the missions' last step (rtl: the formation returns over its take-off point first)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (figures and trials)")
    args = parser.parse_args(argv)
    figures, rows = run(args.only or args.trials, args.seed, loss_pct=args.loss, workers=args.workers,
                        response=args.response, end=args.end)  # fmt: skip
    if args.json:
        print(json.dumps({"figures": figures, "trials": rows}))
        return

    def m(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f} m"

    f = figures
    print(f"{f['trials']} trials (seed {args.seed}, {args.loss:g} % loss, lag knob: {f['lag_knob']})")
    print(f"  success rate {f['success_rate']:.0%}; landed and disarmed {f['landed_disarmed']}/{f['trials']}; "
          f"{f['layered_takeoffs']} took off in altitude layers (a start pair under the take-off clearance); "
          f"closest start pair {m(f['start_min_gap_min_m'])}")
    print(f"  separation breaches {f['separation_breaches']} (truth < limits.min_separation_m), obstacle "
          f"collisions {f['obstacle_collisions']} (truth inside a collision radius)")
    print(f"  min separation per trial: p50 {m(f['min_separation_p50_m'])}, p1 {m(f['min_separation_p1_m'])}, "
          f"worst {m(f['min_separation_min_m'])}")
    print(f"  min separation while landing (a vehicle of the pair in AUTO.LAND): breaches "
          f"{f['landing_separation_breaches']}, p1 {m(f['min_landing_separation_p1_m'])}, "
          f"worst {m(f['min_landing_separation_min_m'])}")
    print(f"  settled formation error p95 (truth, per trial): moving at 2 m/s median "
          f"{m(f['settled_moving_p95_m_median'])}, worst {m(f['settled_moving_p95_m_worst'])}; hovering median "
          f"{m(f['settled_hover_p95_m_median'])} (as the station believed it: {m(f['believed_hover_p95_m_median'])})")
    print(f"  {f['wall_s_per_trial']:.2f} s per trial ({f['workers']} workers; one trial: "
          f"{f['trial_simulated_s_mean']:.0f} s simulated in {f['trial_wall_s_mean']:.2f} s)")
    for reason, count in f["failures"].items():
        print(f"  failed x{count}: {reason}")
    if f["failed_in"]:
        print("  failed in step: " + ", ".join(f"{step} x{count}" for step, count in f["failed_in"].items()))


if __name__ == "__main__":
    main()
