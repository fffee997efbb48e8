"""Speed of the lockstep simulation (``groundstation simulate MISSION --vehicles px4``): simulated seconds per CPU
second of this process (``time.process_time``: other processes on the machine do not count), in total and per part.

Parts (each one's own CPU time, what it calls in another part excluded):

- emulator physics: ``SwarmEngine.tick`` (vehicle controllers, kinematics, estimate errors, geodetic report);
- emulator telemetry: the vehicles' stream scheduling and encoding (``Telemetry.tick``) and datagram batching
  (``SwarmEngine._flush``);
- emulator receive: setpoints and commands the vehicles parse and handle (``SwarmEngine.receive``);
- link decoding: the station's ``LockstepLink`` decoding telemetry datagrams (``LockstepLink._receive``);
- station tick: ``Station._tick`` (telemetry snapshot, failsafes, guidance with the safety filter and the law,
  setpoints out);
- virtual loop and the rest: everything else (the event loop's scheduling, timers, the station's coroutines, the
  truth recorder).

The total is measured on a run without instrumentation; the parts on a second run with it (the timers' own cost
goes to the parts they wrap). Each part's figure "x" is simulated seconds per CPU second of that part alone.

Usage: python bench/lockstep_speed.py [MISSION] [--seed S] [--response px4|fast] [--repeats N] [--json]
Target (issue 8): >= 50x real time for 4 vehicles (the demo: ``missions/demo.yaml``). Measured: ~30x (79.5 s
simulated in 2.45-2.7 s of CPU on an idle 2-core machine; station tick ~53 %, physics ~15 %, the rest ~16 %),
20-23x before the emulator's physics were compiled (numba). On a slower shared machine (2026-12-17): 19-23x
before the safety filter's rows were compiled (station tick 2.10 s of CPU), 21-24x after (1.78 s).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from collections.abc import Callable, Iterator
from typing import Any

from groundstation.engine.station import Station
from groundstation.mission.loader import load_mission
from groundstation.sim.lockstep import run_lockstep
from groundstation.sim.lockstep_link import LockstepLink
from sim_stub.swarm import SwarmEngine
from sim_stub.telemetry import Telemetry

#: part -> the (class, method name) pairs whose own CPU time it is
PARTS: dict[str, tuple[tuple[type, str], ...]] = {
    "emulator physics": ((SwarmEngine, "tick"),),
    "emulator telemetry": ((Telemetry, "tick"), (SwarmEngine, "_flush")),
    "emulator receive": ((SwarmEngine, "receive"),),
    "link decoding": ((LockstepLink, "_receive"),),
    "station tick": ((Station, "_tick"),),
}
REST = "virtual loop and the rest"


@contextlib.contextmanager
def instrumented() -> Iterator[dict[str, float]]:
    """While active, the CPU seconds spent in each part (exclusive of nested parts), by part name."""
    cpu = dict.fromkeys(PARTS, 0.0)
    nested: list[float] = []  # CPU time of the parts called by each active part
    clock = time.process_time

    def timed(fn: Callable[..., Any], part: str) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            nested.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                spent = clock() - t0
                cpu[part] += spent - nested.pop()
                if nested:
                    nested[-1] += spent

        return wrapper

    originals = [(cls, name, cls.__dict__[name]) for targets in PARTS.values() for cls, name in targets]
    try:
        for part, targets in PARTS.items():
            for cls, name in targets:
                setattr(cls, name, timed(cls.__dict__[name], part))
        yield cpu
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)


def measure(mission_path: str, seed: int, response: str, repeats: int) -> dict[str, Any]:
    """The best of ``repeats`` uninstrumented runs (CPU s), then one instrumented run split into parts."""
    mission = load_mission(mission_path, flight=True)
    run_lockstep(mission, seed=seed, response=response)  # warm-up: lazy imports, caches
    runs = []
    for _ in range(repeats):
        c0 = time.process_time()
        result = run_lockstep(mission, seed=seed, response=response)
        runs.append(time.process_time() - c0)
    simulated_s = result.simulated_s
    with instrumented() as parts:
        c0 = time.process_time()
        run_lockstep(mission, seed=seed, response=response)
        instrumented_s = time.process_time() - c0
    parts[REST] = instrumented_s - sum(parts.values())
    cpu_s = min(runs)
    return {
        "mission": mission.name, "vehicles": len(mission.fleet), "response": response, "seed": seed,
        "ok": result.ok, "simulated_s": round(simulated_s, 3), "cpu_s": round(cpu_s, 3),
        "cpu_runs_s": [round(x, 3) for x in runs], "speedup": round(simulated_s / cpu_s, 1),
        "instrumented_cpu_s": round(instrumented_s, 3),
        "parts": {name: {"cpu_s": round(s, 3), "share_pct": round(100 * s / instrumented_s, 1),
                         "speedup": round(simulated_s / s, 1) if s > 0 else None}
                  for name, s in parts.items()},
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mission", nargs="?", default="missions/demo.yaml")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--response", choices=("px4", "fast"), default="px4")
    parser.add_argument("--repeats", type=int, default=3, help="uninstrumented runs (the fastest counts)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args(argv)
    report = measure(args.mission, args.seed, args.response, max(1, args.repeats))
    if args.json:
        print(json.dumps(report))
        return
    print(f"{report['mission']}: {report['vehicles']} vehicles ({report['response']}), seed {report['seed']}, "
          f"{'done' if report['ok'] else 'NOT done'}: {report['simulated_s']:.1f} s simulated in "
          f"{report['cpu_s']:.2f} s CPU (runs {report['cpu_runs_s']}) = {report['speedup']:.1f}x real time")
    print(f"parts (instrumented run, {report['instrumented_cpu_s']:.2f} s CPU):")
    for name, p in report["parts"].items():
        x = "-" if p["speedup"] is None else f"{p['speedup']:.0f}x"
        print(f"  {name:27s} {p['cpu_s']:6.2f} s CPU {p['share_pct']:5.1f} %  {x:>6s} alone")


if __name__ == "__main__":
    main()
