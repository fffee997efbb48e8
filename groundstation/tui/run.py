"""``groundstation tui``: the operator screen over the same engine ``fly`` uses, optionally on the emulator."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from groundstation.headless import free_udp_block, sim_command, sim_subprocess, with_gcs_ports
from groundstation.mission.schema import Mission
from groundstation.station import Station
from groundstation.tui.app import GroundStationApp
from groundstation.tui.engine import EngineThread


@contextmanager
def emulated(mission: Mission) -> Iterator[Mission]:
    """Start the emulator subprocess for the mission's fleet (as ``fly --sim``) on free ports; yield the mission
    pointed at it."""
    n = len(mission.fleet)
    gcs_base = free_udp_block(n)
    vehicle_base = free_udp_block(n, avoid=set(range(gcs_base, gcs_base + n)))
    mission = with_gcs_ports(mission, gcs_base)
    with sim_subprocess(sim_command(mission, gcs_base, vehicle_base, None), n, mission.signing):
        yield mission


def run_tui(mission: Mission, *, sim: bool = False, log_path: Path | None = None) -> None:
    """Open the TUI until the operator quits; leaving the station brings vehicles in offboard into HOLD."""
    if sim:
        with emulated(mission) as simulated:
            _run(simulated, log_path)
    else:
        _run(mission, log_path)


def _run(mission: Mission, log_path: Path | None) -> None:
    with EngineThread(lambda: Station(mission, log_path=log_path)) as engine:
        app = GroundStationApp(engine)
        app.title = f"groundstation - {mission.name}"
        app.run()
