"""The MAVSDK fleet link: one MAVSDK 4 instance talking to every vehicle of the swarm, through the station's relay.

One ``Mavsdk`` configured as a GROUND_STATION with one connection per vehicle, to that vehicle's private port on
the relay (``relay.py``), which owns the field connections (PX4 SITL convention: vehicle i has system id i+1 and
sends from UDP 14580+i to the station's 14540+i; several vehicles may share one connection). Vehicles are matched
by system id, never by discovery order; the relay rejects other systems and spoofers. This module owns what is
fleet-wide (the ``Mavsdk`` instance, discovery, the executor, rate checks, the watchdog's halt); one vehicle's
requests and streams are :class:`~groundstation.link.mavsdk_vehicle.MavsdkVehicle`, the FleetLink semantics
(confirmations, refusal reasons, waits) :class:`~groundstation.link.base.LinkBase`.
"""

from __future__ import annotations

import asyncio
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Self

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.telemetry import StatusText

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import LinkError
from groundstation.events import Event
from groundstation.link import mavsdk_log
from groundstation.link.base import LinkBase, LinkVehicle, WireError
from groundstation.link.mavsdk_vehicle import MavsdkVehicle
from groundstation.link.relay import Relay
from groundstation.link.telemetry import status_level
from groundstation.link.types import ActionFailed, Failure, VehicleLinkSpec

RATE_CHECK_S = 2.0  # how often each vehicle's position rate is compared with what the loop needs
POSITION_RATE_MIN_FRACTION = 0.8  # below this fraction of the requested position rate: warn

# the executor each loop got from us and its size
_executors: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, tuple[ThreadPoolExecutor, int]] = (
    weakref.WeakKeyDictionary()
)


@dataclass
class _Vehicle(LinkVehicle):
    wire: MavsdkVehicle | None = None  # set once discovered
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    pending_setpoint: tuple[float, float, float, float] | None = None  # newest not yet handed to MAVSDK
    sender: asyncio.Task[None] | None = None
    send_error: str = ""


