"""The control API in one process: a real Station behind the real socket, a real client; no vehicles needed."""

from __future__ import annotations

import asyncio
import json
import stat
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from groundstation.cli import main
from groundstation.engine.commands import Command
from groundstation.engine.state import StationSnapshot
from groundstation.engine.station import Station
from groundstation.errors import CommandRefused, GroundStationError
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import parse_mission
from groundstation.server.client import StationClient
from groundstation.server.protocol import snapshot_from_wire, snapshot_to_wire
from groundstation.server.server import ControlServer, EventHistory, OperatorWatch
from sim_stub.ports import free_port_blocks

MISSION = """
name: wire
fleet:
{fleet}
steps: [takeoff, {{formation: square}}, land]
"""


@pytest.fixture
async def served(tmp_path: Path) -> AsyncIterator[tuple[Station, Path]]:
    gcs_base, _ = free_port_blocks(4)
    roles = ("leader", "leader", "leader", "follower")
    fleet = "\n".join(f"  - {{system_id: {i + 1}, connection: 'udpin://127.0.0.1:{gcs_base + i}', role: {r}}}"
                      for i, r in enumerate(roles))  # fmt: skip
    history = EventHistory()
    path = tmp_path / "run" / "station.sock"
    async with Station(flight_plan(parse_mission(MISSION.format(fleet=fleet))), on_event=history.append,
                       link_factory=MavsdkFleetLink) as station:
        watch = OperatorWatch(station, after_s=60, action="land", exit_when_idle=False)
        station.note("info", "before anyone attached")
        async with ControlServer(station, history, watch, path):
            yield station, path


def test_a_snapshot_crosses_the_wire_unchanged(in_formation: StationSnapshot) -> None:
    snap = in_formation
    data = json.loads(json.dumps(snapshot_to_wire(snap)))
    assert snapshot_from_wire(data, snap.events) == snap


async def test_a_client_sees_the_station_as_it_is_and_gets_its_refusals(served: tuple[Station, Path]) -> None:
    station, path = served
    async with StationClient(path) as client:
        assert "before anyone attached" in [e.text for e in client.snapshot().events]  # the history on attach
        for command in Command:
            assert client.check(command) == station.check(command)
            assert client.check(command, 2) == station.check(command, 2)
        with pytest.raises(CommandRefused) as refused:
            await client.arm(3)
        assert refused.value.reason == "not connected" and refused.value.system_id == 3
        await asyncio.sleep(0.5)
        texts = [e.text for e in client.snapshot().events]
        assert "vehicle 3: arm refused: not connected" in texts  # the station's own event came down too
        assert client.snapshot().vehicles == station.snapshot().vehicles


async def test_only_this_user_may_connect_and_a_second_station_is_refused(served: tuple[Station, Path]) -> None:
    station, path = served
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    history = EventHistory()
    watch = OperatorWatch(station, after_s=60, action="land", exit_when_idle=False)
    with pytest.raises(GroundStationError, match="already serves"):
        async with ControlServer(station, history, watch, path):
            pass


async def test_a_client_of_another_protocol_version_is_told_so(served: tuple[Station, Path]) -> None:
    _, path = served
    reader, writer = await asyncio.open_unix_connection(str(path))
    writer.write(b'{"v": 99, "type": "attach"}\n')
    reply = json.loads(await reader.readline())
    writer.close()
    assert reply["type"] == "error" and "version 99" in reply["error"]


def test_attaching_where_no_station_serves_says_so_in_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["tui", "--attach", "--socket", str(tmp_path / "none.sock")])
    assert result.exit_code == 2
    assert "no station serves on" in result.output and "groundstation serve MISSION" in result.output
    assert "Traceback" not in result.output
