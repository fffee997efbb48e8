"""Semantic checks of a validated mission: what pydantic alone cannot see.

Fleet (unique ids and ports, leaders), step order (take off before moving), speeds and altitudes within the
limits, what PX4 flies (speed, acceleration, a designable position loop; not for ``offline_only`` missions),
formations feasible for the fleet (``core.make_formation``'s own FormationError text), the start positions (the
emulator's layout: apart, take-off layers under the ceiling and clear of the obstacles, ``start_problem``, which
the station also asks of the real positions before it arms), and the whole planned reference from those starts,
as ``fly`` builds it: slots apart through every change (but the assembly of vehicles in different take-off
layers), leader slots clear of the collision radii plus ``limits.obstacle_margin_m``, follower slots
outside them, every slot inside the geofence.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from groundstation.core import Obstacles, inside_geofence
from groundstation.core.assignment import segment_gaps
from groundstation.errors import FormationError, MissionError
from groundstation.link.urls import parse_connection
from groundstation.mission.convert import control_params, flight_plan, geofence, sim_start_ne_m
from groundstation.mission.plan import start_problem, takeoff_layers
from groundstation.mission.reference import Reference
from groundstation.mission.schema import (
    MAX_MISSION_S,
    PX4_MAX_SPEED_MPS,
    FormationStep,
    GotoStep,
    Mission,
    TakeoffStep,
)

Loc = tuple[str | int, ...]


@dataclass(frozen=True)
class Issue:
    """One problem: where (a location in the file's tree), what, and what was expected."""

    loc: Loc
    message: str
    expected: str | None = None


def check_mission(mission: Mission) -> list[Issue]:
    """Every semantic problem of ``mission``; empty when it can fly."""
    issues = [*_fleet(mission), *_limits(mission), *_flight(mission), *_steps(mission), *_obstacles_placed(mission)]
    if issues:
        return issues
    try:
        control_params(mission)
    except FormationError as exc:
        return [Issue(("gains",), str(exc), "gains and limits the control core accepts")]
    plan = flight_plan(mission)
    try:
        _ = plan.gains  # the design may fail for this vehicle model
    except FormationError as exc:
        return [Issue(("vehicle",), str(exc), "a vehicle model the position loop can be designed for")]
    obstacles = plan.obstacles_ne()
    starts = _start_layouts(mission)
    issues = [Issue(loc, problem, START_EXPECTED) for loc, positions in starts
              if (problem := start_problem(plan, positions, obstacles)) is not None]
    if issues:
        return issues
    first = starts[0][1] if starts else None
    try:
        reference = Reference.from_plan(plan, start_positions_ne_m=first)
    except FormationError as exc:
        return [Issue(_formation_loc(mission), str(exc), f"a formation {len(mission.fleet)} vehicles can fly")]
    except MissionError as exc:
        return [Issue(_parse_field(exc.field), exc.message, exc.expected)]
    if reference.duration_s > MAX_MISSION_S:
        return [Issue(("steps",), f"the mission lasts {reference.duration_s:.0f} s",
                      f"at most {MAX_MISSION_S:g} s (slower gotos and longer holds add up)")]
    layers = None if first is None else takeoff_layers(first, plan.limits)
    return [*_path(mission, reference, obstacles, first, layers)]


START_EXPECTED = ("start positions at least limits.min_separation_m apart, their take-off layers under "
                  "limits.max_altitude_m, and clear of every obstacle")


def _start_layouts(mission: Mission) -> list[tuple[Loc, np.ndarray]]:
    """The start positions to check, the first also the reference's: the emulator layout ``fly --sim`` uses
    (unless the mission is offline only), then ``simulation.initial_positions_ne_m`` where given."""
    layouts: list[tuple[Loc, np.ndarray]] = []
    if not mission.offline_only:
        key = "start_offsets_ne_m" if mission.sim.start_offsets_ne_m else "start_spacing_m"
        layouts.append((("sim", key), sim_start_ne_m(mission)))
    given = mission.simulation.initial_positions_ne_m
    if given is not None:
        layouts.append((("simulation", "initial_positions_ne_m"), np.array(given, dtype=float)))
    return layouts


def _flight(mission: Mission) -> Iterator[Issue]:
    """What PX4 can fly: skipped for an ``offline_only`` mission."""
    if mission.offline_only:
        return
    limits, vehicle = mission.limits, mission.vehicle
    if limits.max_speed_mps > PX4_MAX_SPEED_MPS:
        yield Issue(("limits", "max_speed_mps"), f"{limits.max_speed_mps:g} m/s is faster than PX4 flies",
                    f"at most {PX4_MAX_SPEED_MPS:g} m/s (MPC_XY_VEL_MAX), or offline_only: true")
    if limits.max_accel_mps2 > vehicle.max_accel_mps2:
        yield Issue(("limits", "max_accel_mps2"), f"{limits.max_accel_mps2:g} m/s^2 is more than the vehicle "
                    f"produces", f"at most vehicle.max_accel_mps2 = {vehicle.max_accel_mps2:g}, or offline_only: true")


def _fleet(mission: Mission) -> Iterator[Issue]:
    ids: dict[int, int] = {}
    endpoints: dict[str, tuple[int, str]] = {}
    for i, vehicle in enumerate(mission.fleet):
        if vehicle.system_id in ids:
            yield Issue(("fleet", i, "system_id"), f"system id {vehicle.system_id} is also fleet[{ids[vehicle.system_id]}]'s",
                        "a different system id per vehicle")
        ids.setdefault(vehicle.system_id, i)
        url = parse_connection(vehicle.connection)  # vehicles sharing a connection share a radio: same spelling
        endpoint = f"{url.kind} port {url.port}" if url.kind in ("udpin", "tcpin") else url.mavsdk_url
        first, spelling = endpoints.setdefault(endpoint, (i, url.mavsdk_url))
        if spelling != url.mavsdk_url:
            yield Issue(("fleet", i, "connection"), f"{endpoint} is also fleet[{first}]'s, as {spelling}",
                        "the same connection for vehicles sharing a port, else a different port")
    leaders = len(mission.leader_indices)
    if leaders < 3:
        yield Issue(("fleet",), f"{leaders} leader(s); a planar formation needs at least 3 that span the plane",
                    "role: leader on at least 3 vehicles")
    given = mission.simulation.initial_positions_ne_m
    if given is not None and len(given) != len(mission.fleet):
        yield Issue(("simulation", "initial_positions_ne_m"), f"{len(given)} positions for {len(mission.fleet)} "
                    "vehicles", "one (north_m, east_m) per fleet entry")
    offsets = mission.sim.start_offsets_ne_m
    if offsets is not None and len(offsets) != len(mission.fleet):
        yield Issue(("sim", "start_offsets_ne_m"), f"{len(offsets)} offsets for {len(mission.fleet)} vehicles",
                    "one (north_m, east_m) per fleet entry")


def _limits(mission: Mission) -> Iterator[Issue]:
    limits = mission.limits
    if limits.lost_after_s <= limits.stale_after_s:
        yield Issue(("limits", "lost_after_s"), f"{limits.lost_after_s:g} s is not after stale_after_s "
                    f"({limits.stale_after_s:g} s)", "lost_after_s > stale_after_s")
    if limits.max_altitude_m <= limits.min_altitude_m:
        yield Issue(("limits", "max_altitude_m"), f"{limits.max_altitude_m:g} m is not above min_altitude_m",
                    "max_altitude_m > min_altitude_m")
    if limits.min_speed_mps >= limits.max_speed_mps:
        yield Issue(("limits", "min_speed_mps"), f"{limits.min_speed_mps:g} m/s is not below max_speed_mps",
                    "min_speed_mps < max_speed_mps")
    if limits.separation_influence_m is not None and limits.separation_influence_m <= limits.min_separation_m:
        yield Issue(("limits", "separation_influence_m"), f"{limits.separation_influence_m:g} m is not beyond "
                    f"min_separation_m ({limits.min_separation_m:g} m)", "separation_influence_m > min_separation_m")
    yield from _altitude(("altitude_m",), mission.altitude_m, mission)


def _altitude(loc: Loc, altitude_m: float, mission: Mission) -> Iterator[Issue]:
    low, high = mission.limits.min_altitude_m, mission.limits.max_altitude_m
    if not low <= altitude_m <= high:
        yield Issue(loc, f"altitude {altitude_m:g} m is outside the limits", f"{low:g} to {high:g} m (limits)")


def _steps(mission: Mission) -> Iterator[Issue]:
    airborne = False
    for i, step in enumerate(mission.steps):
        loc: Loc = ("steps", i, step.kind)
        if isinstance(step, TakeoffStep):
            airborne = True
            if step.altitude_m is not None:
                yield from _altitude((*loc, "altitude_m"), step.altitude_m, mission)
        elif step.kind in ("land", "rtl"):
            airborne = False
        elif isinstance(step, GotoStep):
            if not airborne:
                yield Issue(loc, "goto while the fleet is on the ground", "a takeoff step before it")
            if step.speed_mps > mission.limits.max_speed_mps:
                yield Issue((*loc, "speed_mps"), f"{step.speed_mps:g} m/s exceeds the speed limit",
                            f"at most limits.max_speed_mps = {mission.limits.max_speed_mps:g}")


def _obstacles_placed(mission: Mission) -> Iterator[Issue]:
    if mission.origin is None:
        for i, obstacle in enumerate(mission.obstacles):
            if obstacle.lat_deg is not None:
                yield Issue(("obstacles", i, "lat_deg"), "an obstacle in lat/lon needs the mission origin",
                            "origin: {lat_deg, lon_deg, alt_m}, or north_m/east_m")


def _formation_loc(mission: Mission) -> Loc:
    """Where a formation failure is reported: the first formation step, else the fleet."""
    for i, step in enumerate(mission.steps):
        if isinstance(step, FormationStep):
            return ("steps", i, "formation", "shape")
    return ("fleet",)


def _parse_field(field: str | None) -> Loc:
    """``"steps[2].goto.corner_radius_m"`` -> ``("steps", 2, "goto", "corner_radius_m")``."""
    loc: list[str | int] = []
    for part in (field or "").replace("[", ".").replace("]", "").split("."):
        if part:
            loc.append(int(part) if part.isdigit() else part)
    return tuple(loc)


_CHUNK = 500  # samples of the reference checked at once (bounds the memory: T x n x obstacles, T x pairs)


def _path(mission: Mission, reference: Reference, obstacles: Obstacles, start_ne_m: np.ndarray | None,
          layers: np.ndarray | None) -> Iterator[Issue]:  # fmt: skip
    """Sample the reference finely enough to see every obstacle, fence and slot-slot crossing, from the start
    positions on (the slots move on straight lines between samples); one issue per kind and step. ``layers``: the
    start's take-off layers (vehicles in different ones assemble apart in altitude until horizontally clear,
    ``engine.guidance``)."""
    speed = max([s.speed_mps for s in mission.steps if isinstance(s, GotoStep)], default=1.0)
    finest = min([*obstacles.collision_radius_m, mission.spacing_m, mission.limits.min_separation_m, 10.0])
    dt = max(0.05, min(1.0, finest / (4 * speed)))
    times = np.arange(0.0, reference.duration_s + dt, dt)
    reported: set[tuple[str, int]] = set()
    previous = None if start_ne_m is None else np.asarray(start_ne_m, dtype=float)[None]
    first = _formation_loc(mission)[1]  # mission time 0: the fleet assembles into the first formation
    for begin in range(0, len(times), _CHUNK):
        chunk = times[begin:begin + _CHUNK]
        samples = reference.sample(chunk)
        steps = np.where(chunk > 0, samples.step_index, first)
        slots = samples.slots_ne_m
        for kind, hit, describe in [_obstacle_hits(mission, obstacles, slots), _fence_exits(mission, slots),
                                    _slot_conflicts(mission, slots, previous, layers if begin == 0 else None)]:
            for k in _first_per_step(hit, steps):
                if (kind, int(steps[k])) not in reported:
                    reported.add((kind, int(steps[k])))
                    yield Issue(_step_path_loc(mission, int(steps[k])), *describe(int(k), float(chunk[k])))
        previous = slots[-1:]


Finding = tuple[str, np.ndarray, Callable[[int, float], tuple[str, str]]]
"""(kind, (T,) bool: a problem at sample k, describe(k, mission time) -> (message, expected))."""


def _first_per_step(hit: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Indices of the first hit sample of each step."""
    k = np.flatnonzero(hit)
    return k[np.unique(steps[k], return_index=True)[1]]


def _obstacle_hits(mission: Mission, obstacles: Obstacles, slots: np.ndarray) -> Finding:
    """Slots within a collision radius (leaders: plus ``limits.obstacle_margin_m``)."""
    leader = np.zeros(len(mission.fleet), dtype=bool)
    leader[list(mission.leader_indices)] = True
    diff = slots[:, :, None, :] - obstacles.centers_ne_m
    gap2 = np.einsum("tnmk,tnmk->tnm", diff, diff)  # (T, n, m) squared distances
    need = obstacles.collision_radius_m + np.where(leader, mission.limits.obstacle_margin_m, 0.0)[:, None]
    short = need**2 - gap2

    def describe(k: int, t_s: float) -> tuple[str, str]:
        slot, m = np.unravel_index(np.argmax(short[k] / need**2), short[k].shape)
        who = "leader" if leader[slot] else "follower slot of"
        margin = " + limits.obstacle_margin_m" if leader[slot] else ""
        message = (f"{who} {mission.fleet[slot].system_id} passes {np.sqrt(gap2[k, slot, m]):.1f} m from obstacle "
                   f"{m} (at mission time {t_s:.1f} s)")
        return message, f"at least {need[slot, m]:g} m (collision radius{margin})"

    return "obstacle", (short > 0).any(axis=(1, 2)), describe


def _fence_exits(mission: Mission, slots: np.ndarray) -> Finding:
    fence = geofence(mission)
    if fence is None:
        return "fence", np.zeros(len(slots), dtype=bool), lambda k, t_s: ("", "")
    down = np.full((*slots.shape[:2], 1), -mission.altitude_m)
    outside = ~inside_geofence(np.concatenate([slots, down], axis=-1), fence)

    def describe(k: int, t_s: float) -> tuple[str, str]:
        vehicle = mission.fleet[int(np.argmax(outside[k]))]
        return (f"the slot of vehicle {vehicle.system_id} leaves the geofence (at mission time {t_s:.1f} s)",
                "the whole path inside the geofence")

    return "fence", outside.any(axis=1), describe


def _slot_conflicts(mission: Mission, slots: np.ndarray, previous: np.ndarray | None,
                    layers: np.ndarray | None = None) -> Finding:  # fmt: skip
    """Two slots closer than ``limits.min_separation_m + limits.estimate_margin_m`` (what the reference's changes
    keep: the vehicles' estimates stray from the truth) between sample k - 1 (``previous`` before the first: the
    start positions or the chunk before) and sample k, on straight lines. ``layers``: the start's take-off layers;
    the assembly (the first segment, from the start positions) of two vehicles in different layers is not a
    conflict."""
    i, j = np.triu_indices(slots.shape[1], 1)
    rel = slots[:, i] - slots[:, j]  # (T, P, 2)
    before = np.concatenate([rel[:1] if previous is None else previous[:, i] - previous[:, j], rel[:-1]])
    gaps = segment_gaps(before, rel - before)  # (T, P)
    if layers is not None:
        gaps[0] = np.where(layers[i] != layers[j], np.inf, gaps[0])
    need = mission.limits.min_separation_m + mission.limits.estimate_margin_m

    def describe(k: int, t_s: float) -> tuple[str, str]:
        p = int(np.argmin(gaps[k]))
        a, b = mission.fleet[i[p]].system_id, mission.fleet[j[p]].system_id
        when = ("on the way from their start positions to the first formation" if t_s == 0.0
                else f"by mission time {t_s:.1f} s")
        return (f"the slots of vehicles {a} and {b} come {gaps[k, p]:.2f} m apart ({when})",
                f"at least limits.min_separation_m + limits.estimate_margin_m = {need:g} m")

    return "separation", (gaps < need).any(axis=1), describe


def _step_path_loc(mission: Mission, index: int) -> Loc:
    step = mission.steps[index]
    return ("steps", index, "goto", "waypoints_ne_m") if isinstance(step, GotoStep) else ("steps", index, step.kind)

