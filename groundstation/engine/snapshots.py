"""The station's snapshot, built on demand from what one control tick saw (a :class:`TickFrame`).

Ticks only keep their frame (cheap: references to immutable telemetry and small arrays); the TUI (5-10 Hz) and
the headless progress (1 Hz) pay for the tuples of :class:`StationSnapshot`, not every tick at 50 Hz.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from groundstation.engine.state import LinkStatus, Obstacle, Role, StationSnapshot, VehicleSnapshot
from groundstation.link.types import VehicleTelemetry


@dataclass(frozen=True)
class TickFrame:
    """One tick's picture. Arrays in fleet order: ``slots_ne_m`` (N, 2), ``slot_error_m`` (N,) (None when no
    formation is flying)."""

    time_s: float
    telemetry: Mapping[int, VehicleTelemetry]
    links: tuple[LinkStatus, ...]
    setpoint_age_s: tuple[float | None, ...]
    slots_ne_m: np.ndarray
    slot_error_m: np.ndarray | None
    formation: str
    spacing_m: float
    heading_deg: float
    formation_active: bool
    min_separation_m: float | None
    response_lag_s: np.ndarray | None = None  # (N,) estimated velocity-response lag, NaN unknown
    formation_settled: bool = False  # mission running, settled after its last change, nothing being avoided
    reference_speed_mps: float = 0.0  # speed of the formation centre's reference


@dataclass(frozen=True)
class Scene:
    """What does not change from tick to tick: the fleet, the plan and the map."""

    ids: tuple[int, ...]
    leaders: frozenset[int]
    path_ne_m: tuple[tuple[float, float], ...]
    obstacles: tuple[Obstacle, ...]
    fence_polygon_ne_m: tuple[tuple[float, float], ...]
    fence_radius_m: float | None
    altitude_above_home: bool = False  # the mission's altitude_reference is each vehicle's home (else the origin)


def max_finite(values: np.ndarray) -> float | None:
    """Largest finite entry, None when there is none."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def build_snapshot(frame: TickFrame, scene: Scene) -> StationSnapshot:
    """The StationSnapshot of one tick (events, loop figures and mission progress are added by the station)."""
    vehicles = tuple(_vehicle(frame, scene, k, sid) for k, sid in enumerate(scene.ids))
    return StationSnapshot(
        time_s=frame.time_s,
        vehicles=vehicles,
        formation=frame.formation,
        formation_active=frame.formation_active,
        spacing_m=frame.spacing_m,
        heading_deg=frame.heading_deg,
        slots_ned_m=tuple((float(n), float(e)) for n, e in frame.slots_ne_m),
        leader_path_ned_m=scene.path_ne_m,
        obstacles=scene.obstacles,
        geofence_ned_m=scene.fence_polygon_ne_m,
        geofence_radius_m=scene.fence_radius_m,
        min_separation_m=frame.min_separation_m,
        formation_error_m=None if frame.slot_error_m is None else max_finite(frame.slot_error_m),
        formation_settled=frame.formation_settled,
        reference_speed_mps=frame.reference_speed_mps,
    )


def _vehicle(frame: TickFrame, scene: Scene, k: int, sid: int) -> VehicleSnapshot:
    role = Role.LEADER if sid in scene.leaders else Role.FOLLOWER
    t = frame.telemetry.get(sid)
    if t is None:
        return VehicleSnapshot(system_id=sid, role=role, slot=k)
    pos = None if t.pos_ned_m is None else tuple(float(x) for x in t.pos_ned_m)
    err = frame.slot_error_m[k] if frame.slot_error_m is not None else np.nan
    lag = frame.response_lag_s[k] if frame.response_lag_s is not None else np.nan
    return VehicleSnapshot(
        system_id=sid, role=role, slot=k, link=frame.links[k], link_age_s=t.link_age_s(frame.time_s),
        flight_mode=t.flight_mode, armed=t.armed, landed_state=t.landed_state, in_air=t.in_air,
        health_ok=t.health_ok, health_detail=t.health_detail, battery_pct=t.battery_pct, gps_fix=t.gps_fix,
        gps_satellites=t.gps_satellites, pos_ned_m=pos,
        vel_ned_mps=None if t.vel_ned_mps is None else tuple(float(x) for x in t.vel_ned_mps),
        yaw_deg=t.yaw_deg, altitude_m=t.height_m if scene.altitude_above_home else None if pos is None else -pos[2],
        slot_error_m=float(err) if np.isfinite(err) else None, setpoint_age_s=frame.setpoint_age_s[k],
        last_status_text=t.last_status_text, response_lag_s=float(lag) if np.isfinite(lag) else None,
    )  # fmt: skip
