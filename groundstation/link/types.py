"""What the engine sees of a fleet link: the :class:`FleetLink` protocol, its value types and typed failures.

Imports no mavsdk: the engine (station, failsafes, snapshots) depends on this module only. Implementations:
``link.mavsdk_fleet.MavsdkFleetLink`` (MAVSDK 4 over the relay), ``sim.lockstep_link.LockstepLink`` (MAVLink in
virtual time) and the in-memory fake of the fast test tier (``tests/fakelink.py``).

Every action either returns (done, confirmed from telemetry where an ACK proves nothing) or raises:
:class:`ActionFailed` (a :class:`CommandRefused` whose ``failure`` says what kind: the vehicle refused, never
answered, or did not reach the state in time) or :class:`VehicleLost` (a :class:`LinkError`: heartbeats stopped).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, Self

import numpy as np

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import CommandRefused, LinkError


class Failure(enum.Enum):
    """Why an action did not succeed."""

    REFUSED = "refused"  # the vehicle answered no (denied, failed, unsupported, a parameter not confirmed)
    NO_ANSWER = "no answer"  # no answer to any resend (MAVSDK's TIMEOUT): the command may be tried again
    NOT_REACHED = "not reached"  # accepted, but telemetry did not show the wanted state in time
    NOT_READY = "not ready"  # the link cannot send it yet (no setpoint streaming, a bad argument)


class ActionFailed(CommandRefused):
    """An action a vehicle did not carry out; ``failure`` says how, ``reason`` says why in words."""

    def __init__(self, reason: str, *, system_id: int | None = None, command: str | None = None,
                 failure: Failure = Failure.REFUSED) -> None:  # fmt: skip
        self.failure = failure
        super().__init__(reason, system_id=system_id, command=command)


class VehicleLost(LinkError):
    """A vehicle's heartbeats stopped while an action or a wait was going on."""

    def __init__(self, message: str, *, system_id: int) -> None:
        self.system_id = system_id
        super().__init__(message)


@dataclass(frozen=True)
class VehicleLinkSpec:
    """One expected vehicle: its MAVLink system id and where it talks to the station."""

    system_id: int
    connection: str  # "udpin://127.0.0.1:14540" (MAVSDK 4) or pymavlink-style "udpin:127.0.0.1:14540"; see urls.py


@dataclass(frozen=True)
class VehicleTelemetry:
    """Latest value of each stream of one vehicle; positions in the COMMON NED frame (metres)."""

    system_id: int
    connected: bool  # heartbeats arriving (MAVSDK drops a vehicle 3 s after its last HEARTBEAT)
    pos_ned_m: np.ndarray | None  # (3,) north/east/down around the shared origin, from the GLOBAL position
    vel_ned_mps: np.ndarray | None  # (3,) north/east/down velocity (GLOBAL_POSITION_INT)
    yaw_deg: float | None  # heading, 0 = north, clockwise
    position_time_s: float  # clock() when the last position arrived (-inf before the first one)
    armed: bool
    flight_mode: str  # MAVSDK FlightMode name: HOLD, OFFBOARD, TAKEOFF, LAND, RETURN_TO_LAUNCH, ...
    landed_state: str  # ON_GROUND, TAKING_OFF, IN_AIR, LANDING, UNKNOWN
    in_air: bool
    health_ok: bool  # global + local + home position ok and armable
    health_detail: str  # what is not ok, "" when all is
    battery_pct: float | None  # 0..100
    gps_fix: str  # FixType name: NO_GPS, NO_FIX, FIX_2D, FIX_3D, ...
    gps_satellites: int
    home: tuple[float, float, float] | None  # (latitude_deg, longitude_deg, absolute altitude_m AMSL)
    last_status_text: str
    # metres above the vehicle's own ground (its home): its altitude minus the altitude it last measured on the
    # ground while disarmed (None before that; PX4 sets home at arming). Not HOME_POSITION: PX4 keeps correcting
    # that by ~1 m steps after take-off.
    height_m: float | None = None
    # clock() of the first of the latest run of positions (with velocities) that all stayed within
    # UNCHANGED_POSITION_M / UNCHANGED_VELOCITY_MPS of each other (inf: none yet); see ``link.telemetry``
    unchanged_since_s: float = math.inf
    positions_received: int = 0  # positions stored since the cache was made (the stream's rate over any window)

    def link_age_s(self, now_s: float) -> float:
        """Seconds since the last position arrived (inf before the first one)."""
        return now_s - self.position_time_s

    def unchanged_s(self) -> float:
        """Seconds over which positions kept arriving with position and velocity unchanged (0 while they change;
        a link that stopped delivering does not count: that is its age)."""
        return max(0.0, self.position_time_s - self.unchanged_since_s)


