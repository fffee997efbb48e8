"""Failsafes that see what the vehicles really do (issue 9), through the real MAVSDK client against sim_stub;
judged on the emulator's truth: minimum truth separation, the modes the vehicles really flew, an honest result."""

from __future__ import annotations

import asyncio
import io

import numpy as np
import pytest

from groundstation.headless import recover
from groundstation.mission.schema import Mission
from sim_stub import FaultSpec
from tests.flight.harness import Flight, mission
from tests.flight.test_faults import HOLD, wait_event

LAND = "AUTO.LAND"
NORTH = {"goto": {"waypoints_ne_m": [[12, -7.5]], "speed_mps": 3}}


def survey(*steps: object, **limits: float | None) -> Mission:
    """survey-line (a line of four abreast, 5 m apart, vehicle 4 the only follower) with other steps/limits."""
    m = mission("survey-line.yaml")
    data = m.model_dump(mode="json")
    data["steps"] = ["takeoff", {"formation": "line"}, *steps, "land"]
    data["limits"].update(limits)
    return Mission.model_validate(data)


def slide_east() -> list[object]:
    """The line slides 10 m east along itself: vehicle 2 (the west end) flies through follower 4's slot."""
    return [{"hold": 3}, {"goto": {"waypoints_ne_m": [[0, 2.5]], "speed_mps": 3}}, {"hold": 1}]


@pytest.mark.parametrize("seed", [1, 2])
async def test_a_follower_dropped_on_a_stale_link_stays_an_obstacle_to_the_others(seed: int) -> None:
    """Case 1: follower 4's link goes down while the line waits; the line then slides through where 4 hovers
    (PX4's offboard-loss hold). 4 is still an obstacle: nobody comes closer than the minimum, and the mission is
    not reported done."""
    m = survey(*slide_east(), settle_timeout_s=3.0)  # the line cannot close up around 4: do not wait 20 s
    async with Flight(m, seed=seed) as flight:
        await flight.station.run_mission()
        await flight.wait_step("hold")
        flight.swarm.inject(4, "link_down")
        await wait_event(flight, "vehicle 4 stale")
        result = await flight.station.wait_mission()
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m, flight.min_pair_distance_m()
    assert not result.ok and "vehicle 4" in result.reason, result


async def test_frozen_telemetry_of_a_follower_is_detected_and_it_is_held() -> None:
    """Case 2: follower 4's telemetry freezes (values stop, timestamps run) in the middle of the slide: the
    station sees it, holds 4 (its uplink works) before it strays, the others finish, and the result says so."""
    m = survey(*slide_east())
    async with Flight(m) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(1.0)
        frozen_at = np.array((await flight.truth())[3].pos_ned_m[:2])
        flight.swarm.inject(4, "telemetry_freeze")
        text = await wait_event(flight, "vehicle 4 lost: telemetry frozen")
        held = await flight.wait_truth(lambda tr: tr[3].mode == HOLD, "vehicle 4 held")
        strayed_m = float(np.linalg.norm(np.array(held[3].pos_ned_m[:2]) - frozen_at))
        result = await flight.station.wait_mission()
    assert "dropped from the formation and held" in text
    assert strayed_m < 6.0, strayed_m  # 3 m/s for ~1.3 s, then braking: not 35 m away
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m, flight.min_pair_distance_m()
    assert result.state == "incomplete" and "vehicle 4 lost: telemetry frozen" in result.reason, result


async def test_a_leader_that_leaves_offboard_by_itself_makes_all_hold_and_land_recovers_them() -> None:
    """Case 3 (and 6's recovery): leader 1's uplink dies, PX4 holds it (offboard loss) while its telemetry still
    flows: the station says who and which mode, everyone holds, the mission fails; then `groundstation land`
    (its body, in process) lands every vehicle that can hear."""
    m = survey(NORTH)
    async with Flight(m) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(0.5)
        flight.swarm.inject(1, "packet_loss", up_pct=100)
        text = await wait_event(flight, "vehicle 1 left OFFBOARD")
        result = await flight.station.wait_mission()
        truth = await flight.wait_truth(lambda tr: all(t.mode == HOLD for t in tr), "everyone in hold", 8.0)
        await flight.close_station()  # as `fly` exits
        flight.swarm.inject(1, "packet_loss", up_pct=0)
        code = await recover(flight.mission, "land", err=io.StringIO())
        end = await flight.truth()
    assert "PX4's failsafe" in text and "switched it to HOLD" in text, text
    assert not result.ok and result.state == "failed" and "vehicle 1 left OFFBOARD" in result.reason, result
    assert all(not t.landed for t in truth)
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m
    assert code == 0 and all(t.landed for t in end), end


