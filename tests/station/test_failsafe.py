"""Failsafe decisions over one tick's telemetry, with time passed in: a minute of rules in milliseconds.

The telemetry records are plain VehicleTelemetry values (what the link hands the station every tick)."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.engine.failsafe import FailsafeMonitor
from groundstation.engine.state import LinkStatus
from groundstation.link.types import VehicleTelemetry
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from tests.flight.harness import MISSIONS

IDS = [1, 2, 3, 4]
LEADERS = {1, 2, 3}


def tel(sid: int, *, at_s: float, connected: bool = True, battery: float = 90.0, in_air: bool = True,
        mode: str = "OFFBOARD", unchanged_since_s: float = np.inf, vel=(0.0, 0.0, 0.0)):  # fmt: skip
    return VehicleTelemetry(
        system_id=sid, connected=connected, pos_ned_m=np.zeros(3), vel_ned_mps=np.array(vel), yaw_deg=0.0,
        position_time_s=at_s, armed=True, flight_mode=mode, landed_state="IN_AIR", in_air=in_air,
        health_ok=True, health_detail="", battery_pct=battery, gps_fix="FIX_3D", gps_satellites=10, home=None,
        last_status_text="", unchanged_since_s=unchanged_since_s,
    )  # fmt: skip


@pytest.fixture
def monitor() -> FailsafeMonitor:
    return FailsafeMonitor(flight_plan(load_mission(MISSIONS / "geofence-corridor.yaml")), IDS, LEADERS)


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


def test_a_pair_a_take_off_layer_apart_in_altitude_is_not_too_close(monitor) -> None:
    """Over each other, 4 m apart in reported altitude (a take-off layer): apart; 3 m (under the minimum separation
    plus both vehicles' 1 m altitude errors): too close."""
    layered = SQUARE.copy()
    layered[3] = [-5.0, 1.0, -9.0]
    assert tick(monitor, 10.0, pos=layered) == []
    assert monitor.min_separation_now_m == pytest.approx(4.0)
    layered[3, 2] = -8.0
    (action,) = tick(monitor, 10.1, pos=layered)
    assert action.kind == "hold_all" and "vehicles 3 and 4 1.00 m apart" in action.text


def test_a_leader_heading_for_the_fence_holds_everyone_before_it(monitor) -> None:
    tick(monitor, 10.0)
    pos = SQUARE + [24.0, 0.0, 0.0]  # the front row 6 m before the north fence at 30 m
    slow = np.tile([1.0, 0.0, 0.0], (4, 1))
    assert monitor.restrict(slow, pos, slow, set(IDS)) == []  # 1 m/s: 1.8 m lookahead stays inside
    fast = np.tile([3.5, 0.0, 0.0], (4, 1))
    actions = monitor.restrict(fast, pos, slow, set(IDS))
    assert [a.kind for a in actions] == ["hold_all", "hold_all"]  # vehicles 1 and 2, the front leaders
    assert "geofence" in actions[0].text


def test_frozen_telemetry_of_a_moving_follower_drops_it_as_lost(monitor) -> None:
    """Positions keep arriving (fresh timestamps) but stopped changing while they say it flies at 2 m/s."""
    tick(monitor, 10.0)
    frozen = {i: tel(i, at_s=11.5, unchanged_since_s=10.2 if i == 4 else np.inf,
                     vel=(2.0, 0.0, 0.0) if i == 4 else (0.0, 0.0, 0.0)) for i in IDS}  # fmt: skip
    (drop,) = monitor.update(11.55, frozen, SQUARE, set(IDS), True)
    assert drop.kind == "drop" and drop.system_id == 4 and "frozen for 1.3 s" in drop.text
    assert monitor.status(4) is LinkStatus.LOST
    assert monitor.age_s(frozen[4], 11.55) == pytest.approx(1.3)  # the safety layer sees it 1.3 s old


def test_a_link_that_stops_delivering_is_stale_not_frozen(monitor) -> None:
    tick(monitor, 10.0)
    silent = {i: tel(i, at_s=11.45) for i in IDS}
    silent[4] = tel(4, at_s=10.0, unchanged_since_s=9.0, vel=(2.0, 0.0, 0.0))  # unchanged, then nothing at all
    actions = monitor.update(11.5, silent, SQUARE, set(IDS), True)
    assert [a.system_id for a in actions] == [4] and "stale: telemetry 1.5 s old" in actions[0].text


def test_unchanged_values_of_a_noise_free_hover_are_frozen_only_when_commanded_to_move(monitor) -> None:
    still = tel(4, at_s=19.95, unchanged_since_s=10.0)  # reports zero velocity, exactly, for 10 s
    assert monitor.classify(still, 20.0) is LinkStatus.OK
    assert monitor.classify(still, 20.0, commanded_mps=1.0) is LinkStatus.LOST
    assert monitor.classify(tel(4, at_s=19.95, unchanged_since_s=10.0, in_air=False), 20.0, 1.0) is LinkStatus.OK


def test_a_vehicle_leaving_offboard_by_itself_is_out_of_the_formation(monitor) -> None:
    """Follower: it keeps what PX4 does (no command), the others go on. Leader: the others hold."""
    telemetry = {i: tel(i, at_s=9.95) for i in IDS}
    assert monitor.update(10.0, telemetry, SQUARE, set(IDS), True) == []
    telemetry[4] = tel(4, at_s=10.05, mode="HOLD")
    (left,) = monitor.update(10.1, telemetry, SQUARE, set(IDS), True)
    assert left.kind == "left" and left.system_id == 4
    assert "PX4's failsafe" in left.text and "switched it to HOLD" in left.text
    telemetry[2] = tel(2, at_s=10.15, mode="POSCTL")
    (held,) = monitor.update(10.2, telemetry, SQUARE, {1, 2, 3}, True)
    assert held.kind == "hold_all" and "a pilot took it" in held.text and held.system_id == 2


def test_a_vehicle_not_yet_in_offboard_has_not_left_it(monitor) -> None:
    telemetry = {i: tel(i, at_s=9.95, mode="HOLD") for i in IDS}  # the formation is starting
    assert monitor.update(10.0, telemetry, SQUARE, set(IDS), True) == []


def test_a_flying_vehicle_too_close_to_a_held_one_stops_the_flying_one(monitor) -> None:
    """Vehicle 3 is out of the formation (held): the pair is still checked, and its member in the formation stops."""
    close = SQUARE.copy()
    close[3] = [-5.0, 1.0, -5.0]  # follower 4, 1 m from vehicle 3
    telemetry = {i: tel(i, at_s=9.95) for i in IDS}
    (stop,) = monitor.update(10.0, telemetry, close, {1, 2, 4}, True)
    assert stop.kind == "hold_vehicle" and stop.system_id == 4 and "vehicle 3 is out of the formation" in stop.text
    assert "1.00 m apart" in stop.text


def test_no_hold_overrides_a_vehicle_landing_or_returning_on_its_own(monitor) -> None:
    telemetry = {i: tel(i, at_s=9.95, battery=15.0 if i == 1 else 80.0) for i in IDS}
    kinds = [a.kind for a in monitor.update(10.0, telemetry, SQUARE, set(IDS), True)]
    assert kinds == ["land_vehicle", "hold_all"]  # the leader lands, the others hold ...
    assert monitor.own_action(1, telemetry[1])  # ... and that hold leaves vehicle 1 landing
    assert monitor.own_action(2, tel(2, at_s=9.95, mode="RETURN_TO_LAUNCH"))
    assert not monitor.own_action(2, telemetry[2])


def test_two_vehicles_too_close_out_of_the_formation_are_reported_once(monitor) -> None:
    """Landing under PX4's AUTO.LAND (no formation flying): the station steers neither, it reports the pair."""
    close = SQUARE.copy()
    close[3] = [-5.0, 1.2, -3.0]  # follower 4, 1.2 m from vehicle 3
    telemetry = {i: tel(i, at_s=9.95, mode="LAND") for i in IDS}
    (note,) = monitor.update(10.0, telemetry, close, set(), False)
    assert note.kind == "note" and note.level == "error" and "vehicles 3 and 4 1.20 m apart" in note.text
    assert monitor.update(10.05, telemetry, close, set(), False) == []  # once per pair
    assert monitor.min_separation_seen_m is None  # the flight's figure counts the formation only
