"""The operator's commands (what the TUI sends) through the real MAVSDK client, judged on truth."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.engine.station import Station
from groundstation.errors import CommandRefused
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.mission.convert import flight_plan
from tests.flight.harness import Flight, mission

HOLD = "AUTO.LOITER"


def test_commands_say_why_they_do_not_apply_before_connecting() -> None:
    station = Station(flight_plan(mission("survey-line.yaml")), link_factory=MavsdkFleetLink)
    assert station.check("connect") is None
    assert station.check("arm") == "not connected"
    assert station.check("arm", 9) == "no vehicle 9 in this mission"
    assert station.check("fly") == "unknown command 'fly'"


async def test_operator_takes_off_flies_switches_formation_stops_and_lands() -> None:
    survey = mission("survey-line.yaml")
    async with Flight(survey) as flight:
        station = flight.station
        assert station.check("connect") == "already connected"
        assert station.check("takeoff") == "vehicle 1 not armed"
        with pytest.raises(CommandRefused, match="vehicle 1 not in air"):
            await station.start_formation()
        await station.arm()
        await station.takeoff(altitude_m=4.0)
        await station.start_formation()
        assert station.check("formation_start") == "already flying in formation"
        assert all(t.mode == "OFFBOARD" for t in (await flight.truth()))
        with pytest.raises(CommandRefused, match="hexagon"):
            await station.set_formation("hexagon")
        with pytest.raises(CommandRefused, match="slots 1.0 m apart"):
            await station.set_formation("square", spacing_m=1.0)  # slots closer than the minimum separation
        await station.set_formation("triangle", spacing_m=6.0)

        def gaps(points: np.ndarray) -> np.ndarray:  # the shape, whoever flies which slot (the assignment's)
            return np.sort(np.linalg.norm(points[:, None] - points[None], axis=-1)[np.triu_indices(4, 1)])

        def in_triangle(truth) -> bool:
            pos, slots = np.array([t.pos_ned_m[:2] for t in truth]), np.array(station.snapshot().slots_ned_m)
            final = (
                abs(gaps(slots)[-1] - 12.0) < 1e-6
            )  # the slots' transition is over: base corners 2 spacings apart
            near = (
                np.linalg.norm(pos - slots, axis=1).max() < 1.0
                and np.abs(gaps(pos) - gaps(slots)).max() < 1.0
            )
            return bool(final and near)

        # the fleet settles into the new shape; how soon depends on the machine's load, so no timing is judged here
        await flight.wait_truth(
            in_triangle, "every vehicle within 1 m of its triangle slot", survey.limits.transition_s + 20
        )
        snap = station.snapshot()
        assert snap.formation == "triangle" and snap.spacing_m == pytest.approx(6.0)
        await station.stop_formation()
        assert all(t.mode == HOLD for t in (await flight.truth()))
        await station.land()
        await flight.wait_truth(
            lambda tr: all(t.landed and not t.armed for t in tr), "all landed, disarmed", 30.0
        )
    assert flight.min_pair_distance_m() >= survey.limits.min_separation_m
