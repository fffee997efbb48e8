"""A mission's settings as core objects (control parameters, obstacles and geofence in the common frame), and the
one conversion of a validated mission into the engine's :class:`~groundstation.mission.plan.FlightPlan`."""

from __future__ import annotations

import numpy as np

from groundstation.core import ControlParams, GeodeticOrigin, Geofence, Obstacles, geodetic_to_ned
from groundstation.mission import plan
from groundstation.mission.schema import Mission

SERVER_LIMITS = {"no_operator_after_s", "no_operator_action"}  # the station process's (``serve``), not the engine's


def geodetic_origin(mission: Mission) -> GeodeticOrigin | None:
    """The mission's origin, or None when it is to be the first vehicle's home."""
    o = mission.origin
    return None if o is None else GeodeticOrigin(o.lat_deg, o.lon_deg, o.alt_m)


def control_params(mission: Mission, mass_kg: float = 1.0, **overrides: float | str | bool) -> ControlParams:
    """``core.ControlParams`` from the mission's gains and limits; ``overrides`` replace fields (e.g. zeta1=0)."""
    g, lim = mission.gains, mission.limits
    fields = {
        "kp": g.kp, "kv": g.kv, "leader_kp": g.leader_kp, "leader_kv": g.leader_kv, "beta1": g.beta1,
        "zeta1": g.zeta1, "eta1": g.eta1, "rotation_rule": g.rotation_rule, "mass_kg": mass_kg,
        "v_min_mps": lim.min_speed_mps, "v_max_mps": lim.max_speed_mps, "leader_speed_mps": lim.max_speed_mps,
        "a_max_mps2": lim.max_accel_mps2, "separation_enabled": g.separation_gain > 0,
        "separation_min_m": lim.min_separation_m,
        "separation_influence_m": lim.separation_influence_m,  # None: core's default multiple of the minimum
        "separation_gain": g.separation_gain,
    }
    return ControlParams(**{**fields, **overrides})


def obstacles_ne(mission: Mission, origin: GeodeticOrigin | None = None) -> Obstacles:
    """The obstacles in the common frame; lat/lon ones are placed around ``origin`` (default: the mission's)."""
    return plan.place_obstacles(_obstacles(mission), origin or geodetic_origin(mission))


def sim_start_ne_m(mission: Mission) -> np.ndarray:
    """Where ``--sim`` and the lockstep simulator start the vehicles, (n, 2) NE metres in the mission frame: the
    emulator puts vehicle i at the ``sim`` home plus its layout offset (``start_offsets_ne_m``, else a row east
    ``start_spacing_m`` apart); without a mission origin the frame's origin is vehicle 0's home."""
    sim = mission.sim
    offsets = np.array(sim.start_offsets_ne_m or [(0.0, i * sim.start_spacing_m) for i in range(len(mission.fleet))],
                       dtype=float).reshape(-1, 2)
    origin = geodetic_origin(mission)
    if origin is None:
        return offsets - offsets[0]
    home = sim.home or mission.origin
    assert home is not None
    return offsets + geodetic_to_ned(home.lat_deg, home.lon_deg, home.alt_m, origin)[:2]


def geofence(mission: Mission) -> Geofence | None:
    """The mission's geofence with the altitude limits, or None."""
    f = mission.geofence
    if f is None:
        return None
    lim = mission.limits
    polygon = None if f.polygon_ned_m is None else np.asarray(f.polygon_ned_m, dtype=float)
    return Geofence(polygon_ne_m=polygon, radius_m=f.circle_radius_m, min_alt_m=lim.min_altitude_m,
                    max_alt_m=lim.max_altitude_m)



def flight_plan(mission: Mission) -> plan.FlightPlan:
    """The engine's frozen plan of a validated mission (built once, by the face that flies it)."""
    fence = mission.geofence
    return plan.FlightPlan(
        name=mission.name,
        fleet=tuple(plan.PlannedVehicle(v.system_id, v.connection, v.role) for v in mission.fleet),
        steps=tuple(_step(s) for s in mission.steps),
        altitude_m=mission.altitude_m, altitude_reference=mission.altitude_reference, spacing_m=mission.spacing_m,
        rate_hz=mission.rate_hz, start_center_ne_m=tuple(map(float, mission.start_center_ne_m)),
        origin=geodetic_origin(mission), control=control_params(mission),
        vehicle=plan.VehicleResponse(**mission.vehicle.model_dump()),
        limits=plan.SafetyLimits(**mission.limits.model_dump(exclude=SERVER_LIMITS)),
        obstacles=_obstacles(mission), geofence=geofence(mission),
        fence_polygon_ne=tuple(map(tuple, fence.polygon_ned_m)) if fence and fence.polygon_ned_m else (),
        fence_radius_m=fence.circle_radius_m if fence else None,
        signing_key=None if mission.signing is None else mission.signing.key_bytes(),
    )  # fmt: skip


def _obstacles(mission: Mission) -> tuple[plan.PlannedObstacle, ...]:
    return tuple(plan.PlannedObstacle(**o.model_dump()) for o in mission.obstacles)


def _step(step: object) -> plan.Step:
    """One schema step as the plan's (same fields; waypoints as tuples)."""
    fields = step.model_dump()  # type: ignore[attr-defined]
    if "waypoints_ne_m" in fields:
        fields["waypoints_ne_m"] = tuple(tuple(map(float, p)) for p in fields["waypoints_ne_m"])
    return plan.STEP_TYPES[step.kind](**fields)  # type: ignore[attr-defined]
