"""One vehicle over MAVSDK 4: its ``System``, telemetry subscriptions and requests, MAVSDK errors as typed results.

:class:`MavsdkVehicle` is the :class:`~groundstation.link.base.VehicleWire` of the MAVSDK link: every request
returns on the vehicle's answer or raises :class:`~groundstation.link.base.WireError`, whose ``failure`` comes
from MAVSDK's result enum (never from its text): TIMEOUT is no answer, NO_SETPOINT_SET is "not ready", the rest a
refusal. Telemetry goes into a :class:`~groundstation.link.telemetry.VehicleCache` (latest value only).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from enum import Enum
from typing import Any, TypeVar

from mavsdk.asyncio import MavsdkError, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import StatusText, TelemetryAsync
from mavsdk.plugins.action.action import ActionResult
from mavsdk.plugins.offboard.offboard import OffboardResult
from mavsdk.plugins.telemetry.telemetry import TelemetryResult

from groundstation.link.base import WireError
from groundstation.link.telemetry import VehicleCache
from groundstation.link.types import Failure

T = TypeVar("T")

# MAVSDK results that are not a refusal, by enum member (the enums are IntEnums of overlapping values: keyed by
# member identity, never by value)
_FAILURES: dict[Enum, Failure] = {
    ActionResult.TIMEOUT: Failure.NO_ANSWER,
    OffboardResult.TIMEOUT: Failure.NO_ANSWER,
    TelemetryResult.TIMEOUT: Failure.NO_ANSWER,
    OffboardResult.NO_SETPOINT_SET: Failure.NOT_READY,
}


def wire_error(exc: MavsdkError) -> WireError:
    """A MAVSDK error as a typed WireError: MAVSDK's result name, its kind of failure."""
    result = getattr(exc, "result", None)
    if not isinstance(result, Enum):
        return WireError(str(exc), "mavsdk")
    failure = next((f for member, f in _FAILURES.items() if member is result), Failure.REFUSED)
    return WireError(result.name, str(getattr(exc, "origin", "")), failure)


async def _call(request: Awaitable[T]) -> T:
    try:
        return await request
    except MavsdkError as exc:
        raise wire_error(exc) from exc


class MavsdkVehicle:
    """The MAVSDK plugins of one discovered vehicle, and its requests (see the module docstring)."""

    def __init__(self, system: System) -> None:
        self.system = system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)

    # -- requests (VehicleWire) ----------------------------------------------------------------------------

    async def arm(self) -> None:
        await _call(self.action.arm())  # never arm_force(): MAVSDK sends a forced DISARM for it (pitfall 2)

    async def disarm(self) -> None:
        await _call(self.action.disarm())

    async def kill(self) -> None:
        await _call(self.action.kill())

    async def takeoff(self) -> None:
        await _call(self.action.takeoff())

    async def land(self) -> None:
        await _call(self.action.land())

    async def hold(self) -> None:
        await _call(self.action.hold())

    async def return_to_launch(self) -> None:
        await _call(self.action.return_to_launch())

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        await _call(self.action.set_takeoff_altitude(altitude_m))

    async def get_takeoff_altitude(self) -> float:
        return float(await _call(self.action.get_takeoff_altitude()))

    async def offboard_start(self) -> None:
        await _call(self.offboard.start())

    async def offboard_stop(self) -> None:
        await _call(self.offboard.stop())

    async def prime(self, setpoint: tuple[float, float, float, float]) -> None:
        """Hand one velocity setpoint (n, e, d m/s, yaw deg) to MAVSDK, which resends it at 20 Hz (pitfall 4)."""
        await _call(self.offboard.set_velocity_ned(VelocityNedYaw(*setpoint)))

    def halt_blocking(self, yaw_deg: float) -> None:
        """Zero velocity, then HOLD, blocking this thread (never the station's loop); errors are ignored.

        MAVSDK 4's public API is asyncio only (its blocking plugins hide behind the wrappers' private ``_plugin``),
        so the requests run on a private event loop of the calling thread, whose executor makes the blocking C
        calls: the station's loop, which may be the stuck thing, is not involved.
        """

        async def halt() -> None:
            asyncio.get_running_loop().set_default_executor(ThreadPoolExecutor(max_workers=1))
            for request in (self.prime((0.0, 0.0, 0.0, yaw_deg)), self.hold()):
                try:
                    await request
                except WireError:
                    pass

        asyncio.run(halt())

    # -- telemetry -----------------------------------------------------------------------------------------

    async def set_rates(self, rate_hz: float) -> list[WireError]:
        """Position and velocity at ``rate_hz`` (both: MAVSDK uses their max), slower state; what failed."""
        telemetry = self.telemetry
        requests = [
            telemetry.set_rate_position(rate_hz),
            telemetry.set_rate_velocity_ned(rate_hz),
            telemetry.set_rate_landed_state(5.0),
            telemetry.set_rate_gps_info(1.0),
            telemetry.set_rate_battery(1.0),
        ]
        failed = []
        for result in await asyncio.gather(*requests, return_exceptions=True):
            if isinstance(result, MavsdkError):
                failed.append(wire_error(result))
            elif isinstance(result, BaseException):
                raise result
        return failed

    def start_streams(self, cache: VehicleCache, on_status_text: Callable[[StatusText], None]) -> list[asyncio.Task[None]]:
        """Start one storing task per stream; the caller owns (and cancels) the returned tasks."""
        telemetry = self.telemetry

        def status_text(item: StatusText) -> None:
            cache.store_status_text(item)
            on_status_text(item)

        streams: list[tuple[AsyncIterator[Any], Callable[[Any], None]]] = [
            (telemetry.subscribe_position(), cache.store_position),
            (telemetry.subscribe_velocity_ned(), cache.store_velocity),
            (telemetry.subscribe_heading(), cache.store_heading),
            (telemetry.subscribe_armed(), cache.store_armed),
            (telemetry.subscribe_flight_mode(), cache.store_flight_mode),
            (telemetry.subscribe_landed_state(), cache.store_landed_state),
            (telemetry.subscribe_in_air(), cache.store_in_air),
            (telemetry.subscribe_health(), cache.store_health),
            (telemetry.subscribe_battery(), cache.store_battery),
            (telemetry.subscribe_gps_info(), cache.store_gps_info),
            (telemetry.subscribe_home(), cache.store_home),
            (telemetry.subscribe_status_text(), status_text),
        ]
        return [
            asyncio.create_task(
                _store_each(stream, store, cache), name=f"telemetry-{cache.system_id}-{store.__name__}"
            )
            for stream, store in streams
        ]

    def connection_changes(self) -> AsyncIterator[bool]:
        """True/False on each change of MAVSDK's heartbeat-based connection state (no initial value)."""
        return self.system.is_connected_state()


async def _store_each(stream: AsyncIterator[Any], store: Callable[[Any], None], cache: VehicleCache) -> None:
    async for item in stream:
        store(item)
        cache.changed.set()
