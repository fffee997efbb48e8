"""Failsafe decisions over one tick's telemetry, with time passed in: a minute of rules in milliseconds.

The telemetry records are plain VehicleTelemetry values (what the link hands the station every tick)."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.failsafe import FailsafeMonitor
from groundstation.link.telemetry import VehicleTelemetry
from groundstation.mission.loader import load_mission
from groundstation.state import LinkStatus
from tests.flight.harness import MISSIONS

IDS = [1, 2, 3, 4]
LEADERS = {1, 2, 3}


def tel(sid: int, *, at_s: float, connected: bool = True, battery: float = 90.0, in_air: bool = True):
    return VehicleTelemetry(
        system_id=sid, connected=connected, pos_ned_m=np.zeros(3), vel_ned_mps=np.zeros(3), yaw_deg=0.0,
        position_time_s=at_s, armed=True, flight_mode="OFFBOARD", landed_state="IN_AIR", in_air=in_air,
        health_ok=True, health_detail="", battery_pct=battery, gps_fix="FIX_3D", gps_satellites=10, home=None,
        last_status_text="",
    )  # fmt: skip


@pytest.fixture
def monitor() -> FailsafeMonitor:
    return FailsafeMonitor(load_mission(MISSIONS / "geofence-corridor.yaml"), IDS, LEADERS)


SQUARE = np.array([[0, 0, -5], [0, 5, -5], [-5, 0, -5], [-5, 5, -5]], dtype=float)


def tick(monitor: FailsafeMonitor, now: float, ages: dict[int, float] | None = None, pos=SQUARE):
    """One tick where vehicle i's last position is ``ages[i]`` seconds old (default 50 ms)."""
    ages = ages or {}
    telemetry = {i: tel(i, at_s=now - ages.get(i, 0.05)) for i in IDS}
    return monitor.update(now, telemetry, pos, set(IDS), True)


def test_a_stale_follower_is_dropped_and_held_when_it_comes_back(monitor) -> None:
    assert tick(monitor, 10.0) == []
    (drop,) = tick(monitor, 11.2, {4: 1.2})
    assert drop.kind == "drop" and drop.system_id == 4 and "the others go on" in drop.text
    assert monitor.status(4) is LinkStatus.STALE
    assert [a.kind for a in tick(monitor, 14.0, {4: 4.0})] == ["note"]  # now lost: reported, nothing more
    assert monitor.status(4) is LinkStatus.LOST
    (back,) = tick(monitor, 15.0)
    assert back.kind == "hold_vehicle" and back.system_id == 4


def test_a_stale_leader_holds_everyone(monitor) -> None:
    tick(monitor, 10.0)
    (action,) = tick(monitor, 11.5, {2: 1.5})
    assert action.kind == "hold_all" and "leader lost" in action.text


def test_missed_heartbeats_with_positions_flowing_are_not_a_loss(monitor) -> None:
    tick(monitor, 10.0)
    telemetry = {i: tel(i, at_s=10.55, connected=i != 3) for i in IDS}
    assert monitor.update(10.6, telemetry, SQUARE, set(IDS), True) == []
    assert monitor.status(3) is LinkStatus.OK


def test_low_battery_lands_that_vehicle_once(monitor) -> None:
    telemetry = {i: tel(i, at_s=9.95, battery=15.0 if i == 4 else 80.0) for i in IDS}
    (land,) = monitor.update(10.0, telemetry, SQUARE, set(IDS), True)
    assert land.kind == "land_vehicle" and land.system_id == 4 and "battery 15 %" in land.text
    assert monitor.update(10.1, telemetry, SQUARE, set(IDS), True) == []


def test_two_followers_too_close_stop_as_a_pair_and_a_leader_stops_all(monitor) -> None:
    close = SQUARE.copy()
    close[3] = [-5.0, 1.0, -5.0]  # 1 m from vehicle 3 (a leader) and far from the others
    (action,) = tick(monitor, 10.0, pos=close)
    assert action.kind == "hold_all" and "vehicles 3 and 4 1.00 m apart" in action.text
    assert monitor.min_separation_now_m == pytest.approx(1.0)


def test_a_leader_heading_for_the_fence_holds_everyone_before_it(monitor) -> None:
    tick(monitor, 10.0)
    pos = SQUARE + [24.0, 0.0, 0.0]  # the front row 6 m before the north fence at 30 m
    slow = np.tile([1.0, 0.0, 0.0], (4, 1))
    assert monitor.restrict(slow, pos, slow, set(IDS)) == []  # 1 m/s: 1.8 m lookahead stays inside
    fast = np.tile([3.5, 0.0, 0.0], (4, 1))
    actions = monitor.restrict(fast, pos, slow, set(IDS))
    assert [a.kind for a in actions] == ["hold_all", "hold_all"]  # vehicles 1 and 2, the front leaders
    assert "geofence" in actions[0].text
