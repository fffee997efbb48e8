"""``groundstation tui``: the operator screen as a client of a station process (``groundstation serve``).

``tui MISSION [--sim]`` starts that process (and it the emulator) and attaches; ``tui --attach`` attaches to one
already running. Quitting, crashing or losing the terminal leaves the station running: it keeps the vehicles safe
(all hold, then land or RTL without an operator) and ends by itself once nothing is armed and nobody is attached.
"""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from groundstation.server.client import StationClient
from groundstation.server.endpoint import station_listening
from groundstation.server.spawn import spawn_station
from groundstation.tui.app import REFRESH_HZ, GroundStationApp


async def attach_tui(socket_path: Path) -> None:
    """Attach to the station on ``socket_path`` and show the TUI until the operator quits."""
    async with StationClient(socket_path, rate_hz=REFRESH_HZ) as station:
        app = GroundStationApp(station)
        app.title = f"groundstation - {station.mission}"
        await app.run_async()


def run_tui(mission_path: Path | None, socket_path: Path, *, sim: bool = False, log_path: Path | None = None) -> None:
    """With ``mission_path``: start a station for it first (``log_path`` its flight log); then attach."""
    if mission_path is not None:
        assert log_path is not None
        spawn_station(mission_path, socket_path, sim=sim, log_path=log_path)
    asyncio.run(attach_tui(socket_path))
    if station_listening(socket_path):
        print(f"the station goes on serving on {socket_path} (it ends once nothing is armed and nobody is "
              "attached); re-attach with `groundstation tui --attach`", file=sys.stderr)  # fmt: skip
