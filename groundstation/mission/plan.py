"""The flight plan: a mission as the engine flies it, typed and frozen, built once at the boundary.

The faces (headless ``fly``, ``serve``, the lockstep simulator, the benchmarks) build it from the validated pydantic
:class:`~groundstation.mission.schema.Mission` with :func:`groundstation.mission.convert.flight_plan`; the engine
and the mission reference read only this. No defaults live here: every value comes from the schema (or, for the
control parameters, from ``core.ControlParams`` through it). Names and units are the schema's; positions are
(north, east) metres in the common NED frame, altitudes metres up above ``altitude_reference``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar, Literal

import numpy as np

from groundstation.core import ControlParams, GeodeticOrigin, Geofence, Obstacles, geodetic_to_ned
from groundstation.core.formation import Role
from groundstation.core.limits import landing_waves
from groundstation.core.vehicle_model import VehicleModel
from groundstation.core.velocity_law import VelocityGains, design_gains
from groundstation.errors import MissionError

PointNE = tuple[float, float]


@dataclass(frozen=True, slots=True)
class TakeoffStep:
    kind: ClassVar[str] = "takeoff"
    altitude_m: float | None  # None: the mission altitude


@dataclass(frozen=True, slots=True)
class FormationStep:
    kind: ClassVar[str] = "formation"
    shape: str
    spacing_m: float | None  # None: the mission spacing
    heading_deg: float | None  # None: keep the heading in force
    transition_s: float | None  # None: limits.transition_s
    wait: bool  # the change takes mission time (False: it is flown during the next goto)


@dataclass(frozen=True, slots=True)
class GotoStep:
    kind: ClassVar[str] = "goto"
    waypoints_ne_m: tuple[PointNE, ...]
    speed_mps: float
    corner_radius_m: float
    face_path: bool


@dataclass(frozen=True, slots=True)
class HoldStep:
    kind: ClassVar[str] = "hold"
    duration_s: float


@dataclass(frozen=True, slots=True)
class LandStep:
    kind: ClassVar[str] = "land"


@dataclass(frozen=True, slots=True)
class RtlStep:
    kind: ClassVar[str] = "rtl"


Step = TakeoffStep | FormationStep | GotoStep | HoldStep | LandStep | RtlStep
STEP_TYPES: dict[str, type] = {t.kind: t for t in (TakeoffStep, FormationStep, GotoStep, HoldStep, LandStep, RtlStep)}


@dataclass(frozen=True, slots=True)
class PlannedVehicle:
    system_id: int
    connection: str  # MAVSDK 4 spelling
    role: Role


@dataclass(frozen=True, slots=True)
class PlannedObstacle:
    """A vertical cylinder, placed by (north_m, east_m) or by (lat_deg, lon_deg) around the origin."""

    north_m: float | None
    east_m: float | None
    lat_deg: float | None
    lon_deg: float | None
    collision_radius_m: float
    influence_radius_m: float

    @property
    def local(self) -> bool:
        return self.north_m is not None and self.east_m is not None


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """The schema's ``limits`` but the station process's no-operator watch (see ``missions/README.md``): m/s,
    m/s^2, metres, seconds, percent."""

    max_speed_mps: float
    min_speed_mps: float
    max_accel_mps2: float
    min_separation_m: float
    estimate_margin_m: float
    separation_influence_m: float | None
    land_drift_m: float
    takeoff_drift_m: float
    obstacle_margin_m: float
    min_altitude_m: float
    max_altitude_m: float
    stale_after_s: float
    lost_after_s: float
    low_battery_pct: float
    transition_s: float
    settle_error_m: float
    settle_timeout_s: float
    land_after_failure_s: float | None


@dataclass(frozen=True, slots=True)
class VehicleResponse:
    """The schema's ``vehicle`` section: PX4's velocity loop gains, drag, lags (seconds), acceleration limit and
    the one-way link latency (seconds)."""

    vel_p_acc: float
    vel_i_acc: float
    vel_d_acc: float
    drag_per_s: float
    attitude_lag_s: float
    dead_time_s: float
    max_accel_mps2: float
    latency_s: float
    phase_margin_deg: float


@dataclass(frozen=True)
class FlightPlan:
    """Everything the engine needs of a mission. ``fence_polygon_ne`` / ``fence_radius_m``: the geofence as the
    operator's views draw it (``geofence``: as the core checks it, with the altitude band; None: no fence)."""

    name: str
    fleet: tuple[PlannedVehicle, ...]
    steps: tuple[Step, ...]
    altitude_m: float
    altitude_reference: Literal["home", "origin"]
    spacing_m: float
    rate_hz: float
    start_center_ne_m: PointNE
    origin: GeodeticOrigin | None  # None: the first vehicle's home
    control: ControlParams
    vehicle: VehicleResponse
    limits: SafetyLimits
    obstacles: tuple[PlannedObstacle, ...]
    geofence: Geofence | None
    fence_polygon_ne: tuple[PointNE, ...]
    fence_radius_m: float | None
    signing_key: bytes | None = field(repr=False)  # MAVLink 2 signing key of every link; None: unsigned

    @property
    def system_ids(self) -> tuple[int, ...]:
        return tuple(v.system_id for v in self.fleet)

    @property
    def takeoff_altitude_max_m(self) -> float:
        """The highest altitude (m, above ``altitude_reference``) a take-off of this plan climbs to (layer 0)."""
        steps = [st.altitude_m for st in self.steps if isinstance(st, TakeoffStep) and st.altitude_m is not None]
        return max([self.altitude_m, *steps])

    @property
    def leader_indices(self) -> tuple[int, ...]:
        """Slots (0-based fleet indices) of the leaders."""
        return tuple(i for i, v in enumerate(self.fleet) if v.role is Role.LEADER)

    @cached_property
    def vehicle_model(self) -> VehicleModel:
        """The station's model of the vehicles' velocity response (its latency is the round trip: command up,
        telemetry down)."""
        v = self.vehicle
        return VehicleModel(vel_p_acc=v.vel_p_acc, vel_i_acc=v.vel_i_acc, vel_d_acc=v.vel_d_acc,
                            drag_per_s=v.drag_per_s, attitude_lag_s=v.attitude_lag_s, dead_time_s=v.dead_time_s,
                            max_accel_mps2=v.max_accel_mps2, latency_s=2 * v.latency_s)  # fmt: skip

    @cached_property
    def gains(self) -> VelocityGains:
        """The live law's gains for the vehicle model (whose response includes the dead time and the link round
        trip; the loop adds half a tick); the feed-forward previews the dead time and the uplink latency."""
        v = self.vehicle
        return design_gains(
            self.vehicle_model.frequency_response,
            vel_p_acc=v.vel_p_acc, vel_i_acc=v.vel_i_acc, vel_d_acc=v.vel_d_acc, drag_per_s=v.drag_per_s,
            preview_s=v.dead_time_s + v.latency_s, loop_delay_s=0.5 / self.rate_hz, telemetry_delay_s=v.latency_s,
            phase_margin_deg=v.phase_margin_deg,
        )  # fmt: skip

    def obstacles_ne(self, origin: GeodeticOrigin | None = None) -> Obstacles:
        """The obstacles in the common frame; lat/lon ones are placed around ``origin`` (default: the plan's)."""
        return place_obstacles(self.obstacles, origin or self.origin)


