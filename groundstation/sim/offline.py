"""Offline simulation of a mission with the pure core: 2-D double integrators (Zhang et al. 2024, Eqs. 13-15).

The leaders' reference is sampled once for every time step (``Reference.sample``, vectorised); each step then
runs ``core.ControlStep.advance`` (``control_accel`` + ``integrate``, prepared once per formation) for the whole
fleet (no per-vehicle Python loop). The vehicles start at ``simulation.initial_positions_ne_m`` when given, and
the first formation's slots are assigned from there (as the station does from the real positions); otherwise each
starts on its slot at mission time 0 (fleet order = slot order).

Metrics (``SimulationMetrics``): distances are horizontal, metres; "vehicle 1" is the first fleet entry.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.core import ControlParams, ControlStep, Obstacles
from groundstation.engine.state import Role
from groundstation.mission.convert import control_params, flight_plan, obstacles_ne
from groundstation.mission.reference import Reference, SlotAssignment
from groundstation.mission.schema import Mission


@dataclass(frozen=True)
class SimulationMetrics:
    """Summary figures of one run (``asdict`` gives the JSON of ``groundstation simulate --json``)."""

    duration_s: float  # simulated time
    steps: int  # integration steps
    compute_s: float  # CPU time of the integration loop (process time: what other processes take is not counted)
    min_separation_m: float  # smallest distance between two vehicles over the run
    min_obstacle_distance_m: list[float]  # per obstacle: smallest vehicle distance to its centre (axis)
    collisions: int  # (vehicle, obstacle) pairs that ever came inside the collision radius
    final_distance_from_1_m: list[float]  # per vehicle, in fleet order: distance to vehicle 1 at the end
    final_slot_error_m: float  # largest distance of a vehicle from its slot at the end
    time_to_target_s: float | None  # first time from which every vehicle stays within tolerance of its final slot
    follower_speed_mps: tuple[float, float]  # (min, max) follower speed after the first step


@dataclass(frozen=True)
class SimulationResult:
    """Time histories (T samples, n vehicles in fleet order) and the metrics."""

    t_s: np.ndarray  # (T,)
    pos_ne_m: np.ndarray  # (T, n, 2)
    vel_ne_mps: np.ndarray  # (T, n, 2)
    slots_ne_m: np.ndarray  # (T, n, 2) reference slots
    system_ids: tuple[int, ...]
    leader_mask: np.ndarray  # (n,) bool
    obstacles: Obstacles
    path_ne_m: np.ndarray  # (k, 2) planned path of the formation centre
    metrics: SimulationMetrics
    assignments: tuple[SlotAssignment, ...] = ()  # the reference's, one per formation in force (slots, stress)


def simulate(mission: Mission, *, rotation: bool = True) -> SimulationResult:
    """Run ``mission`` offline; ``rotation=False`` switches the rotational force off (zeta1 = 0)."""
    settings = mission.simulation
    given = settings.initial_positions_ne_m
    reference = Reference.from_plan(flight_plan(mission), start_positions_ne_m=None if given is None else np.asarray(given))
    duration = settings.duration_s or reference.duration_s + settings.settle_s
    dt = settings.dt_s
    t = np.arange(int(np.ceil(duration / dt - 1e-9)) + 1) * dt
    ref = reference.sample(t)
    params = control_params(mission, mass_kg=settings.mass_kg, **({} if rotation else {"zeta1": 0.0}))
    obstacles = obstacles_ne(mission)
    start = ref.slots_ne_m[0] if settings.initial_positions_ne_m is None else settings.initial_positions_ne_m
    pos = np.zeros_like(ref.slots_ne_m)
    vel = np.zeros_like(ref.slots_ne_m)
    pos[0] = np.asarray(start, dtype=float)
    began = time.process_time()
    _run(pos, vel, ref.slots_ne_m, ref.slots_vel_ne_mps, ref.formation_index, reference, obstacles, params, dt)
    compute_s = time.process_time() - began
    leaders = np.array([v.role is Role.LEADER for v in mission.fleet])
    metrics = _metrics(t, pos, vel, ref.slots_ne_m, leaders, obstacles, settings.target_tolerance_m, compute_s)
    return SimulationResult(t, pos, vel, ref.slots_ne_m, tuple(v.system_id for v in mission.fleet), leaders,
                            obstacles, reference.path_ne_m(), metrics, reference.assignments)


def _run(pos: np.ndarray, vel: np.ndarray, slots: np.ndarray, slots_vel: np.ndarray, formation_index: np.ndarray,
         reference: Reference, obstacles: Obstacles, params: ControlParams, dt: float) -> None:
    """Fill ``pos``/``vel`` (T, n, 2) from their first rows, one core control step per time step.

    Each formation's ``ControlStep`` is prepared once and runs its stretch of steps (``ControlStep.run``: per step
    ``advance`` = ``control_accel`` + ``integrate``)."""
    steps = [ControlStep(f, obstacles, params) for f in reference.formations]
    index = formation_index[:-1]
    starts = np.flatnonzero(np.diff(index, prepend=-1))  # first step of each run of one formation
    for a, b in zip(starts, [*starts[1:], len(index)], strict=True):
        steps[index[a]].run(pos[a : b + 1], vel[a : b + 1], slots[a:b], slots_vel[a:b], dt)


def _metrics(t: np.ndarray, pos: np.ndarray, vel: np.ndarray, slots: np.ndarray, leaders: np.ndarray,
             obstacles: Obstacles, tolerance_m: float, compute_s: float) -> SimulationMetrics:
    n = pos.shape[1]
    iu = np.triu_indices(n, 1)
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    pair = np.sqrt(np.einsum("tijk,tijk->tij", diff, diff))[:, iu[0], iu[1]]
    to_obstacle = np.linalg.norm(pos[:, :, None, :] - obstacles.centers_ne_m, axis=-1)  # (T, n, m)
    inside = (to_obstacle < obstacles.collision_radius_m).any(axis=0)  # (n, m)
    final_error = np.linalg.norm(pos - slots[-1], axis=-1).max(axis=1)  # (T,) from the final slots
    away = np.nonzero(final_error > tolerance_m)[0]
    arrived = None if len(away) and away[-1] == len(t) - 1 else float(t[away[-1] + 1] if len(away) else t[0])
    speed = np.linalg.norm(vel[1:, ~leaders], axis=-1)
    return SimulationMetrics(
        duration_s=float(t[-1]),
        steps=len(t) - 1,
        compute_s=round(compute_s, 4),
        min_separation_m=float(pair.min()) if pair.size else float("inf"),
        min_obstacle_distance_m=[float(x) for x in to_obstacle.min(axis=(0, 1))],
        collisions=int(inside.sum()),
        final_distance_from_1_m=[float(x) for x in np.linalg.norm(pos[-1] - pos[-1, 0], axis=-1)],
        final_slot_error_m=float(np.linalg.norm(pos[-1] - slots[-1], axis=-1).max()),
        time_to_target_s=arrived,
        follower_speed_mps=(float(speed.min()), float(speed.max())) if speed.size else (0.0, 0.0),
    )


def write_csv(result: SimulationResult, path: Path, every_s: float = 0.1) -> Path:
    """Write the states every ``every_s`` seconds (all steps if coarser): t_s, then per vehicle <id>_north_m,
    <id>_east_m, <id>_vn_mps, <id>_ve_mps, <id>_slot_north_m, <id>_slot_east_m."""
    dt = float(result.t_s[1] - result.t_s[0]) if len(result.t_s) > 1 else every_s
    rows = slice(None, None, max(1, round(every_s / dt)))
    blocks = [result.pos_ne_m, result.vel_ne_mps, result.slots_ne_m]
    per_vehicle = np.concatenate(blocks, axis=2)[rows]  # (T', n, 6)
    table = np.column_stack([result.t_s[rows], per_vehicle.reshape(per_vehicle.shape[0], -1)])
    names = ("north_m", "east_m", "vn_mps", "ve_mps", "slot_north_m", "slot_east_m")
    header = ",".join(["t_s", *(f"{sid}_{name}" for sid in result.system_ids for name in names)])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.3f")
    return path
