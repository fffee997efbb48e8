"""Fixtures shared by the TUI tests: deterministic snapshots (fixed values, no clock, no engine)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from groundstation.engine.state import (
    Event,
    LinkStatus,
    LoopStatistics,
    Obstacle,
    Role,
    StationSnapshot,
    VehicleSnapshot,
)

ROLES = (Role.LEADER, Role.LEADER, Role.LEADER, Role.FOLLOWER)


def fleet_snapshot(vehicles: tuple[VehicleSnapshot, ...], **fields: Any) -> StationSnapshot:
    """A snapshot of ``vehicles``: a 5 m square heading north, not flying, unless ``fields`` say otherwise."""
    defaults: dict[str, Any] = {
        "time_s": 0.0,
        "formation": "square",
        "formation_active": False,
        "spacing_m": 5.0,
        "heading_deg": 0.0,
    }
    return StationSnapshot(vehicles=vehicles, **{**defaults, **fields})


@pytest.fixture
def make_snapshot() -> Callable[..., StationSnapshot]:
    return fleet_snapshot


@pytest.fixture
def not_connected() -> StationSnapshot:
    """Four mission vehicles, nothing heard yet."""
    return fleet_snapshot(tuple(VehicleSnapshot(system_id=i + 1, role=ROLES[i], slot=i) for i in range(4)))


@pytest.fixture
def in_formation() -> StationSnapshot:
    """Flying a square around an obstacle; vehicle 4's link is lost, vehicle 3's is stale."""
    slots = ((22.5, 7.5), (22.5, 12.5), (17.5, 12.5), (17.5, 7.5))
    links = (LinkStatus.OK, LinkStatus.OK, LinkStatus.STALE, LinkStatus.LOST)
    ages = (0.05, 0.08, 1.6, 7.2)
    vehicles = tuple(
        VehicleSnapshot(
            system_id=i + 1,
            role=ROLES[i],
            slot=i,
            link=links[i],
            link_age_s=ages[i],
            flight_mode="OFFBOARD",
            armed=True,
            landed_state="IN_AIR",
            in_air=True,
            health_ok=True,
            battery_pct=92.0 - i,
            gps_fix="FIX_3D",
            gps_satellites=12 - i,
            pos_ned_m=(slots[i][0] + 0.4, slots[i][1] - 0.3, -5.0),
            vel_ned_mps=(1.2, 0.8, 0.0),
            yaw_deg=33.7,
            altitude_m=5.0,
            slot_error_m=0.5,
            response_lag_s=0.9,
            setpoint_age_s=0.02,
            last_status_text="GPS glitch" if i == 3 else "",
        )
        for i in range(4)
    )
    events = (
        Event(1.0, "command", "connect: 4 vehicles connected"),
        Event(3.2, "command", "arm accepted", system_id=1),
        Event(9.5, "formation", "formation flight started: square 5 m"),
        Event(40.1, "link", "link stale", system_id=3, level="warning"),
        Event(44.0, "link", "link lost", system_id=4, level="error"),
    )
    return fleet_snapshot(
        vehicles,
        time_s=45.0,
        formation_active=True,
        slots_ned_m=slots,
        leader_path_ned_m=((0.0, 0.0), (20.0, 10.0), (40.0, 10.0), (60.0, 0.0)),
        obstacles=(Obstacle(35.0, 3.0, 2.0, 6.0),),
        geofence_ned_m=((-10.0, -20.0), (70.0, -20.0), (70.0, 30.0), (-10.0, 30.0)),
        min_separation_m=4.6,
        formation_error_m=0.5,
        mission_step="2/4 goto (40, 10)",
        mission_state="running",
        loop=LoopStatistics(
            rate_hz=20.0, ticks=900, lateness_p50_s=0.0008, lateness_p99_s=0.0031, lateness_max_s=0.006
        ),
        events=events,
    )
