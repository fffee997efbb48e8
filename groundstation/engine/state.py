"""Immutable snapshots of the fleet and the station, published by the engine and read by the TUI, CLI and log.

"Snapshots down, commands up": widgets and the headless runner only render these; they never mutate them.
All positions are in the **common local NED frame** (metres, north/east/down) around the station's shared
origin, never in a vehicle's own PX4 local frame.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from groundstation.core.formation import Role
from groundstation.events import Event

__all__ = [
    "RUNNING",
    "Event",
    "LinkStatus",
    "LoopStatistics",
    "MissionResult",
    "Obstacle",
    "Role",
    "StationSnapshot",
    "VehicleSnapshot",
]

RUNNING = ("running", "paused")  # mission states in which a mission run is under way


class LinkStatus(enum.Enum):
    """How fresh a vehicle's telemetry is."""

    NOT_CONNECTED = "not connected"
    OK = "ok"
    STALE = "stale"  # older than the stale threshold (default 1 s)
    LOST = "lost"  # older than the lost threshold, or heartbeat timed out


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """Latest known state of one vehicle. Units in field names; positions in the common NED frame."""

    system_id: int
    role: Role
    slot: int  # index of the vehicle in the formation (0-based), fixed by the mission's fleet order
    link: LinkStatus = LinkStatus.NOT_CONNECTED
    link_age_s: float = float("inf")  # time since the last position update
    flight_mode: str = "UNKNOWN"  # MAVSDK FlightMode name: HOLD, OFFBOARD, TAKEOFF, LAND, RETURN_TO_LAUNCH, ...
    armed: bool = False
    landed_state: str = "UNKNOWN"  # ON_GROUND, TAKING_OFF, IN_AIR, LANDING, UNKNOWN
    in_air: bool = False
    health_ok: bool = False  # global + local + home position ok and armable
    health_detail: str = ""  # what is not ok, empty when all ok
    battery_pct: float | None = None  # 0..100
    gps_fix: str = "NO_GPS"
    gps_satellites: int = 0
    pos_ned_m: tuple[float, float, float] | None = None  # common NED frame
    vel_ned_mps: tuple[float, float, float] | None = None
    yaw_deg: float | None = None
    altitude_m: float | None = None  # above the mission's altitude_reference: its own home, or the origin (= -down)
    slot_error_m: float | None = None  # horizontal distance to its formation slot, when flying in formation
    setpoint_age_s: float | None = None  # time since the loop last sent this vehicle a setpoint
    response_lag_s: float | None = None  # estimated first-order lag of its velocity response (None: too little data)
    last_status_text: str = ""


@dataclass(frozen=True, slots=True)
class LoopStatistics:
    """Fixed-rate control loop figures (seconds unless named otherwise)."""

    rate_hz: float = 0.0
    ticks: int = 0
    overruns: int = 0  # ticks whose deadline passed before the previous tick finished
    lateness_p50_s: float = 0.0
    lateness_p99_s: float = 0.0
    lateness_max_s: float = 0.0
    compute_p50_s: float = 0.0
    compute_max_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Obstacle:
    """Vertical cylinder in the common NED frame."""

    north_m: float
    east_m: float
    collision_radius_m: float
    influence_radius_m: float


@dataclass(frozen=True, slots=True)
class MissionResult:
    """How a mission run ended (``Station.wait_mission``)."""

    ok: bool  # every step done
    state: str  # "done", "incomplete" (all steps, but a vehicle left the formation), "aborted", "failed"
    reason: str = ""  # why it ended ("all steps done", "vehicle 1 lost", ...)
    duration_s: float = 0.0
    steps_done: int = 0
    steps_total: int = 0
    min_separation_m: float | None = None  # smallest horizontal distance seen while flying in formation
    max_formation_error_m: float | None = None  # largest max-slot-error seen after the first formation settled


@dataclass(frozen=True, slots=True)
class StationSnapshot:
    """Everything the operator's views need, in one consistent picture."""

    time_s: float
    vehicles: tuple[VehicleSnapshot, ...]
    formation: str  # "square", "triangle", "line"
    formation_active: bool  # the control loop is streaming formation setpoints
    spacing_m: float
    heading_deg: float
    slots_ned_m: tuple[tuple[float, float], ...] = ()  # current target (north, east) of every slot
    leader_path_ned_m: tuple[tuple[float, float], ...] = ()  # planned path of the formation centre
    obstacles: tuple[Obstacle, ...] = ()
    geofence_ned_m: tuple[tuple[float, float], ...] = ()  # polygon vertices (north, east); empty = none
    geofence_radius_m: float | None = None  # circle around the origin, when the fence is a circle
    min_separation_m: float | None = None  # smallest horizontal distance between two vehicles now
    formation_error_m: float | None = None  # max slot error over the fleet
    formation_settled: bool = False  # a mission runs, its formation settled after the last change, nothing avoided
    reference_speed_mps: float = 0.0  # speed of the formation centre's reference, m/s
    mission_step: str = ""  # human text of the current mission step, "" when no mission runs
    mission_state: str = "idle"  # "idle", "running", "paused", "done", "incomplete", "aborted", "failed"
    loop: LoopStatistics = field(default_factory=LoopStatistics)
    events: tuple[Event, ...] = ()  # the most recent events, oldest first