def place_obstacles(obstacles: tuple[PlannedObstacle, ...], origin: GeodeticOrigin | None) -> Obstacles:
    """The obstacles in the common frame; lat/lon ones around ``origin`` (MissionError when there is none)."""
    centers = []
    for o in obstacles:
        if o.local:
            centers.append((o.north_m, o.east_m))
        else:
            if origin is None:
                raise MissionError("an obstacle in lat/lon needs an origin", field="origin",
                                   expected="origin: {lat_deg, lon_deg, alt_m}")
            centers.append(tuple(geodetic_to_ned(o.lat_deg, o.lon_deg, origin.alt_m, origin)[:2]))
    return Obstacles(
        np.array(centers, dtype=float).reshape(-1, 2),
        np.array([o.collision_radius_m for o in obstacles], dtype=float),
        np.array([o.influence_radius_m for o in obstacles], dtype=float),
    )


# a vehicle's reported altitude is within this of its true altitude (``../shared/px4-sitl``: two vehicles hovering at
# 2.54 m true reported 2.70 and 2.16 m; sim_stub's estimate model stays within ~1 m)
ALTITUDE_ERROR_M = 1.0
TAKEOFF_REACHED_M = 0.5  # a take-off is done this close below its altitude (PX4 holds once its take-off is done)
# a hovering vehicle's reported altitude strays this far from its target, either way (lockstep on the PX4-faithful
# emulator, 20 take-offs of 4 vehicles, 10 s of hover each: p99 0.42 m, worst 0.53 m)
ALTITUDE_HOLD_M = 0.75


def takeoff_clearance_m(limits: SafetyLimits) -> float:
    """Distance (m) two vehicles' homes need to take off to the same altitude: ``min_separation_m + 2
    takeoff_drift_m`` (PX4's AUTO.TAKEOFF and the hold after it, which the station cannot steer, carry each one up
    to ``takeoff_drift_m`` from its home by truth), and at least ``min_separation_m + estimate_margin_m``, the
    distance the safety filter keeps once the formation flies. With the estimate margin alone (3 m), 4 of 60 demos
    from a row 3 m apart came below the minimum separation by truth (worst 0.92 m, at the end of the climb), one
    of 40 from 3.5 m (1.42 m); from 4 m, none of 40 (worst 1.80 m). Closer vehicles take off to different
    altitudes (:func:`takeoff_layers`)."""
    return max(limits.min_separation_m + 2.0 * limits.takeoff_drift_m,
               limits.min_separation_m + limits.estimate_margin_m)


