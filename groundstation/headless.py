"""``groundstation fly``: fly a mission without the TUI; progress on stderr at ~1 Hz, a summary at the end.

With ``--sim`` the emulator is started first as a **subprocess** (``python -m sim_stub``; groundstation never
imports it) for the mission's fleet, on the mission's ports when they are free (else on free ones), with the
mission's ``sim:`` start layout. Ctrl-C in flight aborts the mission: every vehicle holds, then a clean exit.
Exit code: 0 when every step was done, 1 when the mission failed or was refused, 2 when the vehicles could not be
reached (one error line naming them), 130 after Ctrl-C.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
from collections.abc import Awaitable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from groundstation.engine.commands import Command
from groundstation.engine.state import Event, StationSnapshot
from groundstation.engine.station import Station
from groundstation.errors import CommandRefused, GroundStationError
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.link.urls import parse_connection
from groundstation.mission.convert import flight_plan
from groundstation.mission.schema import Mission, Signing

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130
SIM_READY_TIMEOUT_S = 30.0
PX4_SITL_HOME = (47.397742, 8.545594, 488.0)
QUIET_CHECK_S = 1.2  # listen this long on the mission's ports before starting an emulator there
PORT_RANGE = (20000, 32000)  # below Linux's ephemeral range
SIM_PORTS_ENV = "GROUNDSTATION_SIM_PORTS"  # "LOW-HIGH": where --sim draws its free ports instead of PORT_RANGE


def with_gcs_ports(mission: Mission, gcs_base_port: int) -> Mission:
    """The mission with vehicle i listening on ``udpin://127.0.0.1:<gcs_base_port + i>``."""
    fleet = [v.model_copy(update={"connection": f"udpin://127.0.0.1:{gcs_base_port + i}"})
             for i, v in enumerate(mission.fleet)]  # fmt: skip
    return mission.model_copy(update={"fleet": fleet})


def _ports_free(ports: list[int], *, quiet_s: float = 0.0) -> bool:
    """True when every UDP port can be bound on 127.0.0.1 and (``quiet_s`` > 0) nobody sends to any of them
    for that long: another emulator may already be sending to a port nobody listens on (MAVLink heartbeats: 1 Hz)."""
    socks: list[socket.socket] = []
    try:
        for port in ports:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(sock)
            sock.bind(("127.0.0.1", port))
        if quiet_s > 0:
            readable, _, _ = select.select(socks, [], [], quiet_s)
            return not readable
    except OSError:
        return False
    finally:
        for sock in socks:
            sock.close()
    return True


def sim_port_range() -> tuple[int, int]:
    """(low, high) of the ports ``--sim`` draws from: ``GROUNDSTATION_SIM_PORTS`` or ``PORT_RANGE``. Processes that
    start emulators at once (test workers) each get a range of their own: a block found free may stay unbound
    for a while, and another process would find it free too."""
    text = os.environ.get(SIM_PORTS_ENV, "").strip()
    if not text:
        return PORT_RANGE
    match = re.fullmatch(r"(\d+)-(\d+)", text)
    if match is None or not 1024 <= int(match[1]) < int(match[2]) <= 65536:
        raise GroundStationError(f"{SIM_PORTS_ENV}={text!r}: expected LOW-HIGH within 1024-65536, e.g. 20000-24000")
    return int(match[1]), int(match[2])


def free_udp_block(n: int, *, avoid: set[int] = frozenset()) -> int:  # type: ignore[assignment]
    """First port of ``n`` consecutive free UDP ports on 127.0.0.1 (none of them in ``avoid``), drawn from
    :func:`sim_port_range`."""
    rng = random.Random()
    low, high = sim_port_range()
    for _ in range(200):
        base = rng.randrange(low, high - n)
        block = list(range(base, base + n))
        if not avoid.intersection(block) and _ports_free(block, quiet_s=0.05):
            return base
    raise GroundStationError(f"no {n} consecutive free UDP ports found on 127.0.0.1")


def _mission_gcs_base(mission: Mission) -> int | None:
    """The mission's first udpin port when the fleet listens on consecutive local ports, else None."""
    ports = [parse_connection(v.connection).listen_port for v in mission.fleet]
    if None in ports or ports != list(range(ports[0], ports[0] + len(ports))):  # type: ignore[operator]
        return None
    return ports[0]


