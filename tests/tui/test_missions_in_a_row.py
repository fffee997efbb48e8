"""An operator flies the mission twice from the TUI (`m`, then `m` again once everyone has landed): the real
Station over the real MAVSDK client against sim_stub, judged on the emulator's truth.

After the first landing PX4 (and the emulator) sit in OFFBOARD while disarmed, where arming without setpoints is
denied: the second mission only flies because the station selects HOLD first."""

from __future__ import annotations

from groundstation.station import Station
from groundstation.tui import GroundStationApp
from groundstation.tui.engine import EngineThread
from sim_stub.api import Swarm
from tests.tui.test_pilot import _mission, _until, swarm  # noqa: F401  (swarm: the fixture)

SHORT = "[takeoff, {formation: square}, {hold: 1}, land]"  # what matters is the turnaround


async def test_pressing_m_twice_flies_the_mission_twice(swarm: Swarm) -> None:  # noqa: F811
    with EngineThread(lambda: Station(_mission(swarm.gcs_ports, SHORT))) as station:
        app = GroundStationApp(station)
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("c")
            for flight in ("first", "second"):
                await _until(lambda: station.check("mission_run") is None, 30, f"{flight} mission can run", station)
                await pilot.press("m")
                climbed = lambda: min(t.altitude_m for t in swarm.truth()) > 2.0
                await _until(climbed, 30, f"the {flight} mission took off (truth)", station)
                down = lambda: all(t.landed and not t.armed for t in swarm.truth())
                await _until(down, 60, f"the {flight} mission landed and disarmed (truth)", station)
                await _until(lambda: station.snapshot().mission_state == "done", 10, f"{flight} done", station)
            assert all(t.mode == "OFFBOARD" for t in swarm.truth())  # where PX4 leaves them (see the docstring)