class FleetLink(Protocol):
    """The station's view of the vehicles: cached telemetry, confirmed actions, a non-blocking setpoint send.

    An async context manager; ``connect`` before anything else. System ids are MAVLink system ids; positions
    and velocities are in the common NED frame around :attr:`origin` (metres, m/s); times are the link's clock.
    """

    async def __aenter__(self) -> Self: ...

    async def __aexit__(self, *exc_info: object) -> None: ...

    async def connect(self, timeout_s: float = 10.0, require_healthy: bool = False) -> None:
        """Every vehicle discovered, reporting state, the origin fixed; LinkError naming who did not."""
        ...

    @property
    def origin(self) -> GeodeticOrigin | None:
        """The shared origin of the common NED frame (None until ``connect`` fixed it)."""
        ...

    @property
    def system_ids(self) -> list[int]:
        """Expected system ids, in the order given."""
        ...

    def telemetry(self, system_id: int) -> VehicleTelemetry:
        """The latest cached values of one vehicle (never waits)."""
        ...

    def all_telemetry(self) -> dict[int, VehicleTelemetry]:
        """The latest cached values of every vehicle, by system id."""
        ...

    async def wait_until(
        self, predicate: Callable[[VehicleTelemetry], bool], system_id: int, timeout_s: float, what: str
    ) -> VehicleTelemetry:
        """Until ``predicate`` holds; ActionFailed (NOT_REACHED) naming ``what`` on timeout, VehicleLost."""
        ...

    async def arm(self, system_id: int) -> None: ...

    async def disarm(self, system_id: int) -> None: ...

    async def kill(self, system_id: int) -> None: ...

    async def takeoff(self, system_id: int, altitude_m: float) -> None:
        """Take off to ``altitude_m`` above home; returns on the vehicle's answer, not at altitude."""
        ...

    async def hold(self, system_id: int) -> None: ...

    async def land(self, system_id: int) -> None: ...

    async def return_to_launch(self, system_id: int) -> None: ...

    async def start_offboard(self, system_id: int) -> None: ...

    async def stop_offboard(self, system_id: int) -> None: ...

    async def round_trip_s(self, system_id: int) -> float:
        """One timed request/answer: the link's round trip, seconds."""
        ...

    def send_velocity_ned_nowait(
        self, system_id: int, vel_ned_mps: tuple[float, float, float], yaw_deg: float
    ) -> None:
        """Hand a velocity setpoint (common NED, m/s; yaw degrees from north) over without waiting (latest wins)."""
        ...

    def halt_from_thread(self, system_ids: Sequence[int]) -> None:
        """Zero velocity, then HOLD, for each vehicle, without the asyncio loop (the watchdog's last resort)."""
        ...

    def setpoint_age_s(self, system_id: int) -> float:
        """Seconds since the last setpoint was handed over (inf if never)."""
        ...

    async def for_all(
        self, coro_fn: Callable[[int], Awaitable[Any]], system_ids: Sequence[int] | None = None
    ) -> dict[int, Exception | None]:
        """``coro_fn(system_id)`` for every vehicle concurrently; each one's exception (or None) by id."""
        ...


# What the station builds its link with (``MavsdkFleetLink``, ``LockstepLink``, the tests' fake), called as
# ``factory(specs, *, origin, clock, on_event, telemetry_rate_hz, signing_key=None)`` (``signing_key`` is passed
# only when the mission signs its links).
LinkFactory = Callable[..., FleetLink]
