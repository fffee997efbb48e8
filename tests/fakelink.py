"""An in-memory fleet link for the fast test tier: the real link semantics over vehicles that are plain state.

The idea of httpx's ``MockTransport``: :class:`FakeLink` is the real :class:`~groundstation.link.base.LinkBase`
(confirmations from telemetry, refusals explained by the vehicle's STATUSTEXT, waits that end when a vehicle is
lost, the connect sequence) over an in-memory wire instead of MAVLink. Each :class:`FakeVehicle` is a few fields
(mode, armed, in air, position and velocity in the common NED frame) stepped at ``PHYSICS_HZ``: its velocity
follows the commanded one with a first-order lag, take-off climbs, land and RTL descend, and it answers requests
as PX4 would (arm only on the ground, take-off only armed, offboard only with setpoints streaming, offboard loss
-> HOLD after 1 s). A test scripts it: refuse a request with a reason, leave one unanswered, lose the vehicle
(no heartbeat, no telemetry, deaf), freeze its telemetry. Its fields are the truth the tests judge on.

Run it in virtual time (``groundstation.sim.virtual_loop.run_virtual``, the station's ``clock=loop.time``,
``watchdog=False``): a minute of flight takes well under a second.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from groundstation.core.frames import GeodeticOrigin, ned_to_geodetic
from groundstation.events import Event
from groundstation.link.base import LinkBase, LinkVehicle, WireError
from groundstation.link.telemetry import (
    STATUS_ERROR,
    Heading,
    Health,
    Named,
    Position,
    StatusTextItem,
    Velocity,
    status_level,
)
from groundstation.link.types import Failure, VehicleLinkSpec
from groundstation.mission.schema import Mission

PHYSICS_HZ = 50.0
PX4_HOME = GeodeticOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL's default home
ANSWER_S = 0.01  # a vehicle answers a request this long after it was sent
NO_ANSWER_S = 2.0  # MAVSDK's TIMEOUT: 4 sends 0.5 s apart
HEARTBEAT_TIMEOUT_S = 3.0  # MAVSDK: "disconnected" this long after the last heartbeat
OFFBOARD_LOSS_S = 1.0  # PX4's COM_OF_LOSS_T: no setpoint this long in OFFBOARD -> HOLD
VELOCITY_TAU_S = 0.3  # first-order lag of the velocity response
CLIMB_MPS, DESCENT_MPS, RTL_MPS = 1.5, 1.0, 3.0


@dataclass
class FakeVehicle:
    """One vehicle's truth and script. Positions in the common NED frame around the fleet's reference, metres."""

    system_id: int
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    home_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mode: str = "HOLD"  # MAVSDK FlightMode names
    armed: bool = False
    in_air: bool = False
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT, above home
    setpoint: tuple[float, float, float, float] | None = None  # streaming (n, e, d m/s, yaw deg), None: stopped
    setpoint_s: float = -math.inf  # when the vehicle last heard a setpoint
    # the script
    refusals: dict[str, str] = field(default_factory=dict)  # request -> the STATUSTEXT it is refused with
    unanswered: set[str] = field(default_factory=set)  # requests that get no answer (MAVSDK's TIMEOUT)
    lost_s: float | None = None  # since when it is lost: no heartbeat, no telemetry, hears nothing
    frozen: bool = False  # telemetry keeps arriving, with the same values
    requests: list[str] = field(default_factory=list)  # every request it heard, in order

    def refuse(self, request: str, reason: str) -> None:
        """Refuse ``request`` (arm, takeoff, hold, land, ...) with ``reason`` as its STATUSTEXT."""
        self.refusals[request] = reason

    def ignore(self, request: str) -> None:
        """Never answer ``request``."""
        self.unanswered.add(request)

    def freeze(self) -> None:
        """From now on, telemetry repeats its last values."""
        self.frozen = True

    @property
    def lost(self) -> bool:
        return self.lost_s is not None

    @property
    def landed(self) -> bool:
        return not self.in_air


class FakeFleet:
    """The fake vehicles of one test and the link factory the station builds its link with (``fleet.factory``).

    ``start_ne_m``: each vehicle's start (north, east), metres from the reference (the first home by default).
    """

    def __init__(self, system_ids: Sequence[int], start_ne_m: Sequence[tuple[float, float]],
                 reference: GeodeticOrigin = PX4_HOME) -> None:  # fmt: skip
        self.reference = reference
        self.vehicles = {sid: FakeVehicle(sid, np.array([n, e, 0.0]), home_ned_m=np.array([n, e, 0.0]))
                         for sid, (n, e) in zip(system_ids, start_ne_m, strict=True)}  # fmt: skip
        self.link: FakeLink | None = None
        self._clock: Callable[[], float] = lambda: 0.0

    @classmethod
    def for_mission(cls, mission: Mission) -> Self:
        """The mission's fleet where ``--sim`` would start it (``sim.start_offsets_ne_m``, else a row east)."""
        ids = [v.system_id for v in mission.fleet]
        offsets = mission.sim.start_offsets_ne_m or [(0.0, i * mission.sim.start_spacing_m) for i in range(len(ids))]
        return cls(ids, [(float(n), float(e)) for n, e in offsets])

    def __getitem__(self, system_id: int) -> FakeVehicle:
        return self.vehicles[system_id]

    def factory(self, specs: Sequence[VehicleLinkSpec], *, origin: GeodeticOrigin | None,
                clock: Callable[[], float], on_event: Callable[[Event], None] | None, telemetry_rate_hz: float,
                signing_key: bytes | None = None) -> FakeLink:  # fmt: skip
        """The ``LinkFactory``: one FakeLink over these vehicles."""
        self._clock = clock
        self.link = FakeLink(self, specs, origin=origin, clock=clock, on_event=on_event,
                             telemetry_rate_hz=telemetry_rate_hz)  # fmt: skip
        return self.link

    def lose(self, system_id: int) -> None:
        """The vehicle's link goes down both ways, for good."""
        self.vehicles[system_id].lost_s = self._clock()