class MavsdkFleetLink(LinkBase[_Vehicle]):
    """Async context manager owning the MAVSDK instance, the vehicle connections and their telemetry tasks."""

    def __init__(
        self,
        specs: Sequence[VehicleLinkSpec],
        *,
        origin: GeodeticOrigin | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_event: Callable[[Event], None] | None = None,
        telemetry_rate_hz: float = 20.0,
        signing_key: bytes | None = None,
    ) -> None:
        """``signing_key``: 32 bytes; when given, the relay signs what it sends and refuses unsigned frames."""
        super().__init__(specs, _Vehicle, origin=origin, clock=clock, on_event=on_event,
                         telemetry_rate_hz=telemetry_rate_hz)  # fmt: skip
        ports: dict[tuple[str, int], tuple[int, str]] = {}
        for sid, vehicle in self._vehicles.items():
            url = vehicle.url
            if url.kind in ("udpin", "tcpin"):  # one port, one spelling: vehicles sharing it share one endpoint
                other_id, other_url = ports.setdefault((url.kind, url.port), (sid, url.mavsdk_url))
                if other_url != url.mavsdk_url:
                    raise LinkError(
                        f"vehicles {other_id} and {sid} listen on port {url.port} as {other_url} and "
                        f"{url.mavsdk_url}; vehicles sharing a port must give the same connection"
                    )
        self._mavsdk: Mavsdk | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._signing_key = signing_key
        self._relay: Relay | None = None

    # -- lifecycle -------------------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        """Create the GROUND_STATION ``Mavsdk``, silence its stdout logging, add a connection per vehicle."""
        self._loop = asyncio.get_running_loop()
        _ensure_executor(self._loop, max(32, 8 + 4 * len(self._vehicles)))
        mavsdk_log.attach(self._log_to_events)
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            self._relay = Relay(
                {sid: v.url for sid, v in self._vehicles.items()},
                signing_key=self._signing_key,
                on_event=self._relay_event,
            )
            self._relay.open()
            for vehicle in self._vehicles.values():
                private_url = self._relay.mavsdk_url(vehicle.spec.system_id)
                try:
                    await self._mavsdk.add_any_connection(private_url)
                except MavsdkConnectionError as exc:
                    raise LinkError(
                        f"vehicle {vehicle.spec.system_id}: cannot open the relay's {private_url}: {exc}"
                    ) from exc
            self._tasks.append(asyncio.create_task(self._watch_new_systems(), name="fleet-discovery"))
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        """Cancel every subscription and sender task first (pitfall 17), then destroy MAVSDK."""
        tasks = list(self._tasks)
        for vehicle in self._vehicles.values():
            tasks += vehicle.tasks
            if vehicle.sender is not None:
                tasks.append(vehicle.sender)
            vehicle.tasks = []
        self._tasks = []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        if self._relay is not None:
            self._relay.close()
            self._relay = None
        mavsdk_log.detach(self._log_to_events)

    # -- LinkBase hooks --------------------------------------------------------------------------------------

    def _wire(self, vehicle: _Vehicle) -> MavsdkVehicle:
        assert vehicle.wire is not None
        return vehicle.wire

    def _discovered(self, vehicle: _Vehicle) -> bool:
        return vehicle.wire is not None

    async def _discover(self) -> None:
        """Create plugins and telemetry tasks for each newly discovered expected vehicle (by system id)."""
        assert self._mavsdk is not None
        for system in await self._mavsdk.get_systems():
            system_id = await system.get_system_id()
            vehicle = self._vehicles.get(system_id)
            if vehicle is None:  # the relay forwards only fleet ids; a safety net all the same
                continue
            if vehicle.wire is not None or not (await system.is_connected() and await system.has_autopilot()):
                continue
            wire = vehicle.wire = MavsdkVehicle(system)
            vehicle.cache.connected = True
            vehicle.tasks = wire.start_streams(vehicle.cache, lambda item, sid=system_id: self._on_status_text(sid, item))
            vehicle.tasks.append(asyncio.create_task(self._watch_connection(vehicle), name=f"connection-{system_id}"))
            self._emit("link", f"vehicle {system_id} connected on {vehicle.url.mavsdk_url}", system_id, "info")

    def _missing_detail(self, missing: list[_Vehicle]) -> str:
        refused = self._relay.last_rejection if self._relay is not None else {}
        why = "; ".join(f"{v.spec.system_id}: {refused[v.spec.system_id]}" for v in missing
                        if v.spec.system_id in refused)  # fmt: skip
        return f" (refused: {why})" if why else ""

    async def _set_rates(self, vehicle: _Vehicle) -> None:
        for failed in await self._wire(vehicle).set_rates(self._rate_hz):
            self._emit("link", f"telemetry rate not set: {failed}", vehicle.spec.system_id, "warning")

    def _connected(self) -> None:
        if not any(t.get_name() == "fleet-rates" for t in self._tasks):
            self._tasks.append(asyncio.create_task(self._watch_rates(), name="fleet-rates"))

    # -- offboard and setpoints --------------------------------------------------------------------------------

    async def start_offboard(self, system_id: int) -> None:
        """Switch to OFFBOARD (a ``send_velocity_ned_nowait`` setpoint must come first); confirmed."""
        vehicle = self._bound(system_id)
        await self._flush_setpoints(vehicle)
        setpoint = vehicle.last_setpoint
        if setpoint is None:
            why = f" ({vehicle.send_error})" if vehicle.send_error else ""
            raise ActionFailed(f"no velocity setpoint sent yet{why}", system_id=system_id, command="offboard",
                               failure=Failure.NOT_READY)  # fmt: skip
        await self._start_offboard(vehicle, setpoint)

    async def stop_offboard(self, system_id: int) -> None:
        """Stop streaming setpoints and switch to HOLD; confirmed from telemetry."""
        vehicle = self._bound(system_id)
        vehicle.pending_setpoint = None
        await self._flush_setpoints(vehicle)
        await self._stop_offboard(vehicle)

    def send_velocity_ned_nowait(
        self, system_id: int, vel_ned_mps: tuple[float, float, float], yaw_deg: float
    ) -> None:
        """Hand a velocity setpoint (common NED, m/s; yaw degrees from north) to MAVSDK without waiting.

        If the previous setpoint of this vehicle is still being handed over, this one replaces it (latest
        wins), so a slow vehicle never delays the caller or the others. MAVSDK resends the last setpoint at
        20 Hz on its own, so the station needs its own watchdog (pitfall 4).
        """
        vehicle = self._bound(system_id)
        north, east, down = vel_ned_mps
        vehicle.pending_setpoint = (float(north), float(east), float(down), float(yaw_deg))
        if vehicle.sender is None or vehicle.sender.done():
            vehicle.sender = asyncio.create_task(self._send_setpoints(vehicle), name=f"setpoints-{system_id}")

    def halt_from_thread(self, system_ids: Sequence[int]) -> None:
        """Zero velocity, then HOLD, for each vehicle, from the calling thread, off the station's asyncio loop.

        For the station's watchdog thread: it never touches the station's loop (which may be the thing that is
        stuck). Errors are swallowed: this is the last resort, and each vehicle is tried regardless, in a thread
        of its own, so one silent vehicle (2 s timeout) does not delay the others.
        """
        bound = [v for sid in system_ids if (v := self._vehicles.get(sid)) and v.wire is not None]
        halts = []
        for vehicle in bound:
            vehicle.pending_setpoint = None
            yaw_deg = vehicle.last_setpoint[3] if vehicle.last_setpoint is not None else 0.0
            halts.append(threading.Thread(target=self._wire(vehicle).halt_blocking, args=(yaw_deg,)))
        for thread in halts:
            thread.start()
        for thread in halts:
            thread.join()

    async def _flush_setpoints(self, vehicle: _Vehicle) -> None:
        if vehicle.sender is not None and not vehicle.sender.done():
            await asyncio.shield(vehicle.sender)

    async def _send_setpoints(self, vehicle: _Vehicle) -> None:
        wire = self._wire(vehicle)
        while (setpoint := vehicle.pending_setpoint) is not None:
            vehicle.pending_setpoint = None
            try:
                await wire.prime(setpoint)
            except WireError as exc:
                if str(exc) != vehicle.send_error:
                    vehicle.send_error = str(exc)
                    self._emit("link", f"setpoint not sent: {exc}", vehicle.spec.system_id, "warning")
                continue
            vehicle.last_setpoint = setpoint
            vehicle.setpoint_time_s = self._clock()
            vehicle.send_error = ""

    # -- fleet-wide watching -----------------------------------------------------------------------------------

    async def _watch_new_systems(self) -> None:
        assert self._mavsdk is not None
        async for _ in self._mavsdk.on_new_system():
            self._systems_changed.set()

    async def _watch_connection(self, vehicle: _Vehicle) -> None:
        sid = vehicle.spec.system_id
        async for connected in self._wire(vehicle).connection_changes():
            vehicle.cache.connected = connected
            vehicle.cache.changed.set()
            if connected:
                self._emit("link", f"vehicle {sid} reconnected", sid, "info")
            else:
                self._emit("link", f"vehicle {sid}: heartbeats lost", sid, "warning")

    async def _watch_rates(self) -> None:
        """Warn (once per episode) when a vehicle's position stream falls below what the control loop needs."""
        slow: set[int] = set()
        need_hz = POSITION_RATE_MIN_FRACTION * self._rate_hz
        while True:
            await asyncio.sleep(RATE_CHECK_S)
            now = self._clock()
            for sid, vehicle in self._vehicles.items():
                if not vehicle.cache.connected:
                    continue
                rate_hz = vehicle.cache.position_rate_hz(now)
                if rate_hz < need_hz and sid not in slow:
                    slow.add(sid)
                    self._emit("link", f"vehicle {sid}: position stream at {rate_hz:.1f} Hz, below the "
                               f"{need_hz:g} Hz the control loop needs", sid, "warning")  # fmt: skip
                elif rate_hz >= need_hz and sid in slow:
                    slow.discard(sid)
                    self._emit("link", f"vehicle {sid}: position stream back to {rate_hz:.1f} Hz", sid, "info")

    def _on_status_text(self, system_id: int, item: StatusText) -> None:
        self._emit("statustext", item.text, system_id, status_level(int(item.type)))

    # -- relay -----------------------------------------------------------------------------------------------

    def relay_counters(self) -> dict[str, int]:
        """Messages the relay forwarded (``to_station``, ``to_vehicles``) and rejected (``spoofer``, ``stranger``,
        ``unsigned``, ``misaddressed``), since the link opened."""
        return dict(self._relay.counters) if self._relay is not None else {}

    def relay_cpu_time_s(self) -> float:
        """CPU time the relay thread used since the link opened, seconds."""
        return self._relay.cpu_time_s() if self._relay is not None else 0.0

    def _relay_event(self, text: str, level: str, system_id: int | None) -> None:
        """A relay report becomes an event; called on the relay's thread."""
        self._emit_threadsafe("link", text, system_id, level)

    def _log_to_events(self, level: str, message: str) -> None:
        """A MAVSDK WARN/ERROR line becomes an event; called on MAVSDK's threads."""
        self._emit_threadsafe("link", f"MAVSDK: {message}", None, level)

    def _emit_threadsafe(self, kind: str, text: str, system_id: int | None, level: str) -> None:
        if self._loop is not None:
            try:
                self._loop.call_soon_threadsafe(self._emit, kind, text, system_id, level)
            except RuntimeError:  # the loop is already closed
                pass


def _ensure_executor(loop: asyncio.AbstractEventLoop, workers: int) -> None:
    """Give the loop a default executor large enough that slow commands never delay setpoints (pitfall 7)."""
    previous, size = _executors.get(loop, (None, 0))
    if size >= workers:
        return
    executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mavsdk")
    loop.set_default_executor(executor)
    _executors[loop] = (executor, workers)
    if previous is not None:
        previous.shutdown(wait=False)
