"""What every MAVLink fleet link does the same way, whatever carries the bytes: :class:`LinkBase`.

The FleetLink semantics live here once: the vehicle registry and its telemetry caches, waits that end when a
vehicle is lost, actions confirmed from telemetry where an ACK proves nothing (armed state, modes), refusals
explained by the vehicle's own STATUSTEXT, the MIS_TAKEOFF_ALT set-and-read-back, the connect sequence. What goes
on the wire is an implementation's :class:`VehicleWire` (``link.mavsdk_vehicle`` over MAVSDK 4,
``sim.lockstep_link`` over virtual-time datagrams), which reports a failed request as a :class:`WireError`.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import LinkError
from groundstation.events import Event
from groundstation.link.telemetry import NO_HEALTH_REPORT, VehicleCache, convert_positions
from groundstation.link.types import ActionFailed, Failure, VehicleLinkSpec, VehicleLost, VehicleTelemetry
from groundstation.link.urls import ConnectionUrl, parse_connection

# armed state and mode arrive only in the 1 Hz HEARTBEAT: confirming them waits for ~6 heartbeats, so that a
# lossy radio does not turn an accepted command into a refusal (at 10 % loss, 3 heartbeats in a row are lost
# once in 1000 tries: the Monte Carlo saw it; 6 in a row once in a million)
ARM_CONFIRM_S = 6.0  # armed/disarmed must show in telemetry this long after the ACK
MODE_CONFIRM_S = 7.0  # a mode change must show in telemetry this long after the ACK (heartbeat lag ~1 s)
STATUS_TEXT_GRACE_S = 0.3  # after a refusal, wait this long for the vehicle's STATUSTEXT explaining it
STATUS_TEXT_LOOKBACK_S = 0.5  # a STATUSTEXT this long before the command started can still explain it
DISCOVERY_POLL_S = 0.5  # re-check discovery at least this often while connecting
DROPPED_POSITION_AGE_S = 1.0  # heartbeats timed out and positions this old: the vehicle dropped
PARAM_DEADLINE_S = 20.0  # a parameter set is retried (and read back) this long before it counts as refused
PARAM_RETRY_PAUSE_S = 0.2
PARAM_TOLERANCE = 1e-3  # read-back value must match within this (REAL32 on the wire)


class WireError(Exception):
    """One request that failed on the wire: ``result`` is MAVSDK's result name (COMMAND_DENIED, TIMEOUT, ...),
    ``failure`` its kind."""

    def __init__(self, result: str, origin: str, failure: Failure = Failure.REFUSED) -> None:
        super().__init__(f"{result}; origin: {origin}")
        self.result = result
        self.failure = failure


class VehicleWire(Protocol):
    """The requests of one vehicle as MAVSDK's Action/Offboard calls make them; each returns on the vehicle's
    answer and raises :class:`WireError` when there is none or it is not ACCEPTED."""

    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def kill(self) -> None: ...
    async def takeoff(self) -> None: ...
    async def land(self) -> None: ...
    async def hold(self) -> None: ...
    async def return_to_launch(self) -> None: ...
    async def set_takeoff_altitude(self, altitude_m: float) -> None: ...
    async def get_takeoff_altitude(self) -> float: ...
    async def offboard_start(self) -> None: ...  # WireError NOT_READY when no setpoint is streaming
    async def offboard_stop(self) -> None: ...
    async def prime(self, setpoint: tuple[float, float, float, float]) -> None: ...  # (n, e, d m/s, yaw deg)


@dataclass
class LinkVehicle:
    """One expected vehicle of a link: where it talks, its telemetry cache, the last setpoint handed over."""

    spec: VehicleLinkSpec
    url: ConnectionUrl
    cache: VehicleCache
    setpoint_time_s: float = -math.inf  # clock() when the newest setpoint was handed over
    last_setpoint: tuple[float, float, float, float] | None = None  # (n, e, d m/s, yaw deg); None after stop


V = TypeVar("V", bound=LinkVehicle)


class LinkBase(Generic[V]):
    """FleetLink's behaviour over a subclass's wire: ``_wire``, ``_discovered``, ``_set_rates`` and, where the
    link has more to do, the ``_discover`` / ``_missing_detail`` / ``_connected`` / ``_origin_fixed`` hooks."""

    def __init__(
        self,
        specs: Sequence[VehicleLinkSpec],
        make_vehicle: Callable[[VehicleLinkSpec, ConnectionUrl, VehicleCache], V],
        *,
        origin: GeodeticOrigin | None,
        clock: Callable[[], float] = time.monotonic,
        on_event: Callable[[Event], None] | None,
        telemetry_rate_hz: float,
    ) -> None:
        if not specs:
            raise LinkError("no vehicles given")
        self._vehicles: dict[int, V] = {}
        for spec in specs:
            if spec.system_id in self._vehicles:
                raise LinkError(f"vehicle {spec.system_id} is listed twice")
            if not 0 < spec.system_id < 256:
                raise LinkError(f"vehicle system id {spec.system_id} is not in 1..255")
            url = parse_connection(spec.connection)
            self._vehicles[spec.system_id] = make_vehicle(spec, url, VehicleCache(spec.system_id, clock))
        self._first_id = specs[0].system_id
        self._origin = origin
        self._clock = clock
        self._on_event = on_event
        self._rate_hz = telemetry_rate_hz
        self._systems_changed = asyncio.Event()

    # -- what a subclass provides ------------------------------------------------------------------------

    def _wire(self, vehicle: V) -> VehicleWire:
        raise NotImplementedError

    def _discovered(self, vehicle: V) -> bool:
        raise NotImplementedError

    async def _set_rates(self, vehicle: V) -> None:
        raise NotImplementedError

    async def _discover(self) -> None:
        """Take up newly discovered vehicles (called before each discovery check of ``connect``)."""

    def _missing_detail(self, missing: list[V]) -> str:
        """Why the vehicles that did not show up may be missing ("" when unknown)."""
        return ""

    def _connected(self) -> None:
        """Every vehicle discovered and its telemetry rates set."""

    def _origin_fixed(self, origin: GeodeticOrigin) -> None:
        """The shared origin is known (every cache has it)."""

    # -- connection ----------------------------------------------------------------------------------------

    async def connect(self, timeout_s: float = 10.0, require_healthy: bool = False) -> None:
        """Wait until every expected system id is discovered, set telemetry rates and fix the shared origin.

        Raises LinkError naming the vehicles (and their connections) that did not show up, had no home
        position for the origin, or (``require_healthy``) were not healthy in time.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            await self._discover()
            missing = [v for v in self._vehicles.values() if not self._discovered(v)]
            if not missing:
                break
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise LinkError(
                    f"{_plural('vehicle', [v.spec.system_id for v in missing])} not found on "
                    + ", ".join(v.url.mavsdk_url for v in missing) + f" within {timeout_s:g} s"
                    + self._missing_detail(missing))  # fmt: skip
            self._systems_changed.clear()
            try:
                await asyncio.wait_for(self._systems_changed.wait(), min(remaining, DISCOVERY_POLL_S))
            except TimeoutError:
                pass
        await asyncio.gather(*(self._set_rates(v) for v in self._vehicles.values()))
        self._connected()
        everyone = list(self._vehicles)
        await self._wait_all(everyone, lambda t: t.health_detail != NO_HEALTH_REPORT, deadline, "sent no state")
        if self._origin is None:
            await self._wait_all([self._first_id], lambda t: t.home is not None, deadline,
                                 "sent no home position (origin)")  # fmt: skip
            home = self.telemetry(self._first_id).home
            assert home is not None
            self._origin = GeodeticOrigin(*home)
        for vehicle in self._vehicles.values():
            vehicle.cache.set_origin(self._origin)
        self._origin_fixed(self._origin)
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

    # -- telemetry -----------------------------------------------------------------------------------------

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

        Raises VehicleLost if the vehicle's heartbeats stop meanwhile (or never resume, for a vehicle lost
        when the wait began), ActionFailed (NOT_REACHED) naming ``what`` on timeout.
        """
        return await self._wait(predicate, system_id, timeout_s, what, command=what)

    async def _wait(self, predicate: Callable[[VehicleTelemetry], bool], system_id: int, timeout_s: float,
                    what: str, command: str) -> VehicleTelemetry:  # fmt: skip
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
            raise VehicleLost(f"vehicle {system_id} lost: no heartbeat (waiting for {what})", system_id=system_id)
        raise ActionFailed(
            f"{what} not reached within {timeout_s:g} s (mode {snapshot.flight_mode}, "
            f"{'armed' if snapshot.armed else 'disarmed'}, {snapshot.landed_state.lower()})",
            system_id=system_id, command=command, failure=Failure.NOT_REACHED)  # fmt: skip

    async def _wait_all(self, system_ids: list[int], predicate: Callable[[VehicleTelemetry], bool],
                        deadline: float, failure: str) -> None:  # fmt: skip
        """Wait for ``predicate`` on each of ``system_ids`` until ``deadline`` (loop time), else LinkError."""
        remaining = max(0.0, deadline - asyncio.get_running_loop().time())
        failures = await self.for_all(lambda sid: self._wait(predicate, sid, remaining, failure, "connect"),
                                      system_ids)  # fmt: skip
        failed = [sid for sid, error in failures.items() if error is not None]
        if failed:
            details = "; ".join(f"{sid}: {self.telemetry(sid).health_detail or 'healthy'}" for sid in failed)
            raise LinkError(f"{_plural('vehicle', failed)} {failure} in time ({details})")

    # -- actions -------------------------------------------------------------------------------------------

    async def arm(self, system_id: int) -> None:
        """Arm (never MAVSDK's arm_force(): it is a forced disarm); confirmed from telemetry."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "arm", self._wire(vehicle).arm)
        await self._wait(lambda t: t.armed, system_id, ARM_CONFIRM_S, "armed", "arm")

    async def disarm(self, system_id: int) -> None:
        """Disarm (the vehicle refuses in the air); confirmed from telemetry."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "disarm", self._wire(vehicle).disarm)
        await self._wait(lambda t: not t.armed, system_id, ARM_CONFIRM_S, "disarmed", "disarm")

    async def kill(self, system_id: int) -> None:
        """Stop the motors at once, even in the air (the vehicle falls). Returns on the ACK."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "kill", self._wire(vehicle).kill)

    async def takeoff(self, system_id: int, altitude_m: float) -> None:
        """Set MIS_TAKEOFF_ALT (metres above home), then take off; returns on the ACK, not at altitude."""
        vehicle = self._bound(system_id)
        if not altitude_m > 0:
            raise ActionFailed(f"takeoff altitude must be above 0 m, got {altitude_m}", system_id=system_id,
                               command="takeoff", failure=Failure.NOT_READY)  # fmt: skip
        await self._set_takeoff_altitude(vehicle, float(altitude_m))
        await self._command(vehicle, "takeoff", self._wire(vehicle).takeoff)

    async def _set_takeoff_altitude(self, vehicle: V, altitude_m: float) -> int:
        """Set MIS_TAKEOFF_ALT and read it back, retrying within ``PARAM_DEADLINE_S``; returns the tries taken.

        On a lossy radio a PARAM_SET or its PARAM_VALUE echo is simply lost (MAVSDK then reports PARAMETER_ERROR
        or TIMEOUT): that is not a refusal. Only a value still not confirmed by a read-back at the deadline is.
        The number of tries goes to the event log whenever more than one was needed.
        """
        system_id, wire = vehicle.spec.system_id, self._wire(vehicle)
        deadline_s = self._clock() + PARAM_DEADLINE_S
        tries, last, failure = 0, "", Failure.REFUSED
        while True:
            tries += 1
            try:
                await wire.set_takeoff_altitude(altitude_m)
                read_m = float(await wire.get_takeoff_altitude())
            except WireError as exc:
                last, failure = exc.result, exc.failure
            else:
                if abs(read_m - altitude_m) <= PARAM_TOLERANCE:
                    if tries > 1:
                        self._emit("link", f"vehicle {system_id}: MIS_TAKEOFF_ALT {altitude_m:g} m confirmed "
                                   f"after {tries} tries", system_id, "warning")  # fmt: skip
                    return tries
                last, failure = f"read back {read_m:g} m", Failure.REFUSED
            if self._clock() + PARAM_RETRY_PAUSE_S >= deadline_s:
                raise ActionFailed(f"MIS_TAKEOFF_ALT {altitude_m:g} m not confirmed after {tries} tries in "
                                   f"{PARAM_DEADLINE_S:g} s (last: {last})", system_id=system_id,
                                   command="takeoff", failure=failure)  # fmt: skip
            await asyncio.sleep(PARAM_RETRY_PAUSE_S)

    async def hold(self, system_id: int) -> None:
        """Switch to HOLD (position hold in the air); confirmed from the flight mode telemetry."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "hold", self._wire(vehicle).hold)
        await self._confirm_mode(vehicle, "hold", ("HOLD",))

    async def land(self, system_id: int) -> None:
        """Land where it is; returns on the ACK (watch ``landed_state``/``armed`` for the touchdown)."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "land", self._wire(vehicle).land)

    async def return_to_launch(self, system_id: int) -> None:
        """Fly home and land; confirmed from the flight mode telemetry."""
        vehicle = self._bound(system_id)
        await self._command(vehicle, "return to launch", self._wire(vehicle).return_to_launch)
        await self._confirm_mode(vehicle, "return to launch", ("RETURN_TO_LAUNCH", "LAND"))

    async def round_trip_s(self, system_id: int) -> float:
        """One parameter read (PARAM_REQUEST_READ -> PARAM_VALUE) timed: the link's round trip, seconds
        (resends included when a packet was lost). A failed read raises ActionFailed at once, named by its
        result (no STATUSTEXT explains a lost packet)."""
        vehicle = self._bound(system_id)
        started_s = self._clock()
        try:
            await self._wire(vehicle).get_takeoff_altitude()
        except WireError as exc:
            raise ActionFailed(exc.result, system_id=system_id, command="round trip", failure=exc.failure) from exc
        return self._clock() - started_s

    async def _start_offboard(self, vehicle: V, setpoint: tuple[float, float, float, float]) -> None:
        """Switch to OFFBOARD with ``setpoint`` streaming; confirmed. MAVSDK stops streaming by itself 3 s after
        priming without start() (pitfall 6): then prime again and retry once."""
        wire = self._wire(vehicle)
        try:
            await self._command(vehicle, "offboard", wire.offboard_start)
        except ActionFailed as refused:
            if refused.failure is not Failure.NOT_READY:
                raise
            await self._command(vehicle, "offboard", lambda: wire.prime(setpoint))
            await self._command(vehicle, "offboard", wire.offboard_start)
        await self._confirm_mode(vehicle, "offboard", ("OFFBOARD",))

    async def _stop_offboard(self, vehicle: V) -> None:
        """Stop streaming (the caller dropped pending setpoints) and switch to HOLD; confirmed."""
        vehicle.last_setpoint = None
        await self._command(vehicle, "stop offboard", self._wire(vehicle).offboard_stop)
        await self._confirm_mode(vehicle, "stop offboard", ("HOLD",))

    def setpoint_age_s(self, system_id: int) -> float:
        """Seconds since the last setpoint was handed over for this vehicle (inf if never)."""
        return self._clock() - self._vehicle(system_id).setpoint_time_s

    async def for_all(
        self, coro_fn: Callable[[int], Awaitable[Any]], system_ids: Sequence[int] | None = None
    ) -> dict[int, Exception | None]:
        """Run ``coro_fn(system_id)`` for every vehicle concurrently; one failure doesn't stop the others."""
        return await for_all(coro_fn, list(self._vehicles) if system_ids is None else list(system_ids))

    # -- internals -----------------------------------------------------------------------------------------

    def _vehicle(self, system_id: int) -> V:
        try:
            return self._vehicles[system_id]
        except KeyError:
            raise LinkError(f"vehicle {system_id} is not in this fleet ({_ids(self._vehicles)})") from None

    def _bound(self, system_id: int) -> V:
        """The vehicle; LinkError before it was discovered."""
        vehicle = self._vehicle(system_id)
        if not self._discovered(vehicle):
            raise LinkError(f"vehicle {system_id} has not been discovered on {vehicle.url.mavsdk_url}")
        return vehicle

    async def _command(self, vehicle: V, command: str, call: Callable[[], Awaitable[Any]]) -> None:
        """``call()``; a WireError becomes ActionFailed with the vehicle's own reason where it gave one."""
        started_s = self._clock()
        try:
            await call()
        except WireError as exc:
            reason = await self._refusal_reason(vehicle, started_s, exc)
            raise ActionFailed(reason, system_id=vehicle.spec.system_id, command=command,
                               failure=exc.failure) from exc  # fmt: skip

    async def _refusal_reason(self, vehicle: V, started_s: float, exc: WireError) -> str:
        """The vehicle's own STATUSTEXT explaining the refusal if it sent one, else the result in words."""
        since_s = started_s - STATUS_TEXT_LOOKBACK_S
        cache = vehicle.cache
        # the STATUSTEXT may still be queued behind the ACK: give it a moment
        await cache.wait_for(lambda: cache.status_text_since(since_s) is not None, STATUS_TEXT_GRACE_S)
        text = cache.status_text_since(since_s)
        if text is not None:
            return f"{text} ({exc.result})"
        if exc.failure is Failure.NO_ANSWER:
            return f"no answer from the vehicle ({exc.result})"
        return exc.result.replace("_", " ").lower()

    async def _confirm_mode(self, vehicle: V, command: str, modes: tuple[str, ...]) -> None:
        """Wait for the mode in telemetry: PX4's first DO_SET_MODE ACK is always ACCEPTED and MAVSDK returns on
        it, so a refusal (the second ACK) shows only as the mode not changing; its STATUSTEXT says why."""
        started_s = self._clock()
        try:
            await self._wait(lambda t: t.flight_mode in modes, vehicle.spec.system_id, MODE_CONFIRM_S,
                             f"flight mode {' or '.join(modes)}", command)  # fmt: skip
        except ActionFailed as refused:
            why = vehicle.cache.status_text_since(started_s - STATUS_TEXT_LOOKBACK_S)
            if why is None:
                raise
            raise ActionFailed(f"{refused.reason}: {why}", system_id=refused.system_id, command=command,
                               failure=refused.failure) from None  # fmt: skip

    def _emit(self, kind: str, text: str, system_id: int | None, level: str) -> None:
        if self._on_event is not None:
            self._on_event(Event(time_s=self._clock(), kind=kind, text=text, system_id=system_id, level=level))


async def for_all(coro_fn: Callable[[int], Awaitable[Any]], ids: Sequence[int]) -> dict[int, Exception | None]:
    """``coro_fn(id)`` for each id concurrently; each one's exception (None: done) by id. A BaseException that is
    not an Exception (cancellation, KeyboardInterrupt) is raised."""
    results = await asyncio.gather(*(coro_fn(sid) for sid in ids), return_exceptions=True)
    outcome: dict[int, Exception | None] = {}
    for sid, result in zip(ids, results, strict=True):
        if isinstance(result, BaseException) and not isinstance(result, Exception):
            raise result
        outcome[sid] = result if isinstance(result, Exception) else None
    return outcome


def _ids(ids: Sequence[int] | dict[int, Any]) -> str:
    return ", ".join(str(i) for i in ids)


def _plural(noun: str, ids: Sequence[int]) -> str:
    return f"{noun}{'s' if len(ids) > 1 else ''} {_ids(ids)}"
