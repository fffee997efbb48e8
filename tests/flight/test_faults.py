"""Faults in flight, through the real MAVSDK client against sim_stub; judged on the emulator's truth."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from groundstation.mission.schema import GotoStep
from sim_stub import FaultSpec
from tests.flight.harness import HOVER_SPEED_MPS, Flight, mission

HOLD = "AUTO.LOITER"  # PX4's HOLD mode


def events(flight: Flight, kind: str = "failsafe") -> list[str]:
    return [e.text for e in flight.station.snapshot().events if e.kind == kind]


async def wait_event(flight: Flight, needle: str, timeout_s: float = 8.0) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        found = [e.text for e in flight.station.snapshot().events if needle in e.text]
        if found:
            return found[0]
        assert time.monotonic() < deadline, f"no event with {needle!r}; events: {events(flight, 'failsafe')}"
        await asyncio.sleep(0.05)


async def drop_link_on_the_way(flight: Flight, system_id: int) -> None:
    """Run the mission; one second into its goto, the vehicle's link goes down both ways."""
    await flight.station.run_mission()
    await flight.wait_step("goto")
    await asyncio.sleep(1.0)
    flight.swarm.inject(system_id, "link_down")


def speed(truth) -> float:
    return float(np.hypot(*truth.vel_ned_mps[:2]))


async def test_demo_completes_with_20_percent_loss_and_100_ms_latency_on_every_link() -> None:
    demo = mission("demo.yaml")
    faults = [
        FaultSpec(0, "packet_loss", {"up_pct": 20, "down_pct": 20}),
        FaultSpec(0, "latency", {"latency_ms": 100}),
    ]
    async with Flight(demo, faults=faults) as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.ok, result
    assert flight.min_pair_distance_m() >= demo.limits.min_separation_m
    assert flight.min_obstacle_clearance_m() > 0.0
    assert all(t.landed and not t.armed for t in end), end


async def test_a_follower_whose_link_drops_is_left_behind_and_held_when_it_returns() -> None:
    survey = mission("survey-line.yaml")
    async with Flight(survey) as flight:
        await drop_link_on_the_way(flight, 4)
        dropped_at = np.array((await flight.truth())[3].pos_ned_m[:2])
        assert "dropped from the formation and held, the others go on" in await wait_event(flight, "vehicle 4 stale")
        truth = await flight.wait_truth(lambda tr: tr[3].mode == HOLD, "vehicle 4 in hold (offboard loss)")
        assert all(t.mode == "OFFBOARD" and speed(t) > 1.0 for t in truth[:3]), truth  # the others go on
        flight.swarm.inject(4, "link_up")
        await wait_event(flight, "vehicle 4 link back: commanded to hold")
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.state == "incomplete" and "vehicle 4 stale" in result.reason, result  # 4 did not fly it all
    assert all(
        t.pos_ned_m[0] < 3.0 and t.pos_ned_m[1] > 3.0 for t in end[:3]
    )  # the three flew the whole survey
    assert (
        np.linalg.norm(np.array(end[3].pos_ned_m[:2]) - dropped_at) < 6.0
    )  # 4 stopped (and landed) near there
    assert all(t.landed and not t.armed for t in end), end


async def test_a_leader_whose_link_drops_makes_everyone_hold() -> None:
    survey = mission("survey-line.yaml")
    async with Flight(survey) as flight:
        await drop_link_on_the_way(flight, 1)
        assert "all vehicles hold" in await wait_event(flight, "vehicle 1 stale")
        truth = await flight.wait_truth(lambda tr: all(t.mode == HOLD for t in tr), "everyone in hold", 6.0)
        result = await flight.station.wait_mission()
        await flight.wait_truth(
            lambda tr: all(t.mode == HOLD and speed(t) < HOVER_SPEED_MPS for t in tr), "everyone at rest", 6.0
        )
    assert not result.ok and result.state == "failed" and "leader lost" in result.reason
    assert all(not t.landed for t in truth)


