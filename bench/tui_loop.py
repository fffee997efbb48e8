"""Control-loop lateness with and without the TUI open, 4 emulated vehicles flying in formation.

Each mode starts the emulator as ``groundstation tui --sim`` does (a ``python -m sim_stub`` subprocess), connects,
arms, takes off, starts formation flight and flies for ``--duration`` seconds. Lateness is that of every control
tick while flying in formation, read from the flight log; overruns are ``snapshot().loop``'s (whole session,
including the TUI's start-up). Modes:

* ``no-tui``: the engine on its own thread (as under the TUI), nothing drawing;
* ``tui``: the same plus the Textual app (headless driver, full rendering at the TUI's refresh rate);
* ``tui-same-loop``: the app and the Station sharing one event loop (what the engine thread avoids).

    python bench/tui_loop.py [--duration 20] [--size 100x30] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.mission.loader import load_mission
from groundstation.mission.schema import Mission
from groundstation.state import StationSnapshot
from groundstation.station import Station
from groundstation.tui import GroundStationApp, StationView
from groundstation.tui.engine import EngineThread
from groundstation.tui.run import emulated

MISSION = Path(__file__).resolve().parent.parent / "missions" / "demo.yaml"
MODES = ("no-tui", "tui", "tui-same-loop")


async def _wait(station: StationView, command: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while (reason := station.check(command)) is not None:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{command} still refused after {timeout_s:g} s: {reason}")
        await asyncio.sleep(0.1)


async def _fly(station: Any, duration_s: float) -> tuple[float, float, float]:
    """Connect, arm, take off, fly in formation for ``duration_s``.

    Returns (start, end) of the formation flight on the station's clock and the process CPU seconds used then.
    """
    await station.connect()
    await _wait(station, "arm")
    await station.arm()
    await station.takeoff()
    await _wait(station, "formation_start")
    await station.start_formation()
    start_s, cpu0 = time.monotonic(), time.process_time()
    await asyncio.sleep(duration_s)
    return start_s, time.monotonic(), time.process_time() - cpu0


def _lateness_ms(log_path: Path, start_s: float, end_s: float) -> np.ndarray:
    """Lateness of each control tick logged between ``start_s`` and ``end_s``, milliseconds."""
    with log_path.open(encoding="utf-8") as f:
        ticks = [json.loads(line) for line in f if '"tick"' in line]
    return np.array(
        [1e3 * t["lateness_s"] for t in ticks if t.get("type") == "tick" and start_s <= t["t"] <= end_s]
    )


async def _session(
    station: Any, with_tui: bool, duration_s: float, size: tuple[int, int]
) -> tuple[float, float, float]:
    if not with_tui:
        return await _fly(station, duration_s)
    async with GroundStationApp(station).run_test(size=size):
        return await _fly(station, duration_s)


def measure(mode: str, mission: Mission, duration_s: float, size: tuple[int, int]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp, emulated(mission) as flown:
        log_path = Path(tmp) / "flight.jsonl"
        if mode == "tui-same-loop":

            async def same_loop() -> tuple[tuple[float, float, float], StationSnapshot]:
                async with Station(flown, log_path=log_path) as station:
                    window = await _session(station, True, duration_s, size)
                    return window, station.snapshot()

            (start_s, end_s, cpu_s), snap = asyncio.run(same_loop())
        else:
            with EngineThread(lambda: Station(flown, log_path=log_path)) as engine:
                start_s, end_s, cpu_s = asyncio.run(_session(engine, mode == "tui", duration_s, size))
                snap = engine.snapshot()
        late = _lateness_ms(log_path, start_s, end_s)
    return {
        "ticks_in_formation": int(late.size),
        "lateness_p50_ms": round(float(np.percentile(late, 50)), 2),
        "lateness_p99_ms": round(float(np.percentile(late, 99)), 2),
        "lateness_max_ms": round(float(late.max()), 2),
        "ticks_late_over_10ms": int((late > 10).sum()),
        "overruns_whole_session": snap.loop.overruns,
        "cpu_pct_while_flying": round(100 * cpu_s / duration_s, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of formation flight per mode")
    parser.add_argument("--size", default="100x30", help="terminal size of the TUI, COLSxROWS")
    parser.add_argument(
        "--modes", default=",".join(MODES), help=f"comma-separated subset of {', '.join(MODES)}"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    cols, rows = (int(x) for x in args.size.lower().split("x"))
    mission = load_mission(MISSION)
    results = {m: measure(m, mission, args.duration, (cols, rows)) for m in args.modes.split(",")}
    if args.json:
        print(json.dumps({"duration_s": args.duration, "size": args.size, "modes": results}))
        return
    print(f"control loop at {mission.rate_hz:g} Hz, {args.duration:g} s in formation, TUI {args.size}")
    print(
        f"{'mode':<14} {'ticks':>5} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'>10 ms':>6} {'overruns':>8} {'CPU %':>6}"
    )
    for mode, r in results.items():
        print(f"{mode:<14} {r['ticks_in_formation']:>5} {r['lateness_p50_ms']:>7.2f} {r['lateness_p99_ms']:>7.2f}"
              f" {r['lateness_max_ms']:>7.2f} {r['ticks_late_over_10ms']:>6} {r['overruns_whole_session']:>8}"
              f" {r['cpu_pct_while_flying']:>6.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
