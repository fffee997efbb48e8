"""The station's side of the control API: ``groundstation serve`` runs the engine headless behind a Unix socket.

Everything here runs on the engine's own event loop (the one the fixed-rate loop runs on), in a process where no
screen draws. Clients never block it: messages to them are written without waiting (``drain``) and a client
that stops reading is dropped once its backlog passes :data:`MAX_BACKLOG_BYTES`. Commands a client sent run to
their end even when it goes away.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Self, TextIO

from groundstation.engine.commands import Command
from groundstation.engine.state import Event
from groundstation.engine.station import Station
from groundstation.errors import CommandRefused, GroundStationError
from groundstation.headless import emulated
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.mission.convert import flight_plan
from groundstation.mission.schema import Mission
from groundstation.server.endpoint import claim_socket_path
from groundstation.server.protocol import (
    COMMAND_METHODS,
    MAX_LINE_BYTES,
    PER_VEHICLE,
    ProtocolError,
    check_key,
    decode,
    encode,
    event_to_wire,
    snapshot_to_wire,
)

HISTORY = 2000  # events kept for clients attaching later
MAX_BACKLOG_BYTES = 1024 * 1024  # unsent bytes to one client before it is dropped
RATE_HZ_RANGE = (0.5, 30.0)  # snapshot rates a client may ask for
ATTACH_TIMEOUT_S = 5.0
WATCH_PERIOD_S = 0.25
PUSH_PHASE = 0.5  # snapshots go out half a tick period after a tick started
IDLE_EXIT_S = 5.0  # with exit_when_idle: no client and nothing armed this long ends the station
FIRST_CLIENT_WAIT_S = 60.0  # the same before any client attached (the TUI that started it is on its way)


class EventHistory:
    """Every event of the station, numbered; appended from any thread (the link reports from MAVSDK's)."""

    def __init__(self, maxlen: int = HISTORY) -> None:
        self._events: collections.deque[tuple[int, Event]] = collections.deque(maxlen=maxlen)
        self._numbers = itertools.count()

    def append(self, event: Event) -> None:
        self._events.append((next(self._numbers), event))

    def since(self, number: int) -> tuple[list[Event], int]:
        """Events numbered above ``number`` (all: -1) and the number of the last one."""
        new = [(n, e) for n, e in list(self._events) if n > number]
        return [e for _, e in new], new[-1][0] if new else number


class OperatorWatch:
    """No client attached while a vehicle is airborne: every vehicle holds at once; after ``after_s`` still
    without one, all land (or RTL). With ``exit_when_idle``, ``idle`` is set once nobody is attached and nothing
    is armed for :data:`IDLE_EXIT_S` (:data:`FIRST_CLIENT_WAIT_S` before the first client)."""

    def __init__(self, station: Station, *, after_s: float, action: str, exit_when_idle: bool,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self._station, self._after_s, self._action, self._clock = station, after_s, action, clock
        self._exit_when_idle = exit_when_idle
        self.clients = 0
        self.idle = asyncio.Event()
        self._alone_since: float | None = None  # airborne without a client since then
        self._acted = False
        self._idle_since: float | None = None
        self._ever_attached = False

    def attached(self) -> None:
        self.clients += 1
        self._ever_attached = True
        held = " (the vehicles stay in hold until commanded)" if self._alone_since is not None else ""
        self._station.note("info", f"client attached ({self.clients} attached){held}")
        self._alone_since, self._acted = None, False

    def detached(self) -> None:
        self.clients -= 1
        self._station.note("info", f"client left ({self.clients} attached)")

    async def run(self) -> None:
        while True:
            await asyncio.sleep(WATCH_PERIOD_S)
            await self.step()

    async def step(self) -> None:
        vehicles = self._station.snapshot().vehicles
        now = self._clock()
        if self._exit_when_idle:
            idle = self.clients == 0 and not any(v.armed or v.in_air for v in vehicles)
            self._idle_since = None if not idle else now if self._idle_since is None else self._idle_since
            wait_s = IDLE_EXIT_S if self._ever_attached else FIRST_CLIENT_WAIT_S
            if self._idle_since is not None and now - self._idle_since >= wait_s:
                self.idle.set()
        if self.clients or not any(v.in_air for v in vehicles):
            self._alone_since, self._acted = None, False
            return
        if self._alone_since is None:
            self._alone_since = now
            self._station.note("failsafe", f"no operator attached while airborne: all vehicles hold; "
                               f"{self._action} in {self._after_s:g} s unless one attaches", level="warning")  # fmt: skip
            await self._each_airborne(Command.HOLD)
        elif not self._acted and now - self._alone_since >= self._after_s:
            self._acted = True
            self._station.note("failsafe", f"no operator for {self._after_s:g} s: all vehicles {self._action}",
                               level="warning")  # fmt: skip
            await self._each_airborne(Command(self._action))

    async def _each_airborne(self, command: Command) -> None:
        """``command`` for the fleet, else (a vehicle lost refuses it for all) for each vehicle it applies to."""
        station = self._station
        method = getattr(station, command.method)
        targets: list[int | None] = [None] if station.check(command) is None else [
            v.system_id for v in station.snapshot().vehicles if station.check(command, v.system_id) is None]
        for system_id in targets:
            with contextlib.suppress(GroundStationError):  # the station reported it as an event
                await method(system_id)


class ControlServer:
    """The control endpoint of one station on a Unix socket (mode 0600); see ``protocol`` for the messages."""

    def __init__(self, station: Station, history: EventHistory, watch: OperatorWatch, path: Path,
                 *, sim_pid: int | None = None) -> None:  # fmt: skip
        self._station, self._history, self._watch, self.path = station, history, watch, path
        self._sim_pid = sim_pid
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._checks: tuple[int, dict[str, str | None]] | None = None  # (tick count, answers) shared by clients

    async def __aenter__(self) -> Self:
        claim_socket_path(self.path)
        umask = os.umask(0o177)  # the socket is created 0600: only this user may connect
        try:
            self._server = await asyncio.start_unix_server(self._client, path=str(self.path), limit=MAX_LINE_BYTES)
        finally:
            os.umask(umask)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def _spawn(self, coro: Any) -> asyncio.Task[Any]:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._tasks.add(asyncio.current_task())  # type: ignore[arg-type]
        pusher: asyncio.Task[None] | None = None
        try:
            first = await asyncio.wait_for(reader.readline(), ATTACH_TIMEOUT_S)
            if not first:
                return  # a probe (is anyone listening?) that closed at once
            attach = decode(first)
            if attach["type"] != "attach":
                raise ProtocolError(f"expected attach, got {attach['type']!r}")
            rate_hz = min(max(float(attach.get("rate_hz", 5.0)), RATE_HZ_RANGE[0]), RATE_HZ_RANGE[1])
            self._watch.attached()
            try:
                events, last = self._history.since(-1)
                writer.write(encode("hello", mission=self._station.plan.name, pid=os.getpid(),
                                    sim_pid=self._sim_pid, events=[event_to_wire(e) for e in events]))  # fmt: skip
                pusher = asyncio.ensure_future(self._push(writer, 1.0 / rate_hz, last))
                while line := await reader.readline():
                    message = decode(line)
                    if message["type"] != "command":
                        raise ProtocolError(f"unknown message type {message['type']!r}")
                    self._spawn(self._command(writer, message))
            finally:
                self._watch.detached()
        except ProtocolError as exc:
            writer.write(encode("error", error=str(exc)))
        except (OSError, ValueError, TimeoutError, asyncio.IncompleteReadError):
            pass  # the client went away, sent a line over the limit, or never attached
        finally:
            if pusher is not None:
                pusher.cancel()
            writer.close()
            self._tasks.discard(asyncio.current_task())  # type: ignore[arg-type]

    async def _push(self, writer: asyncio.StreamWriter, period_s: float, last: int) -> None:
        """Snapshots at the client's rate, with the events since the last one and the commands' availability;
        each sent mid-way between two control ticks, so that building it (~1-2 ms) never delays a tick."""
        station = self._station
        tick_s = 1.0 / station.plan.rate_hz
        while not writer.is_closing():
            snapshot = station.snapshot()
            events, last = self._history.since(last)
            writer.write(encode("snapshot", snapshot=snapshot_to_wire(snapshot), events=[event_to_wire(e) for e in events],
                                checks=self._availability(snapshot.loop.ticks)))  # fmt: skip
            if writer.transport.get_write_buffer_size() > MAX_BACKLOG_BYTES:
                writer.transport.abort()  # it stopped reading: drop it rather than hold its backlog
                return
            now = station.clock()
            due = now + period_s  # then moved on to the middle of a tick period (ticks: snapshot.time_s + k tick_s)
            due += (PUSH_PHASE * tick_s - (due - snapshot.time_s)) % tick_s
            await asyncio.sleep(due - now)

    def _availability(self, tick: int) -> dict[str, str | None]:
        """``Station.check`` of every command for the fleet, and of those aimed at one vehicle for each, computed
        once per control tick ``tick`` whatever the number of clients."""
        station = self._station
        if self._checks is None or self._checks[0] != tick:
            answers = {c.value: station.check(c) for c in Command}
            answers |= {check_key(c, s): station.check(c, s) for c in PER_VEHICLE for s in station.system_ids}
            self._checks = tick, answers
        return self._checks[1]

    async def _command(self, writer: asyncio.StreamWriter, message: dict[str, Any]) -> None:
        name, args = message.get("name"), message.get("args") or {}
        reply: dict[str, Any] = {"id": message.get("id"), "ok": False}
        if name not in COMMAND_METHODS or not isinstance(args, dict) or set(args) - set(COMMAND_METHODS[name]):
            reply["error"] = f"unknown command {name!r} with arguments {sorted(args)}"
        else:
            try:
                await getattr(self._station, name)(**args)
                reply["ok"] = True
            except CommandRefused as exc:
                reply.update(reason=exc.reason, system_id=exc.system_id, command=exc.command)
            except GroundStationError as exc:
                reply["error"] = str(exc)
            except Exception as exc:  # noqa: BLE001 - an engine bug is the client's answer, not the station's end
                reply["error"] = f"unexpected error {exc!r}"
                self._station.note("info", f"{name} failed: {exc!r}", level="error")
        if not writer.is_closing():
            writer.write(encode("result", **reply))


def _printer(stream: TextIO) -> Callable[[Event], None]:
    """Events to ``stream`` (MAVSDK's connection chatter left out); a closed terminal is not an error."""

    def show(event: Event) -> None:
        if event.kind == "link" and event.level == "info":
            return
        with contextlib.suppress(OSError, ValueError):
            print(f"[{event.level}] {event.text}", file=stream, flush=True)

    return show


async def serve(mission: Mission, path: Path, *, log_path: Path | None, exit_when_idle: bool = False,
                sim_pid: int | None = None, err: TextIO = sys.stderr) -> None:  # fmt: skip
    """Run the station behind its control endpoint until SIGINT/SIGTERM (or, with ``exit_when_idle``, until
    nobody is attached and nothing is armed for a while). SIGHUP is ignored: the station outlives its terminal."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    history, show = EventHistory(), _printer(err)

    def record(event: Event) -> None:
        history.append(event)
        show(event)

    limits = mission.limits
    try:
        async with Station(flight_plan(mission), log_path=log_path, on_event=record,
                           link_factory=MavsdkFleetLink) as station:
            watch = OperatorWatch(station, after_s=limits.no_operator_after_s, action=limits.no_operator_action,
                                  exit_when_idle=exit_when_idle)  # fmt: skip
            async with ControlServer(station, history, watch, path, sim_pid=sim_pid):
                station.note("info", f"station {mission.name!r} serving on {path}")
                watcher = asyncio.ensure_future(watch.run())
                waits = [asyncio.ensure_future(stop.wait()), asyncio.ensure_future(watch.idle.wait())]
                try:
                    await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    for task in (watcher, *waits):
                        task.cancel()
                    await asyncio.gather(watcher, *waits, return_exceptions=True)
                if watch.idle.is_set():
                    station.note("info", "nobody attached and nothing armed: the station ends")
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def run_serve(mission: Mission, path: Path, *, sim: bool, log_path: Path | None, exit_when_idle: bool) -> None:
    """The ``serve`` command's body (with ``sim``: the emulator as a child that dies with this process)."""
    claim_socket_path(path)  # before an emulator starts: a second station on the same socket is a user mistake
    if not sim:
        asyncio.run(serve(mission, path, log_path=log_path, exit_when_idle=exit_when_idle))
        return
    with emulated(mission) as (flown, proc):
        asyncio.run(serve(flown, path, log_path=log_path, exit_when_idle=exit_when_idle, sim_pid=proc.pid))
