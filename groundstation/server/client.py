"""The TUI's side of the control API: a station process seen as a :class:`~groundstation.tui.StationView`.

``snapshot()`` and ``check()`` answer at once from the last snapshot message (the station pushes one at the
client's rate, with every command's availability); commands are request/response and raise the station's
refusal as :class:`CommandRefused`, as the Station itself does. Runs on the caller's event loop.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
from pathlib import Path
from typing import Any, Self

from groundstation.engine.commands import Command
from groundstation.engine.state import Event, StationSnapshot
from groundstation.errors import CommandRefused, GroundStationError, LinkError
from groundstation.server.protocol import (
    MAX_LINE_BYTES,
    PER_VEHICLE,
    ProtocolError,
    check_key,
    decode,
    encode,
    event_from_wire,
    snapshot_from_wire,
)

HISTORY = 2000
ATTACH_TIMEOUT_S = 10.0


class StationClient:
    """One attachment to a station process: ``async with StationClient(path) as station: ...``."""

    def __init__(self, path: Path, *, rate_hz: float = 5.0) -> None:
        self.path, self._rate_hz = path, rate_hz
        self.mission = ""
        self.pid: int | None = None  # the station process
        self.sim_pid: int | None = None  # its emulator (serve --sim), if any
        self._events: collections.deque[Event] = collections.deque(maxlen=HISTORY)
        self._snapshot: StationSnapshot | None = None
        self._checks: dict[str, str | None] = {}
        self._first = asyncio.Event()
        self._lost: str | None = None  # why the connection ended
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Self:
        try:
            reader, self._writer = await asyncio.open_unix_connection(str(self.path), limit=MAX_LINE_BYTES)
        except OSError as exc:
            raise GroundStationError(f"no station serves on {self.path} ({exc.strerror or exc}); "
                                     "start one with `groundstation serve MISSION`") from None  # fmt: skip
        self._writer.write(encode("attach", rate_hz=self._rate_hz))
        self._reader_task = asyncio.ensure_future(self._read(reader))
        try:
            await asyncio.wait_for(self._first.wait(), ATTACH_TIMEOUT_S)
        except TimeoutError:
            await self.__aexit__()
            raise GroundStationError(f"the station on {self.path} did not answer: {self._lost or 'timeout'}") from None
        if self._snapshot is None:
            await self.__aexit__()
            raise GroundStationError(f"the station on {self.path} refused the attachment: {self._lost}")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError):
                await self._writer.wait_closed()
        if self._reader_task is not None:
            self._reader_task.cancel()
            await asyncio.gather(self._reader_task, return_exceptions=True)

    @property
    def connected(self) -> bool:
        return self._lost is None

    async def _read(self, reader: asyncio.StreamReader) -> None:
        try:
            while line := await reader.readline():
                self._handle(decode(line))
            self._lost = "the station closed the connection"
        except (OSError, ValueError, ProtocolError) as exc:  # ValueError: a line over the limit
            self._lost = f"connection to the station failed: {exc}"
        finally:
            self._lost = self._lost or "connection closed"
            self._first.set()
            for future in self._pending.values():
                if not future.done():
                    future.set_exception(LinkError(f"station connection lost: {self._lost}"))
            self._pending.clear()

    def _handle(self, message: dict[str, Any]) -> None:
        kind = message["type"]
        if kind == "snapshot":
            self._events.extend(event_from_wire(e) for e in message["events"])
            self._checks = message["checks"]
            self._snapshot = snapshot_from_wire(message["snapshot"], tuple(self._events))
            self._first.set()
        elif kind == "result":
            future = self._pending.pop(message["id"], None)
            if future is not None and not future.done():
                future.set_result(message)
        elif kind == "hello":
            self.mission, self.pid, self.sim_pid = message["mission"], message["pid"], message.get("sim_pid")
            self._events.extend(event_from_wire(e) for e in message["events"])
        elif kind == "error":
            raise ProtocolError(f"the station says: {message.get('error')}")

    # -- read side: answered from the last snapshot message ------------------------------------------------

    def snapshot(self) -> StationSnapshot:
        """The station's last snapshot; ConnectionError once the station is gone (the TUI keeps its picture)."""
        if self._lost is not None or self._snapshot is None:
            raise ConnectionError(self._lost or "no snapshot yet")
        return self._snapshot

    def check(self, command: Command | str, system_id: int | None = None) -> str | None:
        if self._lost is not None:
            return f"station not reachable: {self._lost}"
        if system_id is not None and command in PER_VEHICLE:
            return self._checks.get(check_key(command, system_id), f"no vehicle {system_id} in this mission")
        return self._checks.get(command, f"unknown command {command!r}")

    # -- commands: request/response --------------------------------------------------------------------

    async def _call(self, name: str, **args: Any) -> None:
        if self._lost is not None or self._writer is None:
            raise LinkError(f"station not reachable: {self._lost}")
        number = next(self._ids)
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[number] = future
        self._writer.write(encode("command", id=number, name=name, args=args))
        reply = await future
        if reply["ok"]:
            return
        if "reason" in reply:
            raise CommandRefused(reply["reason"], system_id=reply.get("system_id"), command=reply.get("command"))
        raise GroundStationError(reply.get("error", "the station gave no reason"))

    async def connect(self, timeout_s: float = 15.0) -> None:
        await self._call("connect", timeout_s=timeout_s)

    async def arm(self, system_id: int | None = None) -> None:
        await self._call("arm", system_id=system_id)

    async def takeoff(self, system_id: int | None = None, altitude_m: float | None = None) -> None:
        await self._call("takeoff", system_id=system_id, altitude_m=altitude_m)

    async def start_formation(self) -> None:
        await self._call("start_formation")

    async def stop_formation(self) -> None:
        await self._call("stop_formation")

    async def set_formation(
        self, shape: str, spacing_m: float | None = None, heading_deg: float | None = None
    ) -> None:
        await self._call("set_formation", shape=shape, spacing_m=spacing_m, heading_deg=heading_deg)

    async def hold(self, system_id: int | None = None) -> None:
        await self._call("hold", system_id=system_id)

    async def land(self, system_id: int | None = None) -> None:
        await self._call("land", system_id=system_id)

    async def rtl(self, system_id: int | None = None) -> None:
        await self._call("rtl", system_id=system_id)

    async def kill(self, system_id: int | None = None) -> None:
        await self._call("kill", system_id=system_id)

    async def run_mission(self) -> None:
        await self._call("run_mission")

    async def pause_mission(self) -> None:
        await self._call("pause_mission")

    async def resume_mission(self) -> None:
        await self._call("resume_mission")

    async def abort_mission(self) -> None:
        await self._call("abort_mission")