@dataclass
class _Vehicle(LinkVehicle):
    truth: FakeVehicle | None = None
    wire: _Wire | None = None
    heard: bool = True  # the link's view: heartbeats arriving


class _Wire:
    """The requests of one fake vehicle (``VehicleWire``), answered from its state and script."""

    def __init__(self, link: FakeLink, truth: FakeVehicle) -> None:
        self._link, self._v = link, truth

    async def _answer(self, request: str) -> None:
        """Wait for the answer to ``request``: none (TIMEOUT) when lost or unanswered, a refusal when scripted."""
        v = self._v
        v.requests.append(request)
        if v.lost or request in v.unanswered:
            await asyncio.sleep(NO_ANSWER_S)
            raise WireError("TIMEOUT", f"{request}()", Failure.NO_ANSWER)
        await asyncio.sleep(ANSWER_S)
        reason = v.refusals.get(request)
        if reason is not None:
            self._link.status_text(v.system_id, reason)
            raise WireError("COMMAND_DENIED", f"{request}()")

    def _deny(self, request: str, text: str) -> None:
        """PX4 refuses what its state does not allow, saying why."""
        self._link.status_text(self._v.system_id, text)
        raise WireError("COMMAND_DENIED", f"{request}()")

    async def arm(self) -> None:
        await self._answer("arm")
        if self._v.in_air:
            self._deny("arm", "Arming denied: already in air")
        self._v.armed = True

    async def disarm(self) -> None:
        await self._answer("disarm")
        if self._v.in_air:
            self._deny("disarm", "Disarming denied: not landed")
        self._v.armed = False

    async def kill(self) -> None:
        await self._answer("kill")
        v = self._v
        v.armed, v.in_air, v.vel_ned_mps = False, False, np.zeros(3)
        v.pos_ned_m[2] = v.home_ned_m[2]  # it falls

    async def takeoff(self) -> None:
        await self._answer("takeoff")
        if not self._v.armed:
            self._deny("takeoff", "Takeoff denied: not armed")
        self._v.mode, self._v.in_air = "TAKEOFF", True

    async def land(self) -> None:
        await self._answer("land")
        self._v.mode = "LAND"

    async def hold(self) -> None:
        await self._answer("hold")
        self._v.mode = "HOLD"

    async def return_to_launch(self) -> None:
        await self._answer("return_to_launch")
        self._v.mode = "RETURN_TO_LAUNCH"

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        await self._answer("set_takeoff_altitude")
        self._v.takeoff_alt_m = altitude_m

    async def get_takeoff_altitude(self) -> float:
        await self._answer("get_takeoff_altitude")
        return self._v.takeoff_alt_m

    async def offboard_start(self) -> None:
        if self._v.setpoint is None:  # MAVSDK refuses itself: nothing is streaming
            raise WireError("NO_SETPOINT_SET", "start()", Failure.NOT_READY)
        await self._answer("offboard_start")
        self._v.mode = "OFFBOARD"

    async def offboard_stop(self) -> None:
        self._v.setpoint = None
        await self._answer("offboard_stop")
        self._v.mode = "HOLD"

    async def prime(self, setpoint: tuple[float, float, float, float]) -> None:
        self._link.stream(self._v, setpoint)


