"""The station process outlives its TUI and keeps the vehicles safe; nothing outlives the station.

Real processes throughout: ``groundstation serve`` / ``tui`` subprocesses (the TUI on a pseudo-terminal), the
real MAVSDK client against sim_stub; every outcome judged on the emulator's ground truth.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from groundstation.server.client import StationClient
from groundstation.server.endpoint import station_listening
from groundstation.tui import GroundStationApp
from groundstation.tui.screens import ConfirmScreen
from sim_stub.api import Swarm
from sim_stub.ports import free_port_blocks
from sim_stub.truth import VehicleTruth
from tests.processes import gone, groundstation, process, reaped, served, wait_listening

ALTITUDE_M = 3.0
SPACING_M = 6.0
ROLES = ("leader", "leader", "leader", "follower")
MISSION = """
name: lifecycle
altitude_m: {altitude}
spacing_m: {spacing}
fleet:
{fleet}
limits: {{transition_s: 3, no_operator_after_s: {after_s}}}
steps: [takeoff, {{formation: square}}, {{hold: 5}}, land]
"""


def _mission_file(tmp_path: Path, gcs_ports: list[int], after_s: float) -> Path:
    fleet = "\n".join(f"  - {{system_id: {i + 1}, connection: 'udpin://127.0.0.1:{p}', role: {ROLES[i]}}}"
                      for i, p in enumerate(gcs_ports))  # fmt: skip
    path = tmp_path / "mission.yaml"
    path.write_text(MISSION.format(altitude=ALTITUDE_M, spacing=SPACING_M, fleet=fleet, after_s=after_s))
    return path


@pytest.fixture
def swarm() -> Iterator[Swarm]:
    """Parked on the square's slots; offboard loss lands (COM_OBL_RC_ACT 4), unlike the station's HOLD."""
    gcs_base, vehicle_base = free_port_blocks(4)
    half = SPACING_M / 2
    with Swarm(count=4, gcs_base_port=gcs_base, vehicle_base_port=vehicle_base,
               layout_ne_m=[(half, -half), (half, half), (-half, -half), (-half, half)],
               params={"COM_DISARM_PRFLT": 120.0, "COM_OBL_RC_ACT": 4}) as s:  # fmt: skip
        yield s


async def _until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        await asyncio.sleep(0.05)


def _all(swarm: Swarm, condition: Callable[[VehicleTruth], bool]) -> Callable[[], bool]:
    return lambda: all(condition(t) for t in swarm.truth())


def _events(client: StationClient) -> list[str]:
    return [e.text for e in client.snapshot().events]


async def _fly_in_formation(client: StationClient, swarm: Swarm) -> None:
    """Connect, arm, take off and start formation flight, as the operator's keys do; until all are in OFFBOARD."""
    await client.connect()
    for command, call in (("arm", client.arm), ("takeoff", client.takeoff),
                          ("formation_start", client.start_formation)):  # fmt: skip
        await _until(lambda c=command: client.check(c) is None, 45, f"{command} possible")  # type: ignore[misc]
        await call()
    await _until(_all(swarm, lambda t: t.mode == "OFFBOARD"), 15, "all in OFFBOARD")