def sim_command(
    mission: Mission, gcs_base_port: int, vehicle_base_port: int, truth_log: Path | None
) -> list[str]:
    """``python -m sim_stub ...`` for the mission's fleet (system ids must be consecutive)."""
    ids = [v.system_id for v in mission.fleet]
    if ids != list(range(ids[0], ids[0] + len(ids))):
        raise GroundStationError(f"--sim needs consecutive system ids in the fleet, got {ids}")
    sim = mission.sim
    if sim.home is not None:
        home = (sim.home.lat_deg, sim.home.lon_deg, sim.home.alt_m)
    elif mission.origin is not None:
        home = (mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    else:
        home = PX4_SITL_HOME
    layout = ";".join(f"{n:g},{e:g}" for n, e in sim.start_offsets_ne_m) if sim.start_offsets_ne_m else (
        f"line:{sim.start_spacing_m:g}")  # fmt: skip
    cmd = [sys.executable, "-m", "sim_stub", "--vehicles", str(len(ids)), "--gcs-base-port", str(gcs_base_port),
           "--vehicle-base-port", str(vehicle_base_port), "--sysid-offset", str(ids[0] - 1),
           "--home", ",".join(f"{x:.7f}" for x in home), "--layout", layout, "--quiet",
           "--parent-pid", str(os.getpid())]  # fmt: skip  (it exits when this process dies, however)
    if truth_log is not None:
        cmd += ["--truth-log", str(truth_log)]
    return cmd


@contextmanager
def sim_subprocess(
    cmd: list[str], vehicles: int, signing: Signing | None = None
) -> Iterator[subprocess.Popen[str]]:
    """Start the emulator, wait until every vehicle is ready, and always stop it (SIGINT, then kill).

    The mission's signing key goes to the emulator in its environment, never on its command line (``ps`` shows
    that)."""
    env = None if signing is None else {**os.environ, "SIM_STUB_SIGNING_KEY": signing.key_bytes().hex()}
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )  # fmt: skip  (own session: Ctrl-C is ours)
    try:
        ready = 0
        assert proc.stdout is not None
        for line in proc.stdout:
            ready += line.startswith("vehicle ")
            if ready >= vehicles:
                break
        if ready < vehicles:
            err = proc.stderr.read() if proc.stderr else ""
            raise GroundStationError(
                f"the emulator did not start: {err.strip().splitlines()[-1:] or proc.poll()}"
            )
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


@contextmanager
def emulated(mission: Mission) -> Iterator[tuple[Mission, subprocess.Popen[str]]]:
    """Start the emulator subprocess for the mission's fleet on free ports; yield the mission pointed at it and
    the emulator's process (as ``fly --sim``, for ``serve --sim`` and the benchmarks)."""
    n = len(mission.fleet)
    gcs_base = free_udp_block(n)
    vehicle_base = free_udp_block(n, avoid=set(range(gcs_base, gcs_base + n)))
    mission = with_gcs_ports(mission, gcs_base)
    with sim_subprocess(sim_command(mission, gcs_base, vehicle_base, None), n, mission.signing) as proc:
        yield mission, proc


def progress_line(snap: StationSnapshot) -> str:
    """One ~1 Hz progress line: mission step, formation error, min separation, loop lateness."""

    def metres(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f} m"

    lo = snap.loop
    return (f"{snap.mission_state:8} {snap.mission_step or '-':32} formation error {metres(snap.formation_error_m):>8}"
            f"  min sep {metres(snap.min_separation_m):>8}  loop p99 {lo.lateness_p99_s * 1e3:5.1f} ms"
            f" ({lo.overruns} overruns)")  # fmt: skip


async def fly_mission(
    mission: Mission, *, log_path: Path | None, progress: TextIO | None
) -> tuple[int, dict[str, Any]]:
    """Connect, run the mission, report progress; (exit code, summary). Ctrl-C: all hold, clean exit."""
    loop = asyncio.get_running_loop()
    interrupted = asyncio.Event()
    loop.add_signal_handler(signal.SIGINT, interrupted.set)
    printer = _Printer(progress)
    try:
        async with Station(flight_plan(mission), log_path=log_path, on_event=printer,
                           link_factory=MavsdkFleetLink) as station:
            if await _unless_interrupted(interrupted, printer.connecting(station.connect())):
                await station.run_mission()
                waiter = asyncio.ensure_future(station.wait_mission())
                while not await _unless_interrupted(interrupted, asyncio.shield(waiter), timeout_s=1.0):
                    if interrupted.is_set():
                        await station.abort_mission()
                        break
                    if progress is not None:
                        print(progress_line(station.snapshot()), file=progress, flush=True)
                await waiter
            result = station.mission_result()
            fleet = None
            if not result.ok and result.state != "idle" and not interrupted.is_set():  # left in a stated safe state
                secure = asyncio.ensure_future(station.secure_fleet())
                if await _unless_interrupted(interrupted, secure):
                    fleet = secure.result()
                else:
                    fleet = "interrupted while securing the fleet: vehicles in the air hold"
            summary = {**asdict(result), "interrupted": interrupted.is_set(), "fleet": fleet,
                       "loop": asdict(station.snapshot().loop),
                       "log": None if log_path is None else str(log_path)}  # fmt: skip
    finally:
        loop.remove_signal_handler(signal.SIGINT)
    if interrupted.is_set() and result.state == "idle":
        summary["reason"] = "interrupted before the flight"
    code = EXIT_INTERRUPTED if interrupted.is_set() else EXIT_OK if result.ok else EXIT_FAILED
    return code, summary