class FakeLink(LinkBase[_Vehicle]):
    """The FleetLink protocol over :class:`FakeFleet`'s vehicles (see the module docstring)."""

    def __init__(self, fleet: FakeFleet, specs: Sequence[VehicleLinkSpec], **kwargs: Any) -> None:
        super().__init__(specs, _Vehicle, **kwargs)
        self._fleet = fleet
        for sid, vehicle in self._vehicles.items():
            vehicle.truth = fleet.vehicles[sid]
            vehicle.wire = _Wire(self, vehicle.truth)
        self._physics: asyncio.Task[None] | None = None
        self._tasks: list[asyncio.Task[Any]] = []

    async def __aenter__(self) -> Self:
        self._physics = asyncio.create_task(self._run_physics(), name="fake-physics")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        tasks = [t for t in (self._physics, *self._tasks) if t is not None]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    # -- LinkBase hooks ------------------------------------------------------------------------------------

    def _wire(self, vehicle: _Vehicle) -> _Wire:
        assert vehicle.wire is not None
        return vehicle.wire

    def _discovered(self, vehicle: _Vehicle) -> bool:
        return True

    async def _set_rates(self, vehicle: _Vehicle) -> None:
        """Telemetry comes at PHYSICS_HZ whatever is asked."""

    # -- setpoints -----------------------------------------------------------------------------------------

    async def start_offboard(self, system_id: int) -> None:
        vehicle = self._bound(system_id)
        assert vehicle.last_setpoint is not None, "the station streams setpoints before it starts offboard"
        await self._start_offboard(vehicle, vehicle.last_setpoint)

    async def stop_offboard(self, system_id: int) -> None:
        await self._stop_offboard(self._bound(system_id))

    def send_velocity_ned_nowait(self, system_id: int, vel_ned_mps: tuple[float, float, float],
                                 yaw_deg: float) -> None:  # fmt: skip
        vehicle = self._bound(system_id)
        setpoint = (*(float(x) for x in vel_ned_mps), float(yaw_deg))
        assert vehicle.truth is not None
        self.stream(vehicle.truth, setpoint)  # type: ignore[arg-type]
        vehicle.last_setpoint, vehicle.setpoint_time_s = setpoint, self._clock()  # type: ignore[assignment]

    def halt_from_thread(self, system_ids: Sequence[int]) -> None:
        """Zero velocity, then HOLD (called on the loop here: virtual time has no watchdog thread)."""
        for sid in system_ids:
            truth = self._fleet.vehicles[sid]
            if not truth.lost:
                self.stream(truth, (0.0, 0.0, 0.0, 0.0))
                truth.mode = "HOLD"

    def stream(self, truth: FakeVehicle, setpoint: tuple[float, float, float, float]) -> None:
        """MAVSDK streams ``setpoint`` (resent at 20 Hz): the vehicle hears it unless it is lost."""
        truth.setpoint = setpoint
        if not truth.lost:
            truth.setpoint_s = self._clock()

    def status_text(self, system_id: int, text: str) -> None:
        """The vehicle says ``text`` (an error STATUSTEXT), as PX4 does when it refuses."""
        self._vehicles[system_id].cache.store_status_text(StatusTextItem(STATUS_ERROR, text))
        self._emit("statustext", text, system_id, status_level(STATUS_ERROR))

    # -- the vehicles --------------------------------------------------------------------------------------

    async def _run_physics(self) -> None:
        dt = 1.0 / PHYSICS_HZ
        for vehicle in self._vehicles.values():
            assert vehicle.truth is not None
            ref = self._fleet.reference
            lat, lon, alt = ned_to_geodetic(vehicle.truth.home_ned_m, ref)
            vehicle.cache.store_home(Position(float(lat), float(lon), float(alt)))
        while True:
            now = self._clock()
            for vehicle in self._vehicles.values():
                assert vehicle.truth is not None
                _step(vehicle.truth, now, dt)
                self._report(vehicle, now)
            await asyncio.sleep(dt)

    def _report(self, vehicle: _Vehicle, now: float) -> None:
        """What the link hears of the vehicle: everything, nothing (lost), or the same again (frozen)."""
        truth, cache = vehicle.truth, vehicle.cache
        assert truth is not None
        sid = truth.system_id
        if truth.lost:
            assert truth.lost_s is not None
            if vehicle.heard and now - truth.lost_s >= HEARTBEAT_TIMEOUT_S:
                vehicle.heard = cache.connected = False
                cache.changed.set()
                self._emit("link", f"vehicle {sid}: heartbeats lost", sid, "warning")
            return
        if not truth.frozen or cache.geodetic is None:
            lat, lon, alt = ned_to_geodetic(truth.pos_ned_m, self._fleet.reference)
            position = Position(float(lat), float(lon), float(alt))
            velocity = Velocity(*(float(x) for x in truth.vel_ned_mps))
        else:
            position, velocity = Position(*cache.geodetic), Velocity(*cache.vel_ned_mps)  # type: ignore[misc]
        cache.connected = True
        cache.store_armed(truth.armed)
        cache.store_flight_mode(Named(truth.mode))
        cache.store_landed_state(Named(_landed_state(truth)))
        cache.store_in_air(truth.in_air)
        cache.store_health(Health())
        cache.store_position(position)
        cache.store_velocity(velocity)
        cache.store_heading(Heading(0.0))
        cache.changed.set()