def vertical_clearance_m(limits: SafetyLimits) -> float:
    """Difference (m) of reported altitudes at which two vehicles are apart whatever their horizontal distance:
    ``min_separation_m`` plus both altitude errors (``ALTITUDE_ERROR_M`` each)."""
    return limits.min_separation_m + 2.0 * ALTITUDE_ERROR_M


def takeoff_layer_m(limits: SafetyLimits) -> float:
    """Height (m) between two take-off layers: :func:`vertical_clearance_m`, which the separation failsafes ask of
    the two vehicles' reported altitudes, plus each one's stray from its target while it hovers
    (``ALTITUDE_HOLD_M``). With the take-off's tolerance instead (0.5 m: layers 4 m apart), the reported gap of a
    pair 0.6 m apart horizontally fell to 3.50 m and the observed separation failsafe held the fleet (a row 2 m
    apart, 1 of 30 lockstep demos failed so)."""
    return vertical_clearance_m(limits) + 2.0 * ALTITUDE_HOLD_M


def takeoff_layers(positions_ne_m: np.ndarray, limits: SafetyLimits, tolerance_m: float = 0.0) -> np.ndarray:
    """(n,) take-off layer of each vehicle (0: the take-off altitude, k: ``k takeoff_layer_m`` above it) from its
    position on the ground (n, 2) NE metres: vehicles closer than :func:`takeoff_clearance_m` (less
    ``tolerance_m``, as :func:`start_problem`'s) are in different layers, as ``core.limits.landing_waves`` groups
    them (greedy in fleet order; an unknown position has a layer of its own). Higher layers take off first, so no
    climb passes a vehicle already up; once the formation flies, a vehicle leaves its layer when it is
    horizontally clear of every vehicle below (``engine.guidance``)."""
    pos = np.asarray(positions_ne_m, dtype=float).reshape(-1, 2)
    layers = np.zeros(len(pos), dtype=int)
    for k, wave in enumerate(landing_waves(pos, takeoff_clearance_m(limits) - tolerance_m)):
        layers[wave] = k
    return layers


def layers_problem(layers: np.ndarray, altitude_m: float, limits: SafetyLimits) -> str | None:
    """Why take-off ``layers`` (:func:`takeoff_layers`) above ``altitude_m`` cannot be flown (the top one above
    ``limits.max_altitude_m``), or None."""
    top = int(layers.max(initial=0))
    top_m = altitude_m + top * takeoff_layer_m(limits)
    if top_m <= limits.max_altitude_m:
        return None
    return (f"vehicles closer than {takeoff_clearance_m(limits):g} m (what a take-off to one altitude needs) take off "
            f"in {top + 1} layers {takeoff_layer_m(limits):g} m apart, up to {top_m:g} m: above "
            f"limits.max_altitude_m ({limits.max_altitude_m:g} m); move them apart or lower the altitude")


def start_problem(plan: FlightPlan, positions_ne_m: np.ndarray, obstacles: Obstacles,
                  tolerance_m: float = 0.0) -> str | None:
    """Why the fleet cannot take off from ``positions_ne_m`` (n, 2) NE metres (fleet order; NaN rows unknown):
    two vehicles closer than ``limits.min_separation_m``, take-off layers (:func:`takeoff_layers`) that would
    climb above ``limits.max_altitude_m``, or one vehicle within an obstacle's collision radius plus
    ``limits.obstacle_margin_m``; None when it can. ``check`` asks it of the emulator's layout, the station of the
    vehicles' real positions before it arms. ``tolerance_m``: measured positions (the station's) may fall short of
    the pair distance by this much (GPS scatter at rest)."""
    pos = np.asarray(positions_ne_m, dtype=float).reshape(-1, 2)
    ids, lim = plan.system_ids, plan.limits
    i, j = np.triu_indices(len(pos), 1)
    gaps = np.linalg.norm(pos[i] - pos[j], axis=1)
    close = np.flatnonzero(gaps < lim.min_separation_m - tolerance_m)
    if close.size:
        k = close[np.argmin(gaps[close])]
        return (f"vehicles {ids[i[k]]} and {ids[j[k]]} start {gaps[k]:.2f} m apart, closer than "
                f"limits.min_separation_m ({lim.min_separation_m:g} m); move them apart")
    problem = layers_problem(takeoff_layers(pos, lim, tolerance_m), plan.takeoff_altitude_max_m, lim)
    if problem is not None:
        return problem
    if len(obstacles.centers_ne_m):
        gap = np.linalg.norm(pos[:, None, :] - obstacles.centers_ne_m, axis=-1)
        inside = np.argwhere(gap < obstacles.collision_radius_m + plan.limits.obstacle_margin_m)
        if len(inside):
            v, m = inside[0]
            return f"vehicle {ids[v]} starts {gap[v, m]:.1f} m from obstacle {m} (within its collision radius " \
                   f"{obstacles.collision_radius_m[m]:g} m + limits.obstacle_margin_m)"
    return None
