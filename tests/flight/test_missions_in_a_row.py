"""Several missions in a row in one station run (the Station object reused, as headless `fly` and the TUI do), in
lockstep against the emulator's PX4 mode machine, judged on the emulator's truth.

After "Disarmed by landing" from an offboard flight PX4 goes back to OFFBOARD while disarmed, where arming is
denied without setpoints ("Arming denied: Resolve system health failures first"): the station selects HOLD first.
The TUI's `m` twice is tests/tui/test_missions_in_a_row.py."""

from __future__ import annotations

import asyncio

from groundstation.mission.schema import HoldStep
from groundstation.sim.lockstep import Lockstep
from groundstation.sim.virtual_loop import run_virtual
from tests.flight.harness import mission

FLYING_ABOVE_M = 3.0  # truth: each vehicle really climbed in each mission (the demo flies at 5 m)


async def fly_in_a_row(count: int, seed: int) -> list[tuple[bool, str, float, list[str], bool]]:
    """Per mission: (ok, reason, lowest of the vehicles' highest true altitudes, modes after it, all landed and
    disarmed) by truth."""
    full = mission("demo.yaml")  # take off, the square, a short hold, land: what matters is the turnaround
    demo = full.model_copy(update={"steps": [full.steps[0], full.steps[1], HoldStep(duration_s=2.0), full.steps[-1]]})
    out = []
    async with Lockstep(demo, seed=seed) as ls:
        await ls.station.connect()
        for _ in range(count):
            await ls.station.run_mission()
            waiter = asyncio.ensure_future(ls.station.wait_mission())
            highest = [0.0] * len(demo.fleet)
            while not waiter.done():
                highest = [max(h, t.altitude_m) for h, t in zip(highest, ls.truth())]
                await asyncio.sleep(0.5)
            result = waiter.result()
            await asyncio.sleep(3.0)  # PX4's mode after the disarm shows in the next heartbeat
            end = ls.truth()
            out.append((result.ok, result.reason, min(highest), [t.mode for t in end],
                        all(t.landed and not t.armed for t in end)))
    return out


def test_three_missions_in_a_row_each_fly_and_land() -> None:
    flights = run_virtual(fly_in_a_row(3, seed=1))
    for k, (ok, reason, lowest_top, modes, down) in enumerate(flights):
        assert ok, (k, reason)
        assert lowest_top > FLYING_ABOVE_M and down, (k, lowest_top, modes)
    assert flights[0][3] == ["OFFBOARD"] * 4  # PX4's mode after an offboard flight's landing