def _landed_state(v: FakeVehicle) -> str:
    if not v.in_air:
        return "ON_GROUND"
    return {"TAKEOFF": "TAKING_OFF", "LAND": "LANDING"}.get(v.mode, "IN_AIR")


def _step(v: FakeVehicle, now: float, dt: float) -> None:
    """Advance one vehicle by ``dt`` seconds: PX4's modes, reduced to what the station can notice."""
    if v.mode == "OFFBOARD" and now - v.setpoint_s > OFFBOARD_LOSS_S:
        v.mode = "HOLD"  # PX4's offboard-loss failsafe
    wanted = np.zeros(3)
    height_m = v.home_ned_m[2] - v.pos_ned_m[2]
    if not v.in_air:
        v.vel_ned_mps = np.zeros(3)
        return
    if v.mode == "OFFBOARD" and v.setpoint is not None:
        wanted = np.array(v.setpoint[:3])
    elif v.mode == "TAKEOFF":
        if height_m >= v.takeoff_alt_m:
            v.mode = "HOLD"
        else:
            wanted = np.array([0.0, 0.0, -CLIMB_MPS])
    elif v.mode == "RETURN_TO_LAUNCH":
        to_home = v.home_ned_m[:2] - v.pos_ned_m[:2]
        distance_m = float(np.hypot(*to_home))
        if distance_m < 0.3:
            v.mode = "LAND"
        else:
            wanted[:2] = to_home / distance_m * min(RTL_MPS, distance_m / dt)
    elif v.mode == "LAND":
        wanted = np.array([0.0, 0.0, DESCENT_MPS])
    v.vel_ned_mps = v.vel_ned_mps + (wanted - v.vel_ned_mps) * min(1.0, dt / VELOCITY_TAU_S)
    v.pos_ned_m = v.pos_ned_m + v.vel_ned_mps * dt
    if v.pos_ned_m[2] >= v.home_ned_m[2] and v.mode in ("LAND", "RETURN_TO_LAUNCH"):  # touched down
        v.pos_ned_m[2] = v.home_ned_m[2]
        v.vel_ned_mps = np.zeros(3)
        v.in_air, v.armed = False, False
