"""Engine logic an operator would notice, on the in-memory fake link (tests/fakelink.py), in virtual time.

The real Station, built with the fake's link factory; judged on the fake vehicles' own state (their truth), not
on what the station believes. Everything that crosses the wire is tested against MAVSDK and the emulator
elsewhere (tests/link, tests/flight); here the vehicles are plain state and a minute of flight costs a second.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from groundstation.engine.state import Event, MissionResult
from groundstation.engine.station import Station
from groundstation.errors import CommandRefused
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from groundstation.sim.virtual_loop import run_virtual
from tests.fakelink import FakeFleet

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SURVEY = load_mission(MISSIONS / "survey-line.yaml")  # leaders 1, 2, 3; follower 4


def fly(scenario: Callable[[Station, FakeFleet, list[Event]], Awaitable[Any]],
        fleet: FakeFleet | None = None) -> tuple[Any, FakeFleet, list[Event]]:  # fmt: skip
    """Run ``scenario(station, fleet, events)`` with a connected station on ``fleet`` (default: SURVEY's)."""
    fleet = fleet or FakeFleet.for_mission(SURVEY)
    events: list[Event] = []

    async def main() -> Any:
        loop = asyncio.get_running_loop()
        async with Station(flight_plan(SURVEY), clock=loop.time, on_event=events.append, link_factory=fleet.factory,
                           watchdog=False) as station:  # fmt: skip
            await station.connect()
            return await scenario(station, fleet, events)

    return run_virtual(main()), fleet, events


async def in_the_air(station: Station) -> None:
    await station.arm()
    await station.takeoff()


def texts(events: list[Event], kind: str) -> list[str]:
    return [e.text for e in events if e.kind == kind]


def test_a_refused_arm_names_the_vehicle_and_its_reason_and_the_others_arm() -> None:
    fleet = FakeFleet.for_mission(SURVEY)
    fleet[3].refuse("arm", "Arming denied: accelerometer not calibrated")

    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> CommandRefused:
        with pytest.raises(CommandRefused) as refused:
            await station.arm()
        return refused.value

    refused, fleet, events = fly(scenario, fleet)
    assert refused.system_id == 3 and refused.command == "arm"
    assert "Arming denied: accelerometer not calibrated" in refused.reason
    assert "vehicle 3: arm failed: Arming denied: accelerometer not calibrated (COMMAND_DENIED)" in texts(
        events, "refused")
    assert [v.armed for v in fleet.vehicles.values()] == [True, True, False, True]
    assert fleet[3].requests.count("arm") == 1  # a refusal is an answer: not tried again


def test_a_command_nobody_answers_is_retried_then_named_as_unanswered() -> None:
    fleet = FakeFleet.for_mission(SURVEY)
    fleet[2].ignore("arm")

    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> CommandRefused:
        with pytest.raises(CommandRefused) as refused:
            await station.arm()
        return refused.value

    refused, fleet, _ = fly(scenario, fleet)
    assert refused.system_id == 2 and "no answer from the vehicle" in refused.reason
    assert fleet[2].requests.count("arm") == 3  # MAVSDK's own 4 sends, then the station's two more tries
    assert not fleet[2].armed and fleet[1].armed


def test_commands_unavailable_in_the_state_are_refused_with_why_and_nothing_is_sent() -> None:
    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> dict[str, str]:
        reasons = {}
        for name, command in (("takeoff", station.takeoff), ("formation_start", station.start_formation),
                              ("land", station.land), ("formation_stop", station.stop_formation)):  # fmt: skip
            with pytest.raises(CommandRefused) as refused:
                await command()
            reasons[name] = refused.value.reason
            assert station.check(name) == refused.value.reason
        await station.arm()
        reasons["arm again"] = station.check("arm") or ""
        return reasons

    reasons, fleet, events = fly(scenario)
    assert reasons == {"takeoff": "vehicle 1 not armed", "formation_start": "vehicle 1 not in air",
                       "land": "no vehicle in air", "formation_stop": "not flying in formation",
                       "arm again": "all vehicles armed"}  # fmt: skip
    assert all(v.requests.count("takeoff") == v.requests.count("land") == 0 for v in fleet.vehicles.values())
    assert any("takeoff refused: vehicle 1 not armed" in t for t in texts(events, "refused"))


def test_land_goes_to_every_vehicle_that_can_hear_and_names_the_one_that_cannot() -> None:
    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> CommandRefused:
        await in_the_air(station)
        fleet.lose(2)
        await asyncio.sleep(4.0)  # MAVSDK declares it disconnected 3 s after its last heartbeat
        assert station.check("land") is None  # the others can hear
        with pytest.raises(CommandRefused) as refused:
            await station.land()
        await asyncio.sleep(10.0)
        return refused.value

    refused, fleet, _ = fly(scenario)
    assert refused.system_id == 2 and "not heard (no heartbeat)" in refused.reason
    assert [sid for sid, v in fleet.vehicles.items() if v.landed and not v.armed] == [1, 3, 4]
    assert fleet[2].in_air and fleet[2].mode == "HOLD"


def mission_with_a_loss(system_id: int, after_s: float) -> tuple[MissionResult, FakeFleet, list[Event]]:
    """Fly SURVEY; ``after_s`` seconds into formation flight vehicle ``system_id``'s link goes down."""

    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> MissionResult:
        await station.run_mission()
        while not station.snapshot().formation_active:
            await asyncio.sleep(0.1)
        await asyncio.sleep(after_s)
        fleet.lose(system_id)
        result = await asyncio.wait_for(station.wait_mission(), 300.0)
        await asyncio.sleep(5.0)
        return result

    return fly(scenario)


def test_a_follower_lost_in_formation_is_dropped_and_held_and_the_others_go_on() -> None:
    result, fleet, events = mission_with_a_loss(4, after_s=3.0)
    # the others fly the survey to its end; its last step, land, cannot reach the lost vehicle: named
    assert result.state == "failed" and result.steps_done == result.steps_total - 1, result
    assert "vehicle 4" in result.reason and "not heard (no heartbeat)" in result.reason, result
    assert any("vehicle 4" in t and "dropped from the formation and held, the others go on" in t
               for t in texts(events, "failsafe")), texts(events, "failsafe")  # fmt: skip
    flown = [fleet[i] for i in (1, 2, 3)]
    assert all(v.landed and not v.armed and v.pos_ned_m[0] < 3.0 and v.pos_ned_m[1] > 3.0 for v in flown), flown
    assert fleet[4].in_air and fleet[4].mode == "HOLD"  # left where it was lost, holding (PX4's offboard loss)
    assert fleet[4].pos_ned_m[1] < 0.0


def test_a_leader_lost_in_formation_makes_everyone_hold() -> None:
    result, fleet, events = mission_with_a_loss(1, after_s=3.0)
    assert result.state == "failed" and "leader lost" in result.reason, result
    assert any("leader lost, all vehicles hold" in t for t in texts(events, "failsafe")), texts(events, "failsafe")
    assert all(v.in_air and v.mode == "HOLD" for v in fleet.vehicles.values()), fleet.vehicles
    assert all(abs(v.vel_ned_mps[:2]).max() < 0.3 for v in fleet.vehicles.values())


def test_frozen_telemetry_of_a_follower_in_formation_drops_it() -> None:
    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> MissionResult:
        await station.run_mission()
        while not station.snapshot().formation_active:
            await asyncio.sleep(0.1)
        await asyncio.sleep(3.0)
        fleet[4].freeze()
        return await asyncio.wait_for(station.wait_mission(), 300.0)

    result, fleet, events = fly(scenario)
    assert result.state == "incomplete" and "vehicle 4" in result.reason, result
    assert any("vehicle 4" in t and "unchanged" in t for t in texts(events, "failsafe")), texts(events, "failsafe")
    assert all(fleet[i].landed for i in (1, 2, 3))
