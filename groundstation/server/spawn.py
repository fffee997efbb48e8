"""Start a station process for ``groundstation tui MISSION``: ``groundstation serve`` in a session of its own.

Its own session keeps it out of the terminal's signals (Ctrl-C, SIGHUP when the terminal closes), so the vehicles
stay supervised whatever happens to the TUI; started with ``--exit-when-idle`` it ends by itself once no client is
attached and nothing is armed. Its output goes to a file next to the flight log.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from groundstation.errors import GroundStationError
from groundstation.server.endpoint import station_listening

START_TIMEOUT_S = 60.0  # an emulator and MAVSDK's start-up included


def station_output_path(log_path: Path) -> Path:
    """Where a spawned station writes its events and errors: ``<flight log>.station.txt``."""
    return log_path.with_name(f"{log_path.stem}.station.txt")


def spawn_station(mission_path: Path, socket_path: Path, *, sim: bool, log_path: Path) -> subprocess.Popen[bytes]:
    """Start ``groundstation serve`` for the mission and wait until it listens on ``socket_path``."""
    output = station_output_path(log_path)
    output.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "groundstation", "serve", str(mission_path), "--socket", str(socket_path),
           "--log", str(log_path), "--exit-when-idle", *(["--sim"] if sim else [])]  # fmt: skip
    with output.open("ab") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, start_new_session=True)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not station_listening(socket_path):
        if proc.poll() is not None:
            last = output.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-1:]
            raise GroundStationError(f"the station did not start: {last[0] if last else proc.returncode}")
        if time.monotonic() > deadline:
            proc.terminate()
            raise GroundStationError(f"the station did not listen on {socket_path} within {START_TIMEOUT_S:g} s")
        time.sleep(0.1)
    return proc