async def _unless_interrupted(
    interrupted: asyncio.Event, awaitable: Awaitable[Any], timeout_s: float | None = None
) -> bool:
    """Await ``awaitable`` unless Ctrl-C comes first (or ``timeout_s`` passes): True when it finished (its error
    is raised), False when interrupted or timed out (it is cancelled; a shielded one goes on)."""
    task = asyncio.ensure_future(awaitable)
    stop = asyncio.ensure_future(interrupted.wait())
    await asyncio.wait({task, stop}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    stop.cancel()
    if not task.done():
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return False
    task.result()
    return True


class _Printer:
    """Events to stderr (MAVSDK's connection chatter left out).

    A refused connect is the one failure that leaves ``fly`` as an error (the CLI prints it, with the missing
    vehicles), so its event is not printed as well: events during :meth:`connecting` wait until the connect ends.
    """

    def __init__(self, stream: TextIO | None) -> None:
        self._stream = stream
        self._held: list[Event] | None = None

    def __call__(self, event: Event) -> None:
        if self._held is not None:
            self._held.append(event)
        else:
            self._show(event)

    async def connecting(self, connect: Awaitable[None]) -> None:
        """Await ``connect``; on CommandRefused drop the event saying the same, then print the rest."""
        self._held = []
        dropped = None
        try:
            await connect
        except CommandRefused as exc:
            dropped = exc.reason
            raise
        finally:
            held, self._held = self._held, None
            for event in held:
                if not (event.level == "error" and event.text == dropped):
                    self._show(event)

    def _show(self, event: Event) -> None:
        if self._stream is None or (event.kind == "link" and event.level == "info"):
            return
        who = (
            f"vehicle {event.system_id}: "
            if event.system_id is not None and str(event.system_id) not in event.text
            else ""
        )
        print(f"[{event.level}] {who}{event.text}", file=self._stream, flush=True)


def run_fly(
    mission: Mission,
    *,
    sim: bool,
    json_out: bool,
    log_path: Path | None,
    gcs_base_port: int | None,
    sim_truth_log: Path | None = None,
    out: TextIO = sys.stdout,
    err: TextIO = sys.stderr,
) -> int:
    """The ``fly`` command's body; returns the exit code. GroundStationError is left to the CLI to print."""
    if gcs_base_port is not None:
        mission = with_gcs_ports(mission, gcs_base_port)
    if not sim:
        code, summary = asyncio.run(fly_mission(mission, log_path=log_path, progress=err))
    else:
        n = len(mission.fleet)
        base = gcs_base_port or _mission_gcs_base(mission)
        if base is None or not _ports_free(list(range(base, base + n)), quiet_s=QUIET_CHECK_S):
            base = free_udp_block(n)
            mission = with_gcs_ports(mission, base)
        vehicle_base = free_udp_block(n, avoid=set(range(base, base + n)))
        with sim_subprocess(sim_command(mission, base, vehicle_base, sim_truth_log), n, mission.signing):
            code, summary = asyncio.run(fly_mission(mission, log_path=log_path, progress=err))
    if json_out:
        print(json.dumps(summary), file=out)
    else:
        print(_summary_text(summary), file=out)
    return code


async def recover(mission: Mission, command: str, *, err: TextIO, landed_timeout_s: float = 60.0) -> int:
    """``groundstation land|hold|rtl``: connect to the mission's fleet (already flying, e.g. after a ``fly`` that
    failed) and send ``command`` to every vehicle in the air that can hear; ``land`` waits until they are down.
    Exit code 0 when every vehicle in the air took it, 1 when one could not (named on stderr)."""
    async with Station(flight_plan(mission), on_event=_Printer(err), link_factory=MavsdkFleetLink) as station:
        await station.connect()
        cmd = Command(command)
        reason = station.check(cmd)
        if reason is not None:
            print(f"{command}: {reason}", file=err, flush=True)
            return EXIT_OK if reason == "no vehicle in air" else EXIT_FAILED
        try:
            await getattr(station, cmd.method)()
            if cmd is Command.LAND:
                await station.wait_landed(landed_timeout_s)
        except CommandRefused as exc:
            print(f"{command} failed: {exc.reason}", file=err, flush=True)
            return EXIT_FAILED
    return EXIT_OK


def _summary_text(s: dict[str, Any]) -> str:
    def fmt(x: float | None, unit: str) -> str:
        return "-" if x is None else f"{x:.2f} {unit}"

    head = "interrupted: all vehicles hold" if s["interrupted"] else f"mission {s['state']}: {s['reason']}"
    return (f"{head}\n  steps {s['steps_done']}/{s['steps_total']} in {s['duration_s']:.1f} s; "
            f"min separation {fmt(s['min_separation_m'], 'm')}; max formation error (settled) "
            f"{fmt(s['max_formation_error_m'], 'm')}; loop p99 lateness {s['loop']['lateness_p99_s'] * 1e3:.1f} ms, "
            f"{s['loop']['overruns']} overruns" + (f"\n  fleet: {s['fleet']}" if s.get("fleet") else "")
            + (f"\n  flight log: {s['log']}" if s["log"] else ""))  # fmt: skip