async def test_a_stalled_control_loop_stops_every_vehicle(tmp_path) -> None:
    """Block the station's own event loop (as a hung callback would): the watchdog thread must stop everyone.

    Judged on the emulator's own 100 Hz truth log (emulator timestamps), not on when a sampler thread ran."""
    survey = mission("survey-line.yaml")
    async with Flight(survey, truth_log=tmp_path / "truth.jsonl") as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await flight.wait_truth(lambda tr: all(speed(t) > 2.5 for t in tr), "cruise speed")
        stalled_at = (await flight.truth())[0].time_s  # emulator time
        time.sleep(2.0)  # noqa: ASYNC251 -- the stall: blocks the event loop on purpose
        report = await wait_event(flight, "control loop stalled")
        result = await flight.station.wait_mission()
        await flight.wait_truth(lambda tr: all(speed(t) < HOVER_SPEED_MPS for t in tr), "everyone at rest", 8.0)
        await asyncio.sleep(0.5)  # the log covers the rest
    rows = flight.truth_log_rows()
    for sid in [v.system_id for v in survey.fleet]:
        track = [r for r in rows if r.system_id == sid and r.time_s >= stalled_at]
        cruise = speed(track[0])
        held = next(r for r in track if r.mode == HOLD)
        assert held.time_s - stalled_at <= 0.5, (sid, held)  # the stop is commanded within 0.5 s of the stall
        braking_s = cruise / survey.limits.max_accel_mps2
        later = [r for r in track if r.time_s >= held.time_s + 1.0]
        assert speed(later[0]) <= cruise - 1.0, (sid, cruise, later[0])  # decelerating at once
        braking = [speed(r) for r in track if held.time_s <= r.time_s <= held.time_s + braking_s + 1.0]
        assert min(braking) < HOVER_SPEED_MPS, (sid, cruise, min(braking))  # stopped (then hovers, PX4-like)
    assert result.state == "failed" and "stalled" in result.reason
    stalled_s = float(report.split("stalled ")[1].split(" s")[0])
    assert 1.9 <= stalled_s <= 2.5, report  # the real stall (2 s), not the time since the watchdog fired


async def test_a_refused_arm_aborts_cleanly_with_the_vehicles_reason() -> None:
    survey = mission("survey-line.yaml")
    refuse = FaultSpec(3, "refuse_arming", {"reason": "accelerometer not calibrated"})
    async with Flight(survey, faults=[refuse]) as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        await asyncio.sleep(1.5)  # disarm confirmations arrive with the 1 Hz heartbeat
        end = await flight.truth()
    assert result.state == "failed" and "vehicle 3" in result.reason and "Arming denied" in result.reason, (
        result
    )
    assert all(t.landed and not t.armed for t in end), end


async def test_a_paused_mission_stops_in_place_then_resumes_and_holds_before_the_geofence() -> None:
    corridor = mission("geofence-corridor.yaml")
    steps = [
        *corridor.steps[:2],
        GotoStep(waypoints_ne_m=[(45.0, 2.5)], speed_mps=3.0),
    ]  # out through the end
    fence_north_m = max(n for n, _ in corridor.geofence.polygon_ned_m)
    async with Flight(corridor.model_copy(update={"steps": steps})) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(1.0)
        await flight.station.pause_mission()  # the formation stays in offboard, its reference frozen
        paused = await flight.wait_truth(
            lambda tr: all(speed(t) < HOVER_SPEED_MPS for t in tr), "paused formation at rest", 8.0
        )
        assert (
            all(t.mode == "OFFBOARD" for t in paused) and flight.station.snapshot().mission_state == "paused"
        )
        here = np.array([t.pos_ned_m[:2] for t in paused])
        await asyncio.sleep(1.0)
        moved = np.linalg.norm(np.array([t.pos_ned_m[:2] for t in (await flight.truth())]) - here, axis=1)
        assert moved.max() < 1.0, moved  # and stays there (hover wander only)
        await flight.station.resume_mission()
        result = await flight.station.wait_mission()
        end = await flight.wait_truth(
            lambda tr: all(t.mode == HOLD and speed(t) < HOVER_SPEED_MPS for t in tr), "at rest", 6.0
        )
        furthest_north_m = max(s.pos_ne_m[:, 0].max() for s in flight.samples)
    assert result.state == "failed" and "geofence" in result.reason, result
    assert all(t.mode == HOLD and not t.landed for t in end), end
    assert furthest_north_m < fence_north_m - 0.5


async def test_a_follower_on_low_battery_lands_while_the_others_finish() -> None:
    survey = mission("survey-line.yaml")
    async with Flight(survey) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        flight.swarm.inject(
            4, "low_battery", remaining=0.15
        )  # under the mission's 20 %, above PX4's own limits
        assert "(< 20 %): landing" in await wait_event(flight, "vehicle 4 battery")
        await flight.wait_truth(lambda tr: tr[3].mode == "AUTO.LAND", "vehicle 4 landing")
        assert all(t.mode == "OFFBOARD" for t in (await flight.truth())[:3])
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.state == "incomplete" and "vehicle 4 battery" in result.reason, result
    assert all(t.landed and not t.armed for t in end), end
    assert end[3].pos_ned_m[1] < -5.0 < min(t.pos_ned_m[1] for t in end[:3])  # 4 came down on the first lane
