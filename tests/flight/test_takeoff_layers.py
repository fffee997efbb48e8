"""Vehicles too close together for one take-off altitude (a row 3 m apart, as the emulator boots by default) take
off in altitude layers through the real MAVSDK client, then fly the formation at one altitude; judged on truth."""

from __future__ import annotations

import numpy as np

from groundstation.mission.convert import flight_plan
from groundstation.mission.plan import takeoff_layer_m
from groundstation.mission.schema import FormationStep, HoldStep
from tests.flight.harness import Flight, mission


async def test_a_row_3_m_apart_takes_off_in_two_layers_and_flies_its_square_at_one_altitude() -> None:
    demo = mission("demo.yaml")
    row = [[0.0, 3.0 * i] for i in range(4)]
    # take off, square, hold (it assembles), line (which waits for the formation to settle, altitude included),
    # hold, land
    steps = [demo.steps[0], demo.steps[1], HoldStep(duration_s=5.0), FormationStep(shape="line"),
             HoldStep(duration_s=3.0), demo.steps[-1]]  # fmt: skip
    short = demo.model_copy(update={"sim": demo.sim.model_copy(update={"start_offsets_ne_m": row}), "steps": steps})
    async with Flight(short) as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.ok, result
    assert flight.min_pair_distance_m() >= demo.limits.min_separation_m
    heights = np.array([[-t.pos_ned_m[2] for t in s.truth] for s in flight.samples])
    top_m = demo.altitude_m + takeoff_layer_m(flight_plan(demo).limits)
    assert heights[:, [1, 3]].max() > top_m - 1.0 > heights[:, [0, 2]].max(), heights.max(axis=0)  # 2, 4 went higher
    in_line = np.array([s.snap.mission_step.startswith("5/") for s in flight.samples])  # the last hold
    assert in_line.any() and np.ptp(heights[in_line], axis=1).max() < 2.0, heights[in_line]  # at one altitude
    assert all(t.landed and not t.armed for t in end), end
