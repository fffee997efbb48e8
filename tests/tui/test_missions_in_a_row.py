"""An operator flies the mission twice from the TUI (`m`, then `m` again once everyone has landed) on uneven
ground: the TUI as a client of a real station process and its MAVSDK client against sim_stub, judged on the
emulator's truth.

After the first landing PX4 (and the emulator) sit in OFFBOARD while disarmed, where arming without setpoints
is denied: the second mission only flies because the station selects HOLD first. The homes lie 4 m below to 5
m above the first one: each vehicle takes off and holds the mission altitude above its own home (the default
``altitude_reference``); a station that flew above the origin instead would put three of them 3-5 m off. Its
true height is judged by its median over the hold, within 2 m: that median also holds PX4's altitude estimate
error, which no ground station sees (sim_stub's model of the SITL data; in lockstep runs of this mission, 40
seeds x 2 flights x 4 vehicles: 0.33 m RMS, largest 1.28 m, while the heights the station believed were 0.08 m
RMS off)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from groundstation.server.client import StationClient
from groundstation.tui import GroundStationApp
from sim_stub.api import Swarm
from tests.processes import attached
from tests.tui.test_pilot import ALTITUDE_M, _mission, _until, parked_swarm

SHORT = "[takeoff, {formation: square}, {hold: 3}, land]"  # what matters is the turnaround
GROUND_ALT_M = (0.0, -4.0, 5.0, 3.0)  # each home's altitude above the first one's
HEIGHT_TOL_M = 2.0  # true height above its own ground, median over the hold
# the second flight takes off from where the first landed: a 6 m square lands its neighbours as close as 4.26 m
# (PX4's landing drift), under the 4.5 m take-off clearance of the default limits: they would take off in altitude
# layers, and this test is about each vehicle's height above its own home at one altitude
SQUARE_M = 8.0


@pytest.fixture
def uneven() -> Iterator[Swarm]:
    with parked_swarm(SQUARE_M, ground_alt_m=list(GROUND_ALT_M)) as s:
        yield s


async def test_pressing_m_twice_flies_the_mission_twice_each_vehicle_above_its_own_home(uneven: Swarm,
                                                                                       tmp_path: Path) -> None:
    async with attached(_mission(tmp_path, uneven.gcs_ports, SHORT, SQUARE_M), tmp_path) as station:
        app = GroundStationApp(station)
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("c")
            for flight in ("first", "second"):
                await _until(lambda: station.check("mission_run") is None, 30, f"{flight} mission can run", station)
                await pilot.press("m")
                await _until(lambda: "hold" in station.snapshot().mission_step, 60, f"{flight} holds", station)
                heights = np.median(await _true_heights_while_holding(uneven, station), axis=0)
                assert np.abs(heights - ALTITUDE_M).max() < HEIGHT_TOL_M, (flight, heights)
                down = lambda: all(t.landed and not t.armed for t in uneven.truth())
                await _until(down, 60, f"the {flight} mission landed and disarmed (truth)", station)
                await _until(lambda: station.snapshot().mission_state == "done", 10, f"{flight} done", station)
            assert all(t.mode == "OFFBOARD" for t in uneven.truth())  # where PX4 leaves them (see the docstring)


async def _true_heights_while_holding(swarm: Swarm, station: StationClient) -> np.ndarray:
    """(samples, 4) true heights above each vehicle's own ground, every 0.2 s while the mission holds."""
    samples = []
    while "hold" in station.snapshot().mission_step:
        samples.append([t.altitude_m for t in swarm.truth()])
        await asyncio.sleep(0.2)
    return np.array(samples) - np.array(GROUND_ALT_M)
