"""The engine on a thread and event loop of the screen's process: the TUI's pilot tests and the in-process mode
of ``bench/tui_loop.py`` use it. ``groundstation tui`` does not: there the station is a process of its own
(``groundstation.server``), because a thread shares the GIL and the garbage collector with the screen.

Textual renders a frame synchronously (tens of milliseconds for a large terminal); on the same event loop that
would make the fixed-rate loop late by as much. Here the Station lives on a thread of its own; the screen reads
its immutable snapshots (``snapshot()`` and ``check()`` only read) and sends commands, which run on the engine's
loop. The GIL still interleaves the two threads: while entered, the switch interval is lowered to 0.5 ms so
that the engine gets the GIL back quickly while a frame is drawn (``bench/tui_loop.py`` measures the effect).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import sys
import threading
from collections.abc import Callable, Coroutine
from typing import Any, Self

from groundstation.state import StationSnapshot
from groundstation.station import Station

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 60.0
GIL_SWITCH_INTERVAL_S = 0.0005  # the engine waits at most this long for the GIL while the screen draws (default 5 ms)  # leaving the station brings every vehicle in offboard into HOLD first


class EngineThread:
    """A :class:`Station` entered on a dedicated thread; the same commands, awaitable from any event loop.

    Use as a context manager: entering starts the thread and enters the station there (errors re-raised here);
    leaving exits the station (vehicles in offboard go to HOLD) and joins the thread.
    """

    def __init__(self, make_station: Callable[[], Station]) -> None:
        self._make_station = make_station
        self._loop = asyncio.new_event_loop()
        self._station: Station | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="groundstation-engine", daemon=True)
        self._ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._commands: set[asyncio.Task[Any]] = set()  # command tasks on the engine's loop
        self._error: BaseException | None = None  # raised by the station after it started (re-raised on exit)

    @property
    def station(self) -> Station:
        if self._station is None:
            raise RuntimeError("engine thread not started")
        return self._station

    def __enter__(self) -> Self:
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self._thread.start()
        try:
            self._ready.result(timeout=START_TIMEOUT_S)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=STOP_TIMEOUT_S)
        sys.setswitchinterval(self._switch_interval_s)
        if self._error is not None:
            raise self._error

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._run())
        finally:
            self._loop.close()

    async def _run(self) -> None:
        self._stop = asyncio.Event()
        try:
            station = self._make_station()
            async with station:
                self._station = station
                self._ready.set_result(None)
                await self._stop.wait()
                for task in list(self._commands):  # commands still running end before the station does
                    task.cancel()
                await asyncio.gather(*self._commands, return_exceptions=True)
        except BaseException as exc:  # noqa: BLE001 - handed to the thread that entered us
            if self._ready.done():
                self._error = exc
            else:
                self._ready.set_exception(exc)

    # -- read side: called from the screen's thread; both only read the engine's state --------------------

    def snapshot(self) -> StationSnapshot:
        return self.station.snapshot()

    def check(self, command: str, system_id: int | None = None) -> str | None:
        return self.station.check(command, system_id)

    # -- commands: run on the engine's loop, awaited from the caller's ------------------------------------

    async def _on_engine(self, coro: Coroutine[Any, Any, Any]) -> Any:
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(self._command(coro), self._loop))

    async def _command(self, coro: Coroutine[Any, Any, Any]) -> Any:
        """On the engine's loop: run one command, known to :meth:`_run` until it ends."""
        task = asyncio.current_task()
        assert task is not None
        self._commands.add(task)
        try:
            return await coro
        finally:
            self._commands.discard(task)

    async def connect(self, timeout_s: float = 15.0) -> None:
        await self._on_engine(self.station.connect(timeout_s))

    async def arm(self, system_id: int | None = None) -> None:
        await self._on_engine(self.station.arm(system_id))

    async def takeoff(self, system_id: int | None = None, altitude_m: float | None = None) -> None:
        await self._on_engine(self.station.takeoff(system_id, altitude_m))

    async def start_formation(self) -> None:
        await self._on_engine(self.station.start_formation())

    async def stop_formation(self) -> None:
        await self._on_engine(self.station.stop_formation())

    async def set_formation(
        self, shape: str, spacing_m: float | None = None, heading_deg: float | None = None
    ) -> None:
        await self._on_engine(self.station.set_formation(shape, spacing_m, heading_deg))

    async def hold(self, system_id: int | None = None) -> None:
        await self._on_engine(self.station.hold(system_id))

    async def land(self, system_id: int | None = None) -> None:
        await self._on_engine(self.station.land(system_id))

    async def rtl(self, system_id: int | None = None) -> None:
        await self._on_engine(self.station.rtl(system_id))

    async def kill(self, system_id: int | None = None) -> None:
        await self._on_engine(self.station.kill(system_id))

    async def run_mission(self) -> None:
        await self._on_engine(self.station.run_mission())

    async def pause_mission(self) -> None:
        await self._on_engine(self.station.pause_mission())

    async def resume_mission(self) -> None:
        await self._on_engine(self.station.resume_mission())

    async def abort_mission(self) -> None:
        await self._on_engine(self.station.abort_mission())
