"""Semantic checks of a validated mission: what pydantic alone cannot see.

Fleet (unique ids and ports, leaders), step order (take off before moving), speeds and altitudes within the
limits, formations feasible for the fleet (``core.make_formation``'s own FormationError text), and the planned
path: every leader slot clear of the obstacles' collision radii (plus ``limits.obstacle_margin_m``) and every
slot inside the geofence, sampled along the reference.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from groundstation.core import inside_geofence
from groundstation.errors import FormationError, MissionError
from groundstation.link.urls import parse_connection
from groundstation.mission.convert import control_params, geofence, obstacles_ne
from groundstation.mission.reference import Reference
from groundstation.mission.schema import FormationStep, GotoStep, Mission, TakeoffStep

Loc = tuple[str | int, ...]


@dataclass(frozen=True)
class Issue:
    """One problem: where (a location in the file's tree), what, and what was expected."""

    loc: Loc
    message: str
    expected: str | None = None


def check_mission(mission: Mission) -> list[Issue]:
    """Every semantic problem of ``mission``; empty when it can fly."""
    issues = [*_fleet(mission), *_limits(mission), *_steps(mission), *_obstacles_placed(mission)]
    if issues:
        return issues
    try:
        control_params(mission)
    except FormationError as exc:
        return [Issue(("gains",), str(exc), "gains and limits the control core accepts")]
    try:
        reference = Reference.from_mission(mission)
    except FormationError as exc:
        return [Issue(_formation_loc(mission), str(exc), f"a formation {len(mission.fleet)} vehicles can fly")]
    except MissionError as exc:
        return [Issue(_parse_field(exc.field), exc.message, exc.expected)]
    return [*_path(mission, reference)]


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


def _path(mission: Mission, reference: Reference) -> Iterator[Issue]:
    """Sample the reference finely enough to see every obstacle and fence crossing; one issue per kind and step."""
    obstacles = obstacles_ne(mission)
    speed = max([s.speed_mps for s in mission.steps if isinstance(s, GotoStep)], default=1.0)
    finest = min([*obstacles.collision_radius_m, mission.spacing_m, 10.0])
    times = np.arange(0.0, reference.duration_s + 1e-9, max(0.05, min(1.0, finest / (4 * speed))))
    samples = reference.sample(times)
    leaders = np.array(mission.leader_indices)
    reported: set[tuple[str, int]] = set()
    if len(obstacles.centers_ne_m):
        gap = np.linalg.norm(samples.slots_ne_m[:, leaders, None, :] - obstacles.centers_ne_m, axis=-1)
        need = obstacles.collision_radius_m + mission.limits.obstacle_margin_m
        for k, slot, m in zip(*np.nonzero(gap < need), strict=True):
            step = int(samples.step_index[k])
            if ("obstacle", step) in reported:
                continue
            reported.add(("obstacle", step))
            vehicle = mission.fleet[leaders[slot]]
            yield Issue(_step_path_loc(mission, step),
                        f"leader {vehicle.system_id} passes {gap[k, slot, m]:.1f} m from obstacle {m} "
                        f"(at mission time {times[k]:.1f} s)",
                        f"at least {need[m]:g} m (collision radius + limits.obstacle_margin_m)")
    fence = geofence(mission)
    if fence is not None:
        down = np.full((*samples.slots_ne_m.shape[:2], 1), -mission.altitude_m)
        inside = inside_geofence(np.concatenate([samples.slots_ne_m, down], axis=-1), fence)
        for k, slot in zip(*np.nonzero(~inside), strict=True):
            step = int(samples.step_index[k])
            if ("fence", step) in reported:
                continue
            reported.add(("fence", step))
            yield Issue(_step_path_loc(mission, step),
                        f"the slot of vehicle {mission.fleet[slot].system_id} leaves the geofence "
                        f"(at mission time {times[k]:.1f} s)", "the whole path inside the geofence")


def _step_path_loc(mission: Mission, index: int) -> Loc:
    step = mission.steps[index]
    return ("steps", index, "goto", "waypoints_ne_m") if isinstance(step, GotoStep) else ("steps", index, step.kind)

