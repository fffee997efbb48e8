"""The fleet link: one MAVSDK 4 instance talking to every vehicle of the swarm, through the station's relay.

One ``Mavsdk`` configured as a GROUND_STATION with one connection per vehicle, to that vehicle's private port on
the relay (``relay.py``), which owns the field connections (PX4 SITL convention: vehicle i has system id i+1 and
sends from UDP 14580+i to the station's 14540+i; several vehicles may share one connection). Vehicles are matched
by system id, never by discovery order; the relay rejects other systems and spoofers. Telemetry is cached (latest value only, see
``telemetry.py``), actions are confirmed from telemetry where an ACK proves nothing (mode changes), and every
MAVSDK error is translated here into :mod:`groundstation.errors` types.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
import weakref
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Self

from mavsdk import LogLevel, log_subscribe, log_unsubscribe
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError, MavsdkError, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, OffboardResult, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import StatusText, StatusTextType, TelemetryAsync

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import CommandRefused, LinkError
from groundstation.events import Event
from groundstation.link.relay import Relay
from groundstation.link.telemetry import (
    NO_HEALTH_REPORT,
    VehicleCache,
    VehicleTelemetry,
    convert_positions,
    start_streams,
)
from groundstation.link.urls import ConnectionUrl, parse_connection

# armed state and mode arrive only in the 1 Hz HEARTBEAT: confirming them waits for ~6 heartbeats, so that a
# lossy radio does not turn an accepted command into a refusal (at 10 % loss, 3 heartbeats in a row are lost
# once in 1000 tries: the Monte Carlo saw it; 6 in a row once in a million)
ARM_CONFIRM_S = 6.0  # armed/disarmed must show in telemetry this long after the ACK
MODE_CONFIRM_S = 7.0  # a mode change must show in telemetry this long after the ACK (heartbeat lag ~1 s)
STATUS_TEXT_GRACE_S = 0.3  # after a refusal, wait this long for the vehicle's STATUSTEXT explaining it
STATUS_TEXT_LOOKBACK_S = 0.5  # a STATUSTEXT this long before the command started can still explain it
DISCOVERY_POLL_S = 0.5  # re-list systems at least this often while connecting
DROPPED_POSITION_AGE_S = 1.0  # heartbeats timed out and positions this old: the vehicle dropped
PARAM_DEADLINE_S = 20.0  # a parameter set is retried (and read back) this long before it counts as refused
PARAM_RETRY_PAUSE_S = 0.2
PARAM_TOLERANCE = 1e-3  # read-back value must match within this (REAL32 on the wire)
RATE_CHECK_S = 2.0  # how often each vehicle's position rate is compared with what the loop needs
POSITION_RATE_MIN_FRACTION = 0.8  # below this fraction of the requested position rate: warn

_LOG_LEVEL = {LogLevel.WARN: "warning", LogLevel.ERROR: "error"}
_log_links: list[FleetLink] = []  # open links; MAVSDK's log subscription is process-global
# the executor each loop got from us and its size
_executors: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, tuple[ThreadPoolExecutor, int]] = (
    weakref.WeakKeyDictionary()
)


@dataclass(frozen=True)
class VehicleLinkSpec:
    """One expected vehicle: its MAVLink system id and where it talks to the station."""

    system_id: int
    connection: str  # "udpin://127.0.0.1:14540" (MAVSDK 4) or pymavlink-style "udpin:127.0.0.1:14540"; see urls.py


@dataclass(frozen=True)
class _Plugins:
    """MAVSDK objects of one discovered vehicle."""

    system: System
    telemetry: TelemetryAsync
    action: ActionAsync
    offboard: OffboardAsync


@dataclass
class _Vehicle:
    spec: VehicleLinkSpec
    url: ConnectionUrl
    cache: VehicleCache
    plugins: _Plugins | None = None  # set once discovered
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    pending_setpoint: VelocityNedYaw | None = None  # newest setpoint not yet handed to MAVSDK
    last_setpoint: VelocityNedYaw | None = None  # newest setpoint MAVSDK accepted (None after stop_offboard)
    sender: asyncio.Task[None] | None = None
    setpoint_time_s: float = -math.inf
    send_error: str = ""


class FleetLink:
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
        if not specs:
            raise LinkError("no vehicles given")
        self._vehicles: dict[int, _Vehicle] = {}
        ports: dict[tuple[str, int], tuple[int, str]] = {}
        for spec in specs:
            if spec.system_id in self._vehicles:
                raise LinkError(f"vehicle {spec.system_id} is listed twice")
            if not 0 < spec.system_id < 256:
                raise LinkError(f"vehicle system id {spec.system_id} is not in 1..255")
            url = parse_connection(spec.connection)
            if url.kind in ("udpin", "tcpin"):  # one port, one spelling: vehicles sharing it share one endpoint
                other_id, other_url = ports.setdefault((url.kind, url.port), (spec.system_id, url.mavsdk_url))
                if other_url != url.mavsdk_url:
                    raise LinkError(
                        f"vehicles {other_id} and {spec.system_id} listen on port {url.port} as {other_url} and "
                        f"{url.mavsdk_url}; vehicles sharing a port must give the same connection"
                    )
            self._vehicles[spec.system_id] = _Vehicle(spec, url, VehicleCache(spec.system_id, clock))
        self._first_id = specs[0].system_id
        self._origin = origin
        self._clock = clock
        self._on_event = on_event
        self._rate_hz = telemetry_rate_hz
        self._mavsdk: Mavsdk | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._systems_changed = asyncio.Event()
        self._signing_key = signing_key
        self._relay: Relay | None = None

    # -- lifecycle -------------------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        """Create the GROUND_STATION ``Mavsdk``, silence its stdout logging, add a connection per vehicle."""
        self._loop = asyncio.get_running_loop()
        _ensure_executor(self._loop, max(32, 8 + 4 * len(self._vehicles)))
        if not _log_links:
            log_subscribe(_route_mavsdk_log)
        _log_links.append(self)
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
        if self in _log_links:
            _log_links.remove(self)
            if not _log_links:
                log_unsubscribe()

    async def connect(self, timeout_s: float = 10.0, require_healthy: bool = False) -> None:
        """Wait until every expected system id is discovered, set telemetry rates and fix the shared origin.

        Raises LinkError naming the vehicles (and their connections) that did not show up, had no home
        position for the origin, or (``require_healthy``) were not healthy in time.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            await self._bind_discovered()
            missing = [v for v in self._vehicles.values() if v.plugins is None]
            if not missing:
                break
            remaining = deadline - loop.time()
            if remaining <= 0:
                refused = self._relay.last_rejection if self._relay is not None else {}
                why = "; ".join(
                    f"{v.spec.system_id}: {refused[v.spec.system_id]}" for v in missing if v.spec.system_id in refused
                )
                raise LinkError(
                    f"{_plural('vehicle', [v.spec.system_id for v in missing])} not found on "
                    + ", ".join(v.url.mavsdk_url for v in missing)
                    + f" within {timeout_s:g} s"
                    + (f" (refused: {why})" if why else "")
                )
            self._systems_changed.clear()
            try:
                await asyncio.wait_for(self._systems_changed.wait(), min(remaining, DISCOVERY_POLL_S))
            except TimeoutError:
                pass
        await asyncio.gather(*(self._set_rates(v) for v in self._vehicles.values()))
        if not any(t.get_name() == "fleet-rates" for t in self._tasks):
            self._tasks.append(asyncio.create_task(self._watch_rates(), name="fleet-rates"))
        everyone = list(self._vehicles)
        await self._wait_all(
            everyone, lambda t: t.health_detail != NO_HEALTH_REPORT, deadline, "sent no state"
        )
        if self._origin is None:
            first = [self._first_id]
            await self._wait_all(
                first, lambda t: t.home is not None, deadline, "sent no home position (origin)"
            )
            home = self.telemetry(self._first_id).home
            assert home is not None
            self._origin = GeodeticOrigin(*home)
        for vehicle in self._vehicles.values():
            vehicle.cache.set_origin(self._origin)
        if require_healthy:
            await self._wait_all(everyone, lambda t: t.health_ok, deadline, "not healthy")

    @property
    def origin(self) -> GeodeticOrigin | None:
        """The shared origin of the common NED frame (None until ``connect`` fixed it)."""
        return self._origin

    @property
    def system_ids(self) -> list[int]:
        """Expected system ids, in the order given."""
        return list(self._vehicles)

    # -- telemetry -------------------------------------------------------------------------------------------

    def telemetry(self, system_id: int) -> VehicleTelemetry:
        """The latest cached values of one vehicle (cheap, never waits)."""
        return self._vehicle(system_id).cache.snapshot()

    def all_telemetry(self) -> dict[int, VehicleTelemetry]:
        """The latest cached values of every vehicle, by system id (positions converted in one batch)."""
        if self._origin is not None:
            convert_positions([v.cache for v in self._vehicles.values()], self._origin)
        return {sid: v.cache.snapshot() for sid, v in self._vehicles.items()}

    async def wait_until(
        self, predicate: Callable[[VehicleTelemetry], bool], system_id: int, timeout_s: float, what: str
    ) -> VehicleTelemetry:
        """Wait until ``predicate(telemetry)`` holds; return that telemetry.

        Raises LinkError if the vehicle's heartbeats stop meanwhile (or never resume, for a vehicle lost
        when the wait began), CommandRefused naming ``what`` on timeout.
        """
        return await self._wait(predicate, system_id, timeout_s, what, command=what)

    async def _wait(
        self,
        predicate: Callable[[VehicleTelemetry], bool],
        system_id: int,
        timeout_s: float,
        what: str,
        command: str,
    ) -> VehicleTelemetry:
        cache = self._vehicle(system_id).cache
        was_connected = cache.connected  # a drop ends the wait at once; a vehicle already lost may come back

        def dropped() -> bool:
            """Heartbeats timed out AND positions stopped (packet loss alone can time out 3 heartbeats)."""
            position_age_s = cache.snapshot().link_age_s(self._clock())
            return was_connected and not cache.connected and position_age_s > DROPPED_POSITION_AGE_S

        await cache.wait_for(lambda: dropped() or predicate(cache.snapshot()), timeout_s)
        snapshot = cache.snapshot()
        if predicate(snapshot):
            return snapshot
        if not snapshot.connected:
            raise LinkError(f"vehicle {system_id} lost: no heartbeat (waiting for {what})")
        raise CommandRefused(
            f"{what} not reached within {timeout_s:g} s (mode {snapshot.flight_mode}, "
            f"{'armed' if snapshot.armed else 'disarmed'}, {snapshot.landed_state.lower()})",
            system_id=system_id,
            command=command,
        )

    # -- actions ---------------------------------------------------------------------------------------------

    async def arm(self, system_id: int) -> None:
        """Arm (never the forced variant: MAVSDK's arm_force() is a forced disarm); confirmed by telemetry."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "arm", plugins.action.arm)
        await self._wait(lambda t: t.armed, system_id, ARM_CONFIRM_S, "armed", "arm")

    async def disarm(self, system_id: int) -> None:
        """Disarm (the vehicle refuses in the air); confirmed from telemetry."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "disarm", plugins.action.disarm)
        await self._wait(lambda t: not t.armed, system_id, ARM_CONFIRM_S, "disarmed", "disarm")

    async def kill(self, system_id: int) -> None:
        """Stop the motors at once, even in the air (the vehicle falls). Returns on the ACK."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "kill", plugins.action.kill)

    async def takeoff(self, system_id: int, altitude_m: float) -> None:
        """Set MIS_TAKEOFF_ALT (metres above home), then take off; returns on the ACK, not at altitude."""
        vehicle, plugins = self._bound(system_id)
        if not altitude_m > 0:
            raise CommandRefused(
                f"takeoff altitude must be above 0 m, got {altitude_m}",
                system_id=system_id,
                command="takeoff",
            )
        await self._set_takeoff_altitude(vehicle, plugins, float(altitude_m))
        await self._command(vehicle, "takeoff", plugins.action.takeoff)

    async def _set_takeoff_altitude(self, vehicle: _Vehicle, plugins: _Plugins, altitude_m: float) -> int:
        """Set MIS_TAKEOFF_ALT and read it back, retrying within ``PARAM_DEADLINE_S``; returns the tries taken.

        On a lossy radio a PARAM_SET or its PARAM_VALUE echo is simply lost (MAVSDK then reports PARAMETER_ERROR
        or TIMEOUT): that is not a refusal. Only a value still not confirmed by a read-back at the deadline is.
        The number of tries goes to the event log whenever more than one was needed.
        """
        system_id = vehicle.spec.system_id
        deadline_s = self._clock() + PARAM_DEADLINE_S
        tries, last = 0, ""
        while True:
            tries += 1
            try:
                await plugins.action.set_takeoff_altitude(altitude_m)
                read_m = float(await plugins.action.get_takeoff_altitude())
            except MavsdkError as exc:
                result = getattr(exc, "result", None)
                last = result.name if result is not None else str(exc)
            else:
                if abs(read_m - altitude_m) <= PARAM_TOLERANCE:
                    if tries > 1:
                        self._emit(
                            "link",
                            f"vehicle {system_id}: MIS_TAKEOFF_ALT {altitude_m:g} m confirmed after {tries} tries",
                            system_id,
                            "warning",
                        )
                    return tries
                last = f"read back {read_m:g} m"
            if self._clock() + PARAM_RETRY_PAUSE_S >= deadline_s:
                raise CommandRefused(
                    f"MIS_TAKEOFF_ALT {altitude_m:g} m not confirmed after {tries} tries in "
                    f"{PARAM_DEADLINE_S:g} s (last: {last})",
                    system_id=system_id,
                    command="takeoff",
                )
            await asyncio.sleep(PARAM_RETRY_PAUSE_S)

    async def hold(self, system_id: int) -> None:
        """Switch to HOLD (position hold in the air); confirmed from the flight mode telemetry."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "hold", plugins.action.hold)
        await self._confirm_mode(vehicle, "hold", ("HOLD",))

    async def land(self, system_id: int) -> None:
        """Land where it is; returns on the ACK (watch ``landed_state``/``armed`` for the touchdown)."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "land", plugins.action.land)

    async def return_to_launch(self, system_id: int) -> None:
        """Fly home and land; confirmed from the flight mode telemetry."""
        vehicle, plugins = self._bound(system_id)
        await self._command(vehicle, "return to launch", plugins.action.return_to_launch)
        await self._confirm_mode(vehicle, "return to launch", ("RETURN_TO_LAUNCH", "LAND"))

    async def round_trip_s(self, system_id: int) -> float:
        """One parameter read (PARAM_REQUEST_READ -> PARAM_VALUE) timed: the link's round trip, seconds
        (MAVSDK's own resends included when a packet was lost)."""
        vehicle, plugins = self._bound(system_id)
        started_s = self._clock()
        await self._command(vehicle, "round trip", plugins.action.get_takeoff_altitude)
        return self._clock() - started_s

    async def start_offboard(self, system_id: int) -> None:
        """Switch to OFFBOARD (a ``send_velocity_ned_nowait`` setpoint must come first); confirmed."""
        vehicle, plugins = self._bound(system_id)
        await self._flush_setpoints(vehicle)
        setpoint = vehicle.last_setpoint
        if setpoint is None:
            why = f" ({vehicle.send_error})" if vehicle.send_error else ""
            raise CommandRefused(
                f"no velocity setpoint sent yet{why}", system_id=system_id, command="offboard"
            )
        try:
            await self._command(vehicle, "offboard", plugins.offboard.start)
        except CommandRefused as refused:
            cause = refused.__cause__
            if not (isinstance(cause, OffboardError) and cause.result == OffboardResult.NO_SETPOINT_SET):
                raise
            # MAVSDK stops streaming by itself 3 s after priming without start() (pitfall 6): prime again.
            await self._command(vehicle, "offboard", lambda: plugins.offboard.set_velocity_ned(setpoint))
            await self._command(vehicle, "offboard", plugins.offboard.start)
        await self._confirm_mode(vehicle, "offboard", ("OFFBOARD",))

    async def stop_offboard(self, system_id: int) -> None:
        """Stop streaming setpoints and switch to HOLD; confirmed from telemetry."""
        vehicle, plugins = self._bound(system_id)
        vehicle.pending_setpoint = None
        await self._flush_setpoints(vehicle)
        vehicle.last_setpoint = None
        await self._command(vehicle, "stop offboard", plugins.offboard.stop)
        await self._confirm_mode(vehicle, "stop offboard", ("HOLD",))

    def send_velocity_ned_nowait(
        self, system_id: int, vel_ned_mps: tuple[float, float, float], yaw_deg: float
    ) -> None:
        """Hand a velocity setpoint (common NED, m/s; yaw degrees from north) to MAVSDK without waiting.

        If the previous setpoint of this vehicle is still being handed over, this one replaces it (latest
        wins), so a slow vehicle never delays the caller or the others. MAVSDK resends the last setpoint at
        20 Hz on its own, so the station needs its own watchdog (pitfall 4).
        """
        vehicle, plugins = self._bound(system_id)
        north, east, down = vel_ned_mps
        vehicle.pending_setpoint = VelocityNedYaw(float(north), float(east), float(down), float(yaw_deg))
        if vehicle.sender is None or vehicle.sender.done():
            vehicle.sender = asyncio.create_task(
                self._send_setpoints(vehicle, plugins.offboard), name=f"setpoints-{system_id}"
            )

    def halt_from_thread(self, system_ids: Sequence[int]) -> None:
        """Zero velocity, then HOLD, for each vehicle, through MAVSDK's blocking API, off the asyncio loop.

        For the station's watchdog thread: it never touches the asyncio loop (which may be the thing that is
        stuck). Errors are swallowed: this is the last resort, and each vehicle is tried regardless; the HOLD
        commands go out in parallel, so one silent vehicle (2 s timeout) does not delay the others.
        """
        bound = [
            (v, v.plugins) for sid in system_ids if (v := self._vehicles.get(sid)) and v.plugins is not None
        ]
        # the asyncio wrappers keep their blocking plugin in ``_plugin`` (mavsdk 4.1)
        for vehicle, plugins in bound:
            vehicle.pending_setpoint = None
            yaw = vehicle.last_setpoint.yaw_deg if vehicle.last_setpoint is not None else 0.0
            _ignore_mavsdk_error(plugins.offboard._plugin.set_velocity_ned, VelocityNedYaw(0, 0, 0, yaw))
        holds = [
            threading.Thread(target=_ignore_mavsdk_error, args=(p.action._plugin.hold,)) for _, p in bound
        ]
        for thread in holds:
            thread.start()
        for thread in holds:
            thread.join()

    def setpoint_age_s(self, system_id: int) -> float:
        """Seconds since MAVSDK last accepted a setpoint for this vehicle (inf if never)."""
        return self._clock() - self._vehicle(system_id).setpoint_time_s

    async def for_all(
        self, coro_fn: Callable[[int], Awaitable[Any]], system_ids: Sequence[int] | None = None
    ) -> dict[int, Exception | None]:
        """Run ``coro_fn(system_id)`` for every vehicle concurrently; one failure doesn't stop the others."""
        ids = list(self._vehicles) if system_ids is None else list(system_ids)
        results = await asyncio.gather(*(coro_fn(sid) for sid in ids), return_exceptions=True)
        outcome: dict[int, Exception | None] = {}
        for sid, result in zip(ids, results):
            if isinstance(result, BaseException) and not isinstance(result, Exception):
                raise result
            outcome[sid] = result if isinstance(result, Exception) else None
        return outcome

    # -- internals -------------------------------------------------------------------------------------------

    def _vehicle(self, system_id: int) -> _Vehicle:
        try:
            return self._vehicles[system_id]
        except KeyError:
            raise LinkError(f"vehicle {system_id} is not in this fleet ({_ids(self._vehicles)})") from None

    def _bound(self, system_id: int) -> tuple[_Vehicle, _Plugins]:
        """The vehicle and its MAVSDK plugins; LinkError before it was discovered."""
        vehicle = self._vehicle(system_id)
        if vehicle.plugins is None:
            raise LinkError(f"vehicle {system_id} has not been discovered on {vehicle.url.mavsdk_url}")
        return vehicle, vehicle.plugins

    async def _command(self, vehicle: _Vehicle, command: str, call: Callable[[], Awaitable[Any]]) -> None:
        started_s = self._clock()
        try:
            await call()
        except MavsdkError as exc:
            reason = await self._refusal_reason(vehicle, started_s, exc)
            raise CommandRefused(reason, system_id=vehicle.spec.system_id, command=command) from exc

    async def _confirm_mode(self, vehicle: _Vehicle, command: str, modes: tuple[str, ...]) -> None:
        """Wait for the mode in telemetry: PX4's first DO_SET_MODE ACK is always ACCEPTED and MAVSDK returns on
        it, so a refusal (the second ACK) shows only as the mode not changing; its STATUSTEXT says why."""
        started_s = self._clock()
        try:
            await self._wait(
                lambda t: t.flight_mode in modes,
                vehicle.spec.system_id,
                MODE_CONFIRM_S,
                f"flight mode {' or '.join(modes)}",
                command,
            )
        except CommandRefused as refused:
            why = vehicle.cache.status_text_since(started_s - STATUS_TEXT_LOOKBACK_S)
            if why is None:
                raise
            raise CommandRefused(f"{refused.reason}: {why}", system_id=refused.system_id, command=command) from None

    async def _refusal_reason(self, vehicle: _Vehicle, started_s: float, exc: MavsdkError) -> str:
        """The vehicle's own STATUSTEXT explaining the refusal if it sent one, else MAVSDK's result."""
        result = getattr(exc, "result", None)
        result_name = result.name if result is not None else str(exc)
        since_s = started_s - STATUS_TEXT_LOOKBACK_S
        cache = vehicle.cache
        # the STATUSTEXT may still be queued behind the ACK: give it a moment
        await cache.wait_for(lambda: cache.status_text_since(since_s) is not None, STATUS_TEXT_GRACE_S)
        text = cache.status_text_since(since_s)
        if text is not None:
            return f"{text} ({result_name})"
        if result_name == "TIMEOUT":
            return "no answer from the vehicle (TIMEOUT)"
        return result_name.replace("_", " ").lower()

    async def _flush_setpoints(self, vehicle: _Vehicle) -> None:
        if vehicle.sender is not None and not vehicle.sender.done():
            await asyncio.shield(vehicle.sender)

    async def _send_setpoints(self, vehicle: _Vehicle, offboard: OffboardAsync) -> None:
        while (setpoint := vehicle.pending_setpoint) is not None:
            vehicle.pending_setpoint = None
            try:
                await offboard.set_velocity_ned(setpoint)
            except MavsdkError as exc:
                if str(exc) != vehicle.send_error:
                    vehicle.send_error = str(exc)
                    self._emit("link", f"setpoint not sent: {exc}", vehicle.spec.system_id, "warning")
                continue
            vehicle.last_setpoint = setpoint
            vehicle.setpoint_time_s = self._clock()
            vehicle.send_error = ""

    async def _watch_new_systems(self) -> None:
        assert self._mavsdk is not None
        async for _ in self._mavsdk.on_new_system():
            self._systems_changed.set()

    async def _bind_discovered(self) -> None:
        """Create plugins and telemetry tasks for each newly discovered expected vehicle (by system id)."""
        assert self._mavsdk is not None
        for system in await self._mavsdk.get_systems():
            system_id = await system.get_system_id()
            vehicle = self._vehicles.get(system_id)
            if vehicle is None:  # the relay forwards only fleet ids; a safety net all the same
                continue
            if vehicle.plugins is not None or not (
                await system.is_connected() and await system.has_autopilot()
            ):
                continue
            plugins = _Plugins(system, TelemetryAsync(system), ActionAsync(system), OffboardAsync(system))
            vehicle.plugins = plugins
            vehicle.cache.connected = True
            vehicle.tasks = start_streams(plugins.telemetry, vehicle.cache, self._on_status_text)
            vehicle.tasks.append(
                asyncio.create_task(self._watch_connection(vehicle, system), name=f"connection-{system_id}")
            )
            self._emit(
                "link", f"vehicle {system_id} connected on {vehicle.url.mavsdk_url}", system_id, "info"
            )

    async def _watch_connection(self, vehicle: _Vehicle, system: System) -> None:
        async for connected in system.is_connected_state():
            vehicle.cache.connected = connected
            vehicle.cache.changed.set()
            if connected:
                self._emit(
                    "link", f"vehicle {vehicle.spec.system_id} reconnected", vehicle.spec.system_id, "info"
                )
            else:
                self._emit(
                    "link",
                    f"vehicle {vehicle.spec.system_id}: heartbeats lost",
                    vehicle.spec.system_id,
                    "warning",
                )

    async def _set_rates(self, vehicle: _Vehicle) -> None:
        """Ask for position/velocity at the telemetry rate (both: MAVSDK uses their max) and slower state."""
        _, plugins = self._bound(vehicle.spec.system_id)
        telemetry = plugins.telemetry
        requests = [
            telemetry.set_rate_position(self._rate_hz),
            telemetry.set_rate_velocity_ned(self._rate_hz),
            telemetry.set_rate_landed_state(5.0),
            telemetry.set_rate_gps_info(1.0),
            telemetry.set_rate_battery(1.0),
        ]
        for result in await asyncio.gather(*requests, return_exceptions=True):
            if isinstance(result, MavsdkError):
                self._emit("link", f"telemetry rate not set: {result}", vehicle.spec.system_id, "warning")
            elif isinstance(result, BaseException):
                raise result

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

    async def _wait_all(
        self,
        system_ids: list[int],
        predicate: Callable[[VehicleTelemetry], bool],
        deadline: float,
        failure: str,
    ) -> None:
        """Wait for ``predicate`` on each of ``system_ids`` until ``deadline`` (loop time), else LinkError."""
        remaining = max(0.0, deadline - asyncio.get_running_loop().time())
        failures = await self.for_all(
            lambda sid: self._wait(predicate, sid, remaining, failure, "connect"), system_ids
        )
        failed = [sid for sid, error in failures.items() if error is not None]
        if failed:
            details = "; ".join(f"{sid}: {self.telemetry(sid).health_detail or 'healthy'}" for sid in failed)
            raise LinkError(f"{_plural('vehicle', failed)} {failure} in time ({details})")

    def _on_status_text(self, cache: VehicleCache, item: StatusText) -> None:
        severity = int(item.type)
        level = (
            "error"
            if severity >= StatusTextType.ERROR
            else "warning"
            if severity >= StatusTextType.WARNING
            else "info"
        )
        self._emit("statustext", item.text, cache.system_id, level)

    def relay_counters(self) -> dict[str, int]:
        """Messages the relay forwarded (``to_station``, ``to_vehicles``) and rejected (``spoofer``, ``stranger``,
        ``unsigned``, ``misaddressed``), since the link opened."""
        return dict(self._relay.counters) if self._relay is not None else {}

    def relay_cpu_time_s(self) -> float:
        """CPU time the relay thread used since the link opened, seconds."""
        return self._relay.cpu_time_s() if self._relay is not None else 0.0

    def _relay_event(self, text: str, level: str, system_id: int | None) -> None:
        """A relay report becomes an event; called on the relay's thread."""
        if self._loop is not None:
            try:
                self._loop.call_soon_threadsafe(self._emit, "link", text, system_id, level)
            except RuntimeError:  # the loop is already closed
                pass

    def _log_to_events(self, level: LogLevel, message: str) -> None:
        """A MAVSDK WARN/ERROR line becomes an event; called on MAVSDK's threads."""
        if level in _LOG_LEVEL and self._loop is not None:
            try:
                self._loop.call_soon_threadsafe(
                    self._emit, "link", f"MAVSDK: {message}", None, _LOG_LEVEL[level]
                )
            except RuntimeError:  # the loop is already closed
                pass

    def _emit(self, kind: str, text: str, system_id: int | None, level: str) -> None:
        if self._on_event is not None:
            self._on_event(
                Event(time_s=self._clock(), kind=kind, text=text, system_id=system_id, level=level)
            )


def _route_mavsdk_log(level: LogLevel, message: str, _file: str | None, _line: int) -> bool:
    """Swallow MAVSDK's stdout logging (pitfall 18); hand each line to the open links."""
    for link in _log_links.copy():  # a copy: links open and close on the loop thread meanwhile
        link._log_to_events(level, message)
    return True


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


def _ignore_mavsdk_error(call: Callable[..., object], *args: object) -> None:
    try:
        call(*args)
    except MavsdkError:
        pass


def _ids(ids: Sequence[int] | dict[int, Any]) -> str:
    return ", ".join(str(i) for i in ids)


def _plural(noun: str, ids: Sequence[int]) -> str:
    return f"{noun}{'s' if len(ids) > 1 else ''} {_ids(ids)}"