async def test_a_leader_landing_on_low_battery_keeps_landing_while_the_others_hold_then_land() -> None:
    """Case 5 (and the safe state after a failure): leader 3's battery drops under the mission's 20 %: it lands
    (the others' hold never overrides that), the mission fails, and the fleet is then secured: holding, landed
    after ``limits.land_after_failure_s``."""
    m = survey(NORTH, land_after_failure_s=1.0)
    async with Flight(m) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(0.5)
        flight.swarm.inject(3, "low_battery", remaining=0.15)  # under the mission's 20 %, above PX4's own limits
        result = await flight.station.wait_mission()
        truth = await flight.wait_truth(lambda tr: all(t.mode == HOLD for k, t in enumerate(tr) if k != 2),
                                        "the others in hold", 8.0)  # fmt: skip
        await flight.wait_truth(lambda tr: tr[2].landed, "vehicle 3 landed", 20.0)
        modes = [s.truth[2].mode for s in flight.samples]
        landing = modes[modes.index("OFFBOARD"):]  # from the formation on: OFFBOARD, then AUTO.LAND to the ground
        landing = landing[[m != "OFFBOARD" for m in landing].index(True):]
        fleet = await flight.station.secure_fleet()
        end = await flight.truth()
    assert not result.ok and "leader 3" in result.reason, result
    assert set(landing) == {LAND}, landing  # never held
    assert not any(t.landed for k, t in enumerate(truth) if k != 2)
    assert "landed after the failure" in fleet and all(t.landed for t in end), (fleet, end)


async def test_a_link_too_slow_for_the_safety_prediction_refuses_formation_flight_and_the_fleet_lands() -> None:
    """Case 4: 300 ms latency with 100 ms jitter on every link. The station measures each link's delay before the
    formation flies, refuses (naming the vehicle, the delay and the mission's model), and the fleet is secured."""
    m = survey(NORTH, land_after_failure_s=0.0)
    slow = FaultSpec(0, "latency", {"latency_ms": 300, "jitter_ms": 100})
    async with Flight(m, faults=[slow], seed=4) as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        fleet = await flight.station.secure_fleet()
        end = await flight.truth()
    assert result.state == "failed" and "link delay is" in result.reason and "formation flight refused" in result.reason
    assert all(d > 0.2 for d in flight.station.link_delay_s.values()), flight.station.link_delay_s
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m
    assert "landed after the failure" in fleet and all(t.landed for t in end), (fleet, end)


async def test_latency_switched_on_in_formation_flight_is_seen_and_all_hold() -> None:
    """Case 4 in flight (the lockstep tests repeat it over seeds): 300 ms latency with 100 ms jitter on every link
    from 1 s into the goto, after the links measured fast. The in-flight probes (real MAVSDK parameter reads) see
    it (the follower may be seen first: dropped): once a leader's is, all hold; the result is not "done", and
    nobody came closer than the minimum."""
    m = mission("demo.yaml")
    async with Flight(m) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(1.0)
        for sid in range(1, 5):
            flight.swarm.inject(sid, "latency", latency_ms=300, jitter_ms=100)
        text = await wait_event(flight, "the safety prediction allows; leader, all vehicles hold", timeout_s=20.0)
        result = await flight.station.wait_mission()
    assert "link delay" in text, text
    assert result.state == "failed" and "link delay" in result.reason, result
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m, flight.min_pair_distance_m()


async def test_a_follower_that_lands_itself_on_gps_loss_does_not_strand_the_others() -> None:
    """Case 6: follower 4 loses GPS in the goto and PX4 lands it; the station names PX4's failsafe, the others
    finish and land (the final land goes to every vehicle that can hear), and the result is not "done"."""
    m = survey(NORTH)
    async with Flight(m) as flight:
        await flight.station.run_mission()
        await flight.wait_step("goto")
        await asyncio.sleep(0.5)
        flight.swarm.inject(4, "gps_loss")
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.state == "incomplete" and "vehicle 4" in result.reason, result
    assert all(t.landed and not t.armed for t in end), end
    assert flight.min_pair_distance_m() >= m.limits.min_separation_m