async def test_killed_and_closed_tuis_leave_the_vehicles_holding_and_a_killed_station_leaves_them_to_px4(
    swarm: Swarm, tmp_path: Path
) -> None:
    mission = _mission_file(tmp_path, swarm.gcs_ports, after_s=30)
    async with served(mission, tmp_path) as (station, sock):
        with process(groundstation("tui", "--attach", "--socket", str(sock)), tmp_path / "tui.txt",
                      terminal=True) as tui:  # fmt: skip
            async with StationClient(sock) as client:
                await _until(lambda: "client attached (2 attached)" in _events(client), 30, "the TUI attached")
                await _fly_in_formation(client, swarm)
            await asyncio.sleep(1.0)  # one client (the TUI) is still attached: the flight goes on
            assert all(t.mode == "OFFBOARD" for t in swarm.truth())
            tui.send_signal(signal.SIGKILL)
            await _until(_all(swarm, lambda t: t.mode == "AUTO.LOITER" and t.armed and t.altitude_m > 2), 15,
                         "all holding in the air after the TUI was killed")  # fmt: skip

        async with StationClient(sock) as client:  # a TUI attaching later sees the past and the present
            app = GroundStationApp(client)
            async with app.run_test(size=(100, 30)) as pilot:
                texts = _events(client)
                assert any("formation_start: all vehicles ok" in t for t in texts)
                assert any("no operator attached while airborne: all vehicles hold" in t for t in texts)
                await _until(lambda: all(v.in_air and v.flight_mode == "HOLD" for v in client.snapshot().vehicles),
                             5, "the TUI showing all in the air in HOLD (the mode comes with the 1 Hz heartbeat)")
                await pilot.press("q")  # airborne: asks first, then quits leaving them holding
                await pilot.pause(0.3)
                assert isinstance(app.screen, ConfirmScreen)
                await pilot.press("y")
                await _until(lambda: not app.is_running, 15, "the TUI closed")
        assert all(t.mode == "AUTO.LOITER" and t.armed for t in swarm.truth())

        async with StationClient(sock) as client:
            await _until(lambda: client.check("formation_start") is None, 15, "formation possible")
            await client.start_formation()
            await _until(_all(swarm, lambda t: t.mode == "OFFBOARD"), 15, "all in OFFBOARD again")
            station.send_signal(signal.SIGKILL)  # no station: only PX4's offboard-loss failsafe is left
            await _until(_all(swarm, lambda t: t.mode == "AUTO.LAND" or t.landed), 15, "all landing on their own")
    assert sum("offboard lost" in text for _, _, text in swarm.events()) == 4  # PX4: "Failsafe: offboard lost, ..."


async def test_a_hung_up_tui_leaves_a_station_that_lands_the_vehicles_then_ends(
    swarm: Swarm, tmp_path: Path
) -> None:
    sock = tmp_path / "station.sock"
    mission = _mission_file(tmp_path, swarm.gcs_ports, after_s=5)
    tui_cmd = groundstation("tui", str(mission), "--socket", str(sock), "--log", str(tmp_path / "f.jsonl"))
    with reaped([]) as leftovers, process(tui_cmd, tmp_path / "tui.txt", terminal=True) as tui:
        await wait_listening(sock)
        async with StationClient(sock) as client:
            await _until(lambda: "client attached (2 attached)" in _events(client), 30, "the TUI attached")
            station_pid = client.pid
            assert station_pid is not None and station_pid != tui.pid
            leftovers.append(station_pid)
            await _fly_in_formation(client, swarm)
        tui.send_signal(signal.SIGHUP)  # what closing the operator's terminal does
        await _until(lambda: tui.poll() is not None, 15, "the TUI gone with its terminal")
        await _until(_all(swarm, lambda t: t.mode == "AUTO.LOITER" and t.armed), 15, "all holding")
        await _until(_all(swarm, lambda t: t.landed and not t.armed), 60, "all landed after no operator for 5 s")
        await _until(lambda: gone(station_pid), 30, "the station ended once nothing was armed")
    assert not sock.exists()


async def test_the_emulator_never_outlives_the_station_that_started_it(tmp_path: Path) -> None:
    sock = tmp_path / "station.sock"
    mission = _mission_file(tmp_path, [14540, 14541, 14542, 14543], after_s=30)  # --sim picks free ports
    tui_cmd = groundstation("tui", str(mission), "--sim", "--socket", str(sock), "--log", str(tmp_path / "f.jsonl"))
    with reaped([]) as leftovers, process(tui_cmd, tmp_path / "tui.txt", terminal=True) as tui:
        await wait_listening(sock)
        async with StationClient(sock) as client:
            station_pid, sim_pid = client.pid, client.sim_pid
            assert station_pid is not None and sim_pid is not None
            leftovers += [sim_pid, station_pid]
            tui.send_signal(signal.SIGHUP)
            await _until(lambda: tui.poll() is not None, 15, "the TUI gone with its terminal")
            assert station_listening(sock) and not gone(sim_pid)  # the station and its emulator go on
            os.kill(station_pid, signal.SIGKILL)
            await _until(lambda: gone(sim_pid), 15, "the emulator gone with the station")
