"""Control-loop ticks with and without a TUI, 4 emulated vehicles flying in formation (issue 12's isolation target).

Each mode starts the emulator as ``groundstation tui --sim`` does, connects, arms, takes off, starts formation
flight and flies for ``--duration`` seconds, changing shape every 15 s. Lateness and the gaps between ticks are
those of every control tick while flying in formation, read from the flight log (the station's monotonic clock,
the same in every process). Modes:

* ``headless``: the station process (``groundstation serve --sim``) driven by a bare client, nothing drawing;
* ``tui``: the same with the TUI attached as a client in this process (headless driver, full rendering at the
  TUI's refresh rate): what ``groundstation tui`` does.

Target: ``tui`` within 1 ms of ``headless`` at p99 and no gap above 100 ms over ``--long`` (10 minutes).

    python bench/tui_loop.py [--duration 30 | --long] [--size 100x30] [--modes headless,tui] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.mission.loader import load_mission
from groundstation.server.client import StationClient
from groundstation.server.endpoint import station_listening
from groundstation.tui import GroundStationApp, StationView

MISSION = Path(__file__).resolve().parent.parent / "missions" / "demo.yaml"
MODES = ("headless", "tui")
SHAPE_EVERY_S = 15.0
LONG_S = 600.0


async def _wait(station: StationView, command: str, timeout_s: float = 45.0) -> None:
    deadline = time.monotonic() + timeout_s
    while (reason := station.check(command)) is not None:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{command} still refused after {timeout_s:g} s: {reason}")
        await asyncio.sleep(0.1)


async def _fly(station: Any, duration_s: float) -> tuple[float, float]:
    """Connect, arm, take off, fly in formation for ``duration_s`` (a new shape every 15 s); (start, end)."""
    await station.connect()
    for command, call in (("arm", station.arm), ("takeoff", station.takeoff),
                          ("formation_start", station.start_formation)):  # fmt: skip
        await _wait(station, command)
        await call()
    start_s = time.monotonic()
    for shape in itertools.cycle(("triangle", "line", "square")):
        left = start_s + duration_s - time.monotonic()
        if left <= 0:
            break
        await asyncio.sleep(min(SHAPE_EVERY_S, left))
        if left > SHAPE_EVERY_S:
            await station.set_formation(shape)
    return start_s, time.monotonic()


def _ticks(log_path: Path, start_s: float, end_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(tick times s, lateness ms) of the control ticks logged between ``start_s`` and ``end_s``."""
    with log_path.open(encoding="utf-8") as f:
        ticks = [json.loads(line) for line in f if '"tick"' in line]
    ticks = [t for t in ticks if t.get("type") == "tick" and start_s <= t["t"] <= end_s]
    return np.array([t["t"] for t in ticks]), np.array([1e3 * t["lateness_s"] for t in ticks])


@contextmanager
def _station_process(log_path: Path, socket_path: Path) -> Iterator[None]:
    cmd = [sys.executable, "-m", "groundstation", "serve", str(MISSION), "--sim", "--socket", str(socket_path),
           "--log", str(log_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not station_listening(socket_path):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the station process did not start")
            time.sleep(0.1)
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=60)


@asynccontextmanager
async def _maybe_tui(station: StationView, size: tuple[int, int] | None) -> AsyncIterator[None]:
    if size is None:
        yield
        return
    async with GroundStationApp(station).run_test(size=size):
        yield


async def _client_session(socket_path: Path, duration_s: float, size: tuple[int, int] | None) -> tuple[float, float]:
    async with StationClient(socket_path) as client, _maybe_tui(client, size):
        return await _fly(client, duration_s)


def measure(mode: str, duration_s: float, size: tuple[int, int]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        log_path, socket_path = Path(tmp) / "flight.jsonl", Path(tmp) / "station.sock"
        with _station_process(log_path, socket_path):
            start_s, end_s = asyncio.run(_client_session(socket_path, duration_s, size if mode == "tui" else None))
        times, late = _ticks(log_path, start_s, end_s)
    gaps = np.diff(times) * 1e3
    return {
        "ticks_in_formation": int(late.size),
        "lateness_p50_ms": round(float(np.percentile(late, 50)), 2),
        "lateness_p99_ms": round(float(np.percentile(late, 99)), 2),
        "lateness_max_ms": round(float(late.max()), 2),
        "largest_gap_ms": round(float(gaps.max()), 1),
        "gaps_over_100ms": int((gaps > 100).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of formation flight per mode")
    parser.add_argument("--long", action="store_true", help=f"fly {LONG_S:g} s per mode (the issue's target)")
    parser.add_argument("--size", default="100x30", help="terminal size of the TUI, COLSxROWS")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated subset of {', '.join(MODES)}")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    duration_s = LONG_S if args.long else args.duration
    cols, rows = (int(x) for x in args.size.lower().split("x"))
    results = {m: measure(m, duration_s, (cols, rows)) for m in args.modes.split(",")}
    if args.json:
        print(json.dumps({"duration_s": duration_s, "size": args.size, "modes": results}))
        return
    rate_hz = load_mission(MISSION).rate_hz
    print(f"control loop at {rate_hz:g} Hz, {duration_s:g} s in formation, TUI {args.size}")
    print(f"{'mode':<15} {'ticks':>6} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'max gap ms':>10} {'gaps>100':>8}")
    for mode, r in results.items():
        print(f"{mode:<15} {r['ticks_in_formation']:>6} {r['lateness_p50_ms']:>7.2f} {r['lateness_p99_ms']:>7.2f}"
              f" {r['lateness_max_ms']:>7.2f} {r['largest_gap_ms']:>10.1f} {r['gaps_over_100ms']:>8}")  # fmt: skip


if __name__ == "__main__":
    main()
