"""The engine: fleet link + fixed-rate formation loop + mission runner + failsafes, all tasks owned here.

Built from a :class:`~groundstation.mission.plan.FlightPlan` (the face converts the mission once) and a link
factory. Callers (CLI, station process, tests) only call the commands below and read :meth:`Station.snapshot`; no
control logic lives in them. Every command either succeeds or raises :class:`CommandRefused`, and emits an :class:`Event` either way.

Each tick (:meth:`Station._tick`, synchronous, never awaits a vehicle) is a thin shell around the pure
:class:`~groundstation.engine.tick.ControlTick`: it reads one snapshot of the cached telemetry, calls the tick
(link failsafes; while flying in formation the guidance step and the station failsafes), sends its NED velocity
setpoints with the link's nowait send, and applies its failsafe actions (events, formation membership, vehicle
commands as owned tasks).
A watchdog thread stops everyone if the ticks stop (see :mod:`groundstation.engine.loop`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Self

import numpy as np

from groundstation.core.limits import landing_waves, px4_land_point_ne
from groundstation.engine.collector import CollectorHold
from groundstation.engine.commands import Command, Situation, availability, link_lost
from groundstation.engine.failsafe import FailsafeAction, FailsafeKind, FailsafeMonitor
from groundstation.engine.flightlog import FlightLogWriter
from groundstation.engine.guidance import OTHER_RADIUS_M, Guidance
from groundstation.engine.link_delay import DRAIN_S, LinkDelayMonitor, probe_until
from groundstation.engine.loop import FixedRateLoop, Tick, Watchdog
from groundstation.engine.response_monitor import ResponseMonitor
from groundstation.engine.runner import LANDED_TIMEOUT_S, MissionRunner
from groundstation.engine.snapshots import Scene, TickFrame, build_snapshot, max_finite
from groundstation.engine.state import RUNNING, Event, MissionResult, StationSnapshot
from groundstation.engine.tick import ControlTick, TickInput, fleet_rows, membership_after
from groundstation.errors import CommandRefused, FormationError, GroundStationError, LinkError
from groundstation.link.types import (
    ActionFailed,
    Failure,
    FleetLink,
    LinkFactory,
    VehicleLinkSpec,
    VehicleTelemetry,
)
from groundstation.mission.plan import (
    TAKEOFF_REACHED_M,
    FlightPlan,
    layers_problem,
    start_problem,
    takeoff_clearance_m,
    takeoff_layer_m,
    takeoff_layers,
    vertical_clearance_m,
)

__all__ = ["Command", "MissionResult", "Station"]

EVENT_HISTORY = 200
WATCHDOG_TICKS = 4  # the loop may miss this many periods before the watchdog stops everyone
WATCHDOG_MIN_S = 0.2
TAKEOFF_TIMEOUT_S = 30.0
MIN_TAKEOFF_M = 1.0  # PX4's lowest take-off altitude above home
MIN_POSITION_RATE_HZ = 20.0  # position stream requested from each vehicle, at least (more for faster loops)
NO_ANSWER_RETRIES = 2
PRIME_S = 0.5  # setpoints stream this long before the switch to offboard
START_TOLERANCE_M = 0.2  # measured start positions may fall this short of the required pair distance
RETURN_SPEED_MPS = 2.0  # a mission's rtl flies the formation back at this speed (at most limits.max_speed_mps)
DELAY_PROBES = 10  # at most this many timed parameter reads per link before a formation flight; the fastest counts
DELAY_PROBE_GAP_S = 1.0  # between two of them (MAVSDK resends a request its answer is late for)
# (a probe whose packet was lost comes back only with MAVSDK's resend, 0.5 s later: at 10 % loss each way all 10 of
# a link's probes are lost with p = 0.19^10 < 1e-7, at 20 % with 0.36^10 = 4e-5, at 40 % with 1 %: then formation
# flight is refused. With 6, a Monte Carlo trial at 10 % loss (seed 1, trial 444) lost all 6 of one link's probes:
# refused. A link that is slow for real costs the 10 probes, ~15 s, before the refusal)
# A link's one-way delay (half its fastest round trip) may exceed the mission's vehicle.latency_s (which the
# control law and the safety filter's prediction are designed for) by this much; beyond it formation flight is
# refused. 100 ms of emulated latency each way measures ~0.10-0.12 s; 300 ms with 100 ms jitter >= 0.2 s.
# In formation flight the same bound is watched (engine.link_delay): a link beyond it takes its vehicle out.
DELAY_ALLOWANCE_S = 0.15


class Station:
    """The engine: fleet link + fixed-rate formation loop + mission runner + failsafes; all tasks owned by it."""

    def __init__(
        self,
        plan: FlightPlan,
        *,
        clock: Callable[[], float] = time.monotonic,
        log_path: Path | None = None,
        on_event: Callable[[Event], None] | None = None,
        link_factory: LinkFactory,  # MavsdkFleetLink, LockstepLink or a test's fake (see link.types)
        watchdog: bool = True,  # False: no watchdog thread (lockstep, where the loop's clock is virtual)
    ) -> None:
        self.plan = plan
        self._link_factory, self._watchdog_thread = link_factory, watchdog
        self._clock = clock
        self._log_path = log_path
        self._on_event = on_event
        self._ids: list[int] = list(plan.system_ids)
        self._leaders: set[int] = {self._ids[i] for i in plan.leader_indices}
        self._specs = [VehicleLinkSpec(v.system_id, v.connection) for v in plan.fleet]
        self._events: collections.deque[Event] = collections.deque(maxlen=EVENT_HISTORY)
        self._link: FleetLink | None = None
        self._log: FlightLogWriter | None = None
        self._connected = False
        self._guidance = Guidance(plan)
        self._failsafe = FailsafeMonitor(plan, self._ids, self._leaders)
        self._loop = FixedRateLoop(self._tick, rate_hz=plan.rate_hz, clock=clock)
        timeout = max(WATCHDOG_MIN_S, WATCHDOG_TICKS * self._loop.period_s)
        self._watchdog = Watchdog(
            lambda: self._loop.last_tick_end_s, self._on_stall, timeout_s=timeout, clock=clock
        )
        self._watchdog.enabled = False
        self._collector = CollectorHold()  # held exactly while the watchdog is enabled (see _guard_loop)
        self._tasks: set[asyncio.Task[Any]] = set()
        self._formation_active = False
        self._formation_off_reason = "the formation stopped"
        self._streaming: set[int] = set()  # vehicles the loop sends formation setpoints to
        self._landing: set[int] = set()  # vehicles sent out of the formation to land (waves, failsafe)
        self._homes_ne_m = np.full((len(self._ids), 2), np.nan)  # where each took off last (common NE), for rtl
        self.link_delay_s: dict[int, float] = {}  # one-way delay of each link, measured before formation flight
        self._delays = LinkDelayMonitor(self._ids, max(MIN_POSITION_RATE_HZ, plan.rate_hz))  # and during it
        self._probes: set[asyncio.Task[Any]] = set()  # the link delay probes (of this and earlier flights)
        self._probes_stop = asyncio.Event()
        self._left: dict[int, str] = {}  # vehicles that left the formation during the mission run, and why
        # (end of the last tick before the stall, clock() when the watchdog stopped everyone), until reported
        self._stall_pending: tuple[float, float] | None = None
        self._runner = MissionRunner(self, plan)
        response = ResponseMonitor(self._ids, self._guidance.vehicle_model, self._loop.period_s)
        self._control = ControlTick(plan, self._ids, self._guidance, self._failsafe, response,
                                    allowed_delay_s=plan.vehicle.latency_s + DELAY_ALLOWANCE_S)
        self._telemetry: Mapping[int, VehicleTelemetry] = {}
        self._frame = self._control.idle_frame(self._clock())
        self._snapshot_of: TickFrame | None = None
        self._snapshot: StationSnapshot | None = None

    # -- lifecycle -----------------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        signing = {} if self.plan.signing_key is None else {"signing_key": self.plan.signing_key}
        self._link = self._link_factory(
            self._specs, origin=self.plan.origin, clock=self._clock, on_event=self._record,
            telemetry_rate_hz=max(MIN_POSITION_RATE_HZ, self.plan.rate_hz), **signing,
        )
        await self._link.__aenter__()
        if self._log_path is not None:
            self._log = FlightLogWriter(self._log_path)
            self._log.header(
                mission=self.plan.name,
                fleet=self._ids,
                obstacles=self._guidance.obstacles,
                geofence_ned_m=self.plan.fence_polygon_ne,
                geofence_radius_m=self.plan.fence_radius_m,
                min_separation_m=self.plan.limits.min_separation_m,
            )
        self._spawn(self._loop.run(), "control loop")
        if self._watchdog_thread:
            self._watchdog.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        """Stop the mission, bring vehicles in offboard into HOLD, stop the loop, close the link and the log."""
        try:
            await self._runner.cancel()
            if self._connected:
                await self._stop_streaming_into_hold("station closing")
        finally:
            self._guard_loop(False)
            self._watchdog.close()
            self._loop.stop()
            self._probes_stop.set()
            if self._probes:  # before the link closes: a MAVSDK call waiting then never returns
                await asyncio.wait(self._probes, timeout=DRAIN_S)
            for task in list(self._tasks):
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            if self._link is not None:
                await self._link.__aexit__(None, None, None)
            if self._log is not None:
                self._log.close()

    def _spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        """Start an owned task; its failure becomes an error Event, never a silent loss."""
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)

        def done(t: asyncio.Task[Any]) -> None:
            self._tasks.discard(t)
            if not t.cancelled() and t.exception() is not None:
                self._emit("info", f"{what} failed: {t.exception()}", level="error")

        task.add_done_callback(done)
        return task

    # -- read side -----------------------------------------------------------------------------------------

    @property
    def system_ids(self) -> list[int]:
        return list(self._ids)

    @property
    def guidance(self) -> Guidance:
        """The guidance in use (reference, mission time); the mission runner restarts it."""
        return self._guidance

    @property
    def link(self) -> FleetLink:
        if self._link is None:
            raise GroundStationError("station not entered (use `async with Station(...)`)")
        return self._link

    def snapshot(self) -> StationSnapshot:
        """Immutable picture of the whole station as of the last tick (built once per tick, on demand)."""
        frame = self._frame
        if self._snapshot_of is not frame:
            self._snapshot, self._snapshot_of = build_snapshot(frame, self._scene()), frame
        return replace(self._snapshot, events=tuple(self._events), loop=self._loop.statistics(),
                       mission_step=self._runner.step_text, mission_state=self._runner.state)  # fmt: skip

    @property
    def formation_judgement(self) -> tuple[bool, float]:
        """(settled, reference speed m/s) of the last tick: cheap, for recorders judging the formation error."""
        return self._frame.formation_settled, self._frame.reference_speed_mps

    def slot_errors_m(self) -> np.ndarray | None:
        """(N,) the last tick's slot errors as the station believes them (its estimates), None out of formation."""
        return self._frame.slot_error_m

    def _scene(self) -> Scene:
        g, p = self._guidance, self.plan
        return Scene(tuple(self._ids), frozenset(self._leaders), g.path_ne_tuple(), g.obstacles,
                     p.fence_polygon_ne, p.fence_radius_m, p.altitude_reference == "home")  # fmt: skip

    def reset_statistics(self) -> None:
        """Start a fresh window for the loop figures in :meth:`snapshot` (benchmarks, after take-off)."""
        self._loop.reset_statistics()

    def check(self, command: Command | str, system_id: int | None = None) -> str | None:
        """None when ``command`` applies now (for ``system_id``, None: the fleet), else the reason it does not."""
        return availability(command, system_id, self._situation())

    def _situation(self) -> Situation:
        """What availability depends on, now: the link's freshest telemetry (a command may have just changed it)."""
        fresh = self.link.all_telemetry() if self._connected else {}
        now = self._clock()
        lost = frozenset(i for i, t in fresh.items() if link_lost(self._failsafe.classify(t, now)))
        return Situation(tuple(self._ids), self._connected, fresh, lost, self._formation_active, self._runner.state,
                         self._start_problem)  # fmt: skip

    # -- commands ------------------------------------------------------------------------------------------

    async def connect(self, timeout_s: float = 15.0) -> None:
        self._refuse_unless(Command.CONNECT, None)
        try:
            await self.link.connect(timeout_s=timeout_s)
        except LinkError as exc:
            self._emit("link", str(exc), level="error")
            raise CommandRefused(str(exc), command=Command.CONNECT) from exc
        self._connected = True
        self._telemetry = self.link.all_telemetry()
        self._guidance.set_origin(self.link.origin)
        self._emit("command", f"connected to {len(self._ids)} vehicles")

    async def arm(self, system_id: int | None = None) -> None:
        """Arm one vehicle or (None) all of them, concurrently (each from HOLD, see ``_arm_from_hold``)."""
        await self._each(Command.ARM, system_id, self._arm_from_hold)

    async def _arm_from_hold(self, system_id: int) -> None:
        """Arm from HOLD: PX4 may be left in any mode (OFFBOARD after an offboard flight's landing, where arming
        is denied without setpoints; TAKEOFF or LAND, which would act at once), so select HOLD first and see it in
        telemetry, then arm."""
        if self.link.telemetry(system_id).flight_mode != "HOLD":
            await self.link.hold(system_id)
        await self.link.arm(system_id)

    async def takeoff(self, system_id: int | None = None, altitude_m: float | None = None) -> None:
        """Take off to ``altitude_m`` (default: the mission altitude, above ``mission.altitude_reference``) and
        return once there: each vehicle's height above its own home, which is what PX4's take-off flies. Vehicles
        too close together for one altitude go up in layers (``mission.plan.takeoff_layers``), the highest
        first, each layer once the one above is up; the formation brings them down (``Guidance.layer_up_m``)."""
        self._refuse_unless(Command.TAKEOFF, system_id)
        altitude = self.plan.altitude_m if altitude_m is None else altitude_m
        limits = self.plan.limits
        layers = takeoff_layers(self._positions()[:, :2], limits, START_TOLERANCE_M)
        layer_m = takeoff_layer_m(limits)
        layer_of = {sid: int(layers[self._ids.index(sid)]) for sid in self._targets(system_id)}
        problem = layers_problem(np.array(list(layer_of.values())), altitude, limits)
        if problem is not None:
            self._refuse(Command.TAKEOFF, system_id, problem)
        crossing = self._climb_crossing({sid: altitude + layer_m * layer - self._ground_up_m(sid)
                                         for sid, layer in layer_of.items()})  # fmt: skip
        if crossing is not None:
            self._refuse(Command.TAKEOFF, system_id, crossing)
        for sid, layer in layer_of.items():
            self._guidance.layer_up_m[self._ids.index(sid)] = layer_m * layer
        waves = sorted(set(layer_of.values()), reverse=True)

        async def one(sid: int) -> None:
            target_m = altitude + layer_m * layer_of[sid] - self._ground_up_m(sid)  # above this vehicle's home
            if target_m < MIN_TAKEOFF_M:
                raise CommandRefused(
                    f"take-off altitude {altitude:g} m above {self._reference_name()} is only {target_m:.1f} m "
                    f"above this vehicle's home (PX4 needs {MIN_TAKEOFF_M:g} m)", system_id=sid, command=Command.TAKEOFF)
            on_ground = self.link.telemetry(sid).pos_ned_m
            self._homes_ne_m[self._ids.index(sid)] = np.nan if on_ground is None else on_ground[:2]
            if layer_of[sid] != waves[0]:  # it waited armed on the ground, and PX4 disarms after
                await self._disarm_if_armed(sid)  # COM_DISARM_PRFLT (10 s): arm it again, then take off at once
                await self._arm_from_hold(sid)
            await self.link.takeoff(sid, target_m)
            await self.link.wait_until(
                lambda t: t.in_air and t.flight_mode != "TAKEOFF" and t.height_m is not None
                and t.height_m >= target_m - TAKEOFF_REACHED_M,
                sid,
                TAKEOFF_TIMEOUT_S,
                f"reach {target_m:.3g} m above its home and hold",
            )

        if len(waves) > 1:
            heights = ", then ".join(f"{_plural_ids([i for i, n in layer_of.items() if n == k])} to "
                                     f"{altitude + k * layer_m:g} m" for k in waves)  # fmt: skip
            self._emit("command", f"take-off in {len(waves)} layers {layer_m:g} m apart (homes closer than "
                       f"{takeoff_clearance_m(limits):g} m): {heights}")  # fmt: skip
        for layer in waves:
            ids = None if len(waves) == 1 else [sid for sid, n in layer_of.items() if n == layer]
            await self._each(Command.TAKEOFF, system_id, one, checked=True, ids=ids,
                             done=f"at {altitude + layer * layer_m:g} m above {self._reference_name()}")

    def _climb_crossing(self, targets_m: dict[int, float]) -> str | None:
        """Why a take-off of these vehicles (system id -> take-off height above its home, m) would climb one of
        them past a vehicle already in the air beside it -- horizontally closer than the take-off clearance and
        below its take-off altitude + ``vertical_clearance_m`` -- or None. A fleet's take-off puts such vehicles
        in layers itself (the highest first); one vehicle after another can be taken off in that order only."""
        pos = self._positions()
        limits = self.plan.limits
        others = np.array([sid not in targets_m for sid in self._ids])
        for sid, target_m in targets_m.items():
            k = self._ids.index(sid)
            top_up_m = -pos[k, 2] + target_m  # its take-off altitude, common frame (m up)
            near = self._airborne_beside(k, others & (-pos[:, 2] < top_up_m + vertical_clearance_m(limits)))
            if near:
                return (f"vehicle {sid} would climb past {_plural_ids(near)}, in the air closer than "
                        f"{takeoff_clearance_m(limits):g} m and below its take-off altitude: take off the fleet "
                        f"together (in layers), or land {'them' if len(near) > 1 else 'it'} first")  # fmt: skip
        return None

    def _reference_name(self) -> str:
        return "their homes" if self.plan.altitude_reference == "home" else "the origin"

    def _ground_up_m(self, system_id: int) -> float:
        """Height of a vehicle's home above the altitude reference: 0 for ``home``, else its ground's altitude
        above the shared origin (common frame), from the altitude it measured on the ground."""
        t = self.link.telemetry(system_id)
        if self.plan.altitude_reference == "home" or t.pos_ned_m is None or t.height_m is None:
            return 0.0
        return -float(t.pos_ned_m[2]) - t.height_m

    async def start_formation(self) -> None:
        """Stream formation setpoints, then switch every vehicle to OFFBOARD (confirmed from telemetry)."""
        self._refuse_unless(Command.FORMATION_START, None)
        await self._start_formation(mission=False)

    async def _start_formation(self, *, mission: bool) -> None:
        await self._check_link_delays()
        self._guidance.begin(self._positions(), self._velocities(), mission=mission)
        self._failsafe.reset()
        self._streaming, self._landing = set(self._ids), set()
        self._formation_active = True
        self._guard_loop(True)
        self._delays.reset()
        self._probes_stop = stop = asyncio.Event()
        self._probes = {t for t in self._probes if not t.done()}
        self._probes.add(self._spawn(probe_until(stop, self._ids, self.link.round_trip_s, self._delays),
                                     "link delay probes"))  # fmt: skip
        try:
            await asyncio.wait_for(self._wait_streaming(), timeout=2.0 + PRIME_S)
            await self._each(Command.FORMATION_START, None, self.link.start_offboard, checked=True,
                             done=f"flying in {self._guidance.formation_name} formation")  # fmt: skip
        except (CommandRefused, TimeoutError) as exc:
            await self._stop_streaming_into_hold("formation not started")
            if isinstance(exc, TimeoutError):
                self._refuse(Command.FORMATION_START, None, "MAVSDK accepted no setpoint within 2 s")
            raise

    async def _check_link_delays(self) -> None:
        """Measure every link's delay; refuse formation flight on a link slower than the mission's model allows
        (its safety prediction would be late). A link that answers no probe is left to the link failsafes."""
        allowed = self.plan.vehicle.latency_s + DELAY_ALLOWANCE_S

        async def fastest_s(sid: int) -> float:
            """The fastest of up to DELAY_PROBES round trips, DELAY_PROBE_GAP_S apart (so that no late answer to
            an earlier probe ends a later one); loss only makes a probe slower, so one fast answer ends it."""
            best = float("inf")
            for k in range(DELAY_PROBES):
                if k:
                    await asyncio.sleep(DELAY_PROBE_GAP_S)
                with contextlib.suppress(CommandRefused):
                    best = min(best, await self.link.round_trip_s(sid))
                if 0.5 * best <= allowed:
                    break
            return best

        trips = await asyncio.gather(*(fastest_s(i) for i in self._ids))
        delays = {i: 0.5 * r for i, r in zip(self._ids, trips, strict=True) if np.isfinite(r)}
        self.link_delay_s = dict(delays)
        slow = {i: d for i, d in sorted(delays.items()) if d > allowed}
        if slow:
            sid, delay = next(iter(slow.items()))
            self._refuse(Command.FORMATION_START, None, (
                f"vehicle {sid}'s link delay is {delay:.2f} s one way (half the fastest of "
                f"{DELAY_PROBES} timed parameter reads), more than vehicle.latency_s {self.plan.vehicle.latency_s:g} s "
                f"+ {DELAY_ALLOWANCE_S:g} s the safety prediction allows: formation flight refused (fix the link, or "
                f"set vehicle.latency_s to the measured delay)"))  # fmt: skip
        shown = ", ".join(f"{i}: {d * 1e3:.0f} ms" for i, d in sorted(delays.items()))
        self._emit("link", f"link delays (one way) {shown}", level="info")

    async def _wait_streaming(self) -> None:
        """Until MAVSDK has accepted a formation setpoint for every vehicle, then PRIME_S more of streaming:
        PX4 only switches to offboard with setpoints arriving (lost or delayed packets must not leave it none)."""
        while not all(self.link.setpoint_age_s(i) < 0.5 for i in self._ids):
            await asyncio.sleep(0.01)
        await asyncio.sleep(PRIME_S)

    async def stop_formation(self) -> None:
        """Stop streaming setpoints; every vehicle goes to HOLD where it is."""
        self._refuse_unless(Command.FORMATION_STOP, None)
        await self._runner.cancel("operator stopped the formation")
        await self._stop_streaming_into_hold("operator stopped the formation")

    async def set_formation(
        self, shape: str, spacing_m: float | None = None, heading_deg: float | None = None
    ) -> None:
        """Switch shape (square, triangle, line); in flight the slots move smoothly over the transition time."""
        self._refuse_unless(Command.SET_FORMATION, None)
        try:
            self._guidance.set_formation(shape, spacing_m, heading_deg)
        except FormationError as exc:
            self._refuse(Command.SET_FORMATION, None, str(exc))
        g = self._guidance
        self._emit(
            "formation", f"formation -> {g.formation_name}, {g.spacing_m:g} m, heading {g.heading_deg:g} deg"
        )

    async def hold(self, system_id: int | None = None) -> None:
        await self._leave_formation(Command.HOLD, system_id, self.link.hold)

    async def land(self, system_id: int | None = None) -> None:
        """Land. The whole fleet while the formation flies: as a mission's ``land`` (it ends a running mission),
        from the formation's slots in waves (:meth:`mission_land`), returning once all are down. A fleet not in
        formation: PX4's LAND where each one is, but by take-off layer, the lowest first (:meth:`_land_layers`).
        One vehicle: PX4's LAND where it is."""
        if system_id is None and self._formation_active:
            await self._fleet_lands(Command.LAND, rtl=False)
            return
        if system_id is None:
            await self._land_layers(Command.LAND)
        else:
            self._refuse_layer_crossing(Command.LAND, system_id)
        await self._leave_formation(Command.LAND, system_id, self.link.land)

    async def rtl(self, system_id: int | None = None) -> None:
        """Return to launch. The whole fleet while the formation flies: as a mission's ``rtl`` (it ends a running
        mission), the formation flies back and lands in waves, and this returns once all are down. One vehicle,
        or a fleet not in formation: PX4's RTL (every vehicle straight to its own home at RTL_RETURN_ALT) -- except
        for a fleet still in its take-off layers over its homes, which lands layer by layer (:meth:`_land_layers`):
        PX4's RTL would climb both layers to one altitude, vehicles too close for it side by side."""
        if system_id is None and self._formation_active:
            await self._fleet_lands(Command.RTL, rtl=True)
            return
        if system_id is None and await self._land_layers(Command.RTL):
            await self._leave_formation(Command.LAND, None, self.link.land)
            return
        if system_id is not None:
            self._refuse_layer_crossing(Command.RTL, system_id)
        await self._leave_formation(Command.RTL, system_id, self.link.return_to_launch)

    def _refuse_layer_crossing(self, command: Command, system_id: int) -> None:
        """Refuse one vehicle's ``land`` (``rtl``) that would take it down (or up to PX4's return altitude and
        down) through another take-off layer beside a vehicle in the air there, horizontally closer than the
        take-off clearance: it would pass it without the altitude that kept them apart. (The fleet's land and rtl
        take the layers in turn; kill stays available.)"""
        if not self.link.telemetry(system_id).in_air:
            return
        k = self._ids.index(system_id)
        up_m = self._guidance.layer_up_m
        near = self._airborne_beside(k, up_m < up_m[k] if command is Command.LAND else up_m != up_m[k])
        if near:
            where = "below it" if command is Command.LAND else "that its climb and descent pass"
            self._refuse(command, system_id, f"it would pass {_plural_ids(near)}, in the air in a take-off layer "
                         f"{where}, closer than {takeoff_clearance_m(self.plan.limits):g} m: land "
                         f"{'them' if len(near) > 1 else 'it'} first, or the fleet (layer by layer)")  # fmt: skip

    def _airborne_beside(self, k: int, among: np.ndarray) -> list[int]:
        """System ids of the vehicles in the air, of those ``among`` (N,) bool selects, horizontally closer to
        vehicle ``k`` (fleet index) than the take-off clearance (common NE frame, as measured)."""
        tel = self.link.all_telemetry()
        pos = self._positions()
        gaps_m = np.linalg.norm(pos[:, :2] - pos[k, :2], axis=1)  # NaN (unknown) compares False
        return [sid for j, sid in enumerate(self._ids)
                if j != k and among[j] and tel[sid].in_air and gaps_m[j] < takeoff_clearance_m(self.plan.limits)]

    async def _land_layers(self, command: Command) -> bool:
        """A fleet not in formation with vehicles in the air in more than one take-off layer (``Guidance.
        layer_up_m``: the formation had not yet brought them down): all but the top layer land, the lowest first,
        each once the one below is on the ground -- the take-off in reverse, so that no vehicle descends beside
        one still in the air below it (from a row 1.6 m apart, landing all at once came as close as 0.45 m by
        truth in 6 of 12 lockstep seeds). The caller lands the rest. For ``rtl`` only when every vehicle in the
        air is within the take-off clearance (``mission.plan.takeoff_clearance_m``) of where it took off: over its
        home, so landing is PX4's RTL without the climb. False when nothing was done."""
        self._refuse_unless(command, None)
        tel = self.link.all_telemetry()
        air = [k for k, sid in enumerate(self._ids) if tel[sid].in_air and tel[sid].pos_ned_m is not None]
        up_m = self._guidance.layer_up_m
        layers = sorted({float(up_m[k]) for k in air})
        if len(layers) < 2:
            return False
        if command is Command.RTL:
            away = np.linalg.norm(self._positions()[air, :2] - self._homes_ne_m[air], axis=1)
            if not bool((away <= takeoff_clearance_m(self.plan.limits)).all()):
                return False
        groups = [[self._ids[k] for k in air if up_m[k] == layer] for layer in layers]
        self._emit("command", f"{command}: vehicles in {len(groups)} take-off layers land one layer after the "
                   "other, the lowest first: " + ", then ".join(_plural_ids(g) for g in groups))  # fmt: skip
        for group in groups[:-1]:
            await self._land_wave(group, LANDED_TIMEOUT_S)
        return True

    async def _fleet_lands(self, command: Command, *, rtl: bool) -> None:
        """The operator's fleet-wide land or rtl while the formation flies: the mission (if any) ends, then the
        formation lands as a mission's step would."""
        self._refuse_unless(command, None)
        await self._runner.cancel(f"operator {command}: the formation {'returns and ' if rtl else ''}lands")
        await self.mission_land(rtl=rtl, timeout_s=LANDED_TIMEOUT_S)

    async def kill(self, system_id: int | None = None) -> None:
        """Disarm at once, even in the air (the TUI asks twice)."""
        await self._leave_formation(Command.KILL, system_id, self.link.kill)

    async def run_mission(self) -> None:
        """Run the mission's steps as an owned background task; progress in :meth:`snapshot`."""
        self._refuse_unless(Command.MISSION_RUN, None)
        self._left.clear()
        self._runner.start(self._spawn)
        self._emit("mission", f"mission {self.plan.name!r} started")

    async def pause_mission(self) -> None:
        self._refuse_unless(Command.MISSION_PAUSE, None)
        self._runner.pause()
        self._emit("mission", "mission paused: formation holds its place")

    async def resume_mission(self) -> None:
        self._refuse_unless(Command.MISSION_RESUME, None)
        self._runner.resume()
        self._emit("mission", "mission resumed")

    async def abort_mission(self) -> None:
        """Stop the mission; every vehicle holds."""
        self._refuse_unless(Command.MISSION_ABORT, None)
        await self._runner.cancel("aborted by operator")
        await self._stop_streaming_into_hold("mission aborted")
        await self._hold_all(reason="mission aborted")
        self._emit("mission", "mission aborted: all vehicles in hold", level="warning")

    async def wait_mission(self) -> MissionResult:
        """Wait for the mission to end; how it ended, with the separation and formation error seen."""
        await self._runner.wait()
        return self.mission_result()

    # -- command helpers -----------------------------------------------------------------------------------

    def _targets(self, system_id: int | None) -> list[int]:
        return list(self._ids) if system_id is None else [system_id]

    def _refuse(self, command: str, system_id: int | None, reason: str) -> None:
        who = f"vehicle {system_id}: " if system_id is not None else ""
        self._emit("refused", f"{who}{command} refused: {reason}", system_id=system_id, level="warning")
        raise CommandRefused(reason, system_id=system_id, command=command)

    def _refuse_unless(self, command: Command, system_id: int | None) -> None:
        reason = self.check(command, system_id)
        if reason is not None:
            self._refuse(command, system_id, reason)

    async def _each(
        self,
        command: str,
        system_id: int | None,
        action: Callable[[int], Awaitable[None]],
        *,
        checked: bool = False,
        done: str = "",
        ids: list[int] | None = None,
    ) -> None:
        """Run ``action`` on the target vehicles (or ``ids``) concurrently; one Event per failure; raise on the
        first."""
        if not checked:
            self._refuse_unless(command, system_id)
        targets = self._targets(system_id) if ids is None else ids
        results = await self.link.for_all(lambda sid: _retry_unanswered(action, sid), targets)
        failures = {i: e for i, e in results.items() if e is not None}
        for sid, exc in failures.items():
            reason = exc.reason if isinstance(exc, CommandRefused) else str(exc)
            self._emit("refused", f"vehicle {sid}: {command} failed: {reason}", system_id=sid, level="error")
        if failures:
            reasons = {i: e.reason if isinstance(e, CommandRefused) else str(e) for i, e in sorted(failures.items())}
            sid = next(iter(reasons))
            text = reasons[sid] if len(reasons) == 1 else "; ".join(f"vehicle {i}: {r}" for i, r in reasons.items())
            raise CommandRefused(text, system_id=sid, command=command)
        who = _plural_ids(ids) if ids is not None else "all vehicles" if system_id is None else f"vehicle {system_id}"
        self._emit("command", f"{command}: {who} ok" + (f", {done}" if done else ""), system_id=system_id)

    async def _leave_formation(
        self, command: Command, system_id: int | None, action: Callable[[int], Awaitable[None]]
    ) -> None:
        """hold/land/rtl/kill: the vehicle leaves the formation first; a leader leaving stops everyone."""
        self._refuse_unless(command, system_id)
        if system_id is None or system_id in self._leaders:
            if self._formation_active:
                self._formation_off(f"operator {command}")
                await self._runner.cancel(f"operator {command}")
            if system_id is not None:
                await self._hold_all(
                    exclude=system_id, reason=f"leader {system_id} left the formation ({command})"
                )
        else:
            if system_id in self._streaming and self._runner.state in RUNNING:
                self._left.setdefault(system_id, f"vehicle {system_id} taken out of the formation by the operator "
                                                 f"({command})")  # fmt: skip
            self._streaming.discard(system_id)
        if system_id is None:  # "all": every vehicle that can hear (and for all but kill: is in the air)
            action = self._if_reachable(action, in_air=command is not Command.KILL)
        await self._each(command, system_id, action, checked=True)

    def _if_reachable(self, action: Callable[[int], Awaitable[None]], *, in_air: bool) -> Callable[[int], Awaitable[None]]:
        """``action`` on a vehicle in the air (or that may be); one without heartbeats gets it too (it may still
        hear: a downlink-only loss), and a failure there is named as such."""
        async def run(system_id: int) -> None:
            tel = self.link.telemetry(system_id)
            if in_air and not tel.in_air:
                return
            try:
                await action(system_id)
            except CommandRefused as exc:
                if tel.connected:
                    raise
                failure = exc.failure if isinstance(exc, ActionFailed) else Failure.REFUSED
                raise ActionFailed(f"not heard (no heartbeat): {exc.reason}", system_id=system_id,
                                   failure=failure) from exc

        return run

    async def _hold_all(self, *, exclude: int | None = None, reason: str) -> None:
        """Every vehicle in the air holds, except those on a safety action of their own (landing, returning)."""
        fresh = self.link.all_telemetry()
        own = [i for i in self._ids if fresh[i].in_air and self._failsafe.own_action(i, fresh[i])]
        ids = [i for i in self._ids if i != exclude and i not in own and fresh[i].in_air
               and fresh[i].flight_mode != "HOLD"]  # fmt: skip
        results = await self.link.for_all(self.link.hold, ids)
        bad = [i for i, e in results.items() if e is not None]
        self._emit("failsafe", f"{reason}: all vehicles hold" + (f" (hold failed on {bad})" if bad else "")
                   + (f"; {_plural_ids(own)} keep landing/returning" if own else ""), level="warning")  # fmt: skip

    async def _stop_streaming_into_hold(self, reason: str) -> None:
        """Formation off; every armed vehicle that is in OFFBOARD goes to HOLD (not one on its own safety action;
        not one disarmed on the ground, which PX4 shows in OFFBOARD again after landing). Never leaves stale
        setpoints."""
        streaming = self._formation_off(reason)
        fresh = self.link.all_telemetry()
        ids = [i for i in self._ids if (i in streaming or fresh[i].flight_mode == "OFFBOARD") and fresh[i].armed
               and not self._failsafe.own_action(i, fresh[i])]  # fmt: skip
        if not ids:
            return
        results = await self.link.for_all(self.link.stop_offboard, ids)
        bad = sorted(i for i, e in results.items() if e is not None)
        unheard = sorted(i for i, e in (await self.link.for_all(self.link.hold, bad)).items() if e is not None)
        held = [i for i in ids if i not in unheard]
        if held:
            self._emit("command", f"{reason}: {_plural_ids(held)} stopped into hold")
        if unheard:
            self._emit("command", f"{reason}: {_plural_ids(unheard)} did not confirm hold", level="warning")

    # -- the tick ------------------------------------------------------------------------------------------

    def _positions(self) -> np.ndarray:
        """(N, 3) common NED positions in slot order; NaN rows where unknown."""
        return fleet_rows(self._telemetry, self._ids, "pos_ned_m")

    def _velocities(self) -> np.ndarray:
        """(N, 3) NED velocities in slot order; NaN rows where unknown."""
        return fleet_rows(self._telemetry, self._ids, "vel_ned_mps")

    def _tick(self, tick: Tick) -> None:
        """The shell of :class:`ControlTick`: read the telemetry, run the tick, send its setpoints (nowait), record
        its events, apply its failsafe actions, keep its frame and log it."""
        now = self._clock()
        if self._connected:
            self._telemetry = self.link.all_telemetry()
        if self._stall_pending is not None:
            self._report_stall(now)
        self._delays.observe(now, self._telemetry)
        delays = ({i: d for i in self._ids if (d := self._delays.delay_s(i)) is not None}
                  if self._formation_active else {})  # fmt: skip
        out = self._control(TickInput(now, tick.period_s, tick.lateness_s, self._telemetry,
                                      frozenset(self._streaming), self._formation_active, self._runner.advancing,
                                      delays, self.link_delay_s, frozenset(self._landing)))  # fmt: skip
        for setpoint in out.setpoints:
            self.link.send_velocity_ned_nowait(setpoint.system_id, setpoint.vel_ned_mps, setpoint.yaw_deg)
        for event in out.events:
            self._emit(event.kind, event.text, system_id=event.system_id, level=event.level)
        for action in out.actions:
            self._apply_failsafe(action)
        self._frame = replace(out.frame, setpoint_age_s=tuple(
            self.link.setpoint_age_s(i) if i in self._streaming else None for i in self._ids))  # fmt: skip
        if self._log is not None:
            self._log.tick(now, **out.log)
        self._collector.collect_young()

    def _apply_failsafe(self, action: FailsafeAction) -> None:
        """Turn one failsafe decision into an Event, the formation membership it leaves (``membership_after``) and
        (owned, background) vehicle commands."""
        self._emit("failsafe", action.text, system_id=action.system_id, level=action.level)
        sid, kind = action.system_id, action.kind
        if sid is not None and kind is not FailsafeKind.NOTE and sid in self._streaming and self._runner.state in RUNNING:
            self._left.setdefault(sid, action.text)
        streaming, flying = membership_after(action, frozenset(self._streaming), self._formation_active)
        if flying != self._formation_active:  # a fleet hold: no more setpoints from the next tick on
            self._formation_off(action.text)
            self._spawn(self._failsafe_hold_all(action.text), "hold all")
        self._streaming = set(streaming)
        if kind in (FailsafeKind.DROP, FailsafeKind.HOLD_VEHICLE) and sid is not None:  # its uplink may still work
            if not self._failsafe.own_action(sid, self._telemetry.get(sid)):
                self._spawn(self.link.hold(sid), f"hold vehicle {sid}")
        elif kind is FailsafeKind.LAND_VEHICLE and sid is not None:
            self._landing.add(sid)
            self._spawn(self.link.land(sid), f"land vehicle {sid}")

    def _formation_off(self, reason: str) -> set[int]:
        """No more formation setpoints from now on; returns who was streaming. ``reason`` ends a mission step."""
        if self._formation_active:
            self._formation_off_reason = reason
        self._formation_active = False
        self._guard_loop(False)
        self._probes_stop.set()  # the probes end by themselves (see link_delay.probe_until)
        streaming, self._streaming = self._streaming | set(), set()
        return streaming

    async def _failsafe_hold_all(self, reason: str) -> None:
        await self._runner.cancel(reason, state="failed")
        await self._stop_streaming_into_hold(reason)
        await self._hold_all(reason=reason)

    def _guard_loop(self, on: bool) -> None:
        """While formation setpoints stream: the stall watchdog watches the loop, and full garbage collections
        (which pause the whole process) wait (:mod:`~groundstation.engine.collector`)."""
        self._watchdog.enabled = on
        if on:
            self._collector.hold()
        else:
            self._collector.release()

    def _on_stall(self) -> None:
        """Watchdog thread: the loop stopped ticking. Zero velocity and HOLD from this thread; reported later."""
        fired_s = self._clock()
        last_tick_s = self._loop.last_tick_end_s
        self._stall_pending = (fired_s if last_tick_s is None else last_tick_s, fired_s)
        self.link.halt_from_thread(sorted(self._streaming))

    def _report_stall(self, now: float) -> None:
        """The stall as it was: from the end of the last tick before it to this tick (not from the watchdog)."""
        assert self._stall_pending is not None
        since, fired_s = self._stall_pending
        self._stall_pending = None
        text = (
            f"control loop stalled {now - since:.2f} s: all vehicles were commanded to hold "
            f"{fired_s - since:.2f} s into the stall"
        )
        if self._formation_active:
            self._formation_off(text)
            self._spawn(self._runner.cancel(text, state="failed"), "stop mission")
        self._emit("failsafe", text, level="error")

    # -- mission runner hooks ------------------------------------------------------------------------------

    def clock(self) -> float:
        return self._clock()

    def restart_mission_time(self) -> None:
        self._guidance.restart_mission()

    async def mission_takeoff(self, altitude_m: float | None) -> None:
        """Arm whoever is not armed, take off all (to ``altitude_m`` or the mission altitude)."""
        problem = self._start_problem()
        if problem is not None:  # before anything arms
            self._refuse(Command.TAKEOFF, None, problem)
        if any(not t.armed for t in self.link.all_telemetry().values()):
            try:
                await self._each(Command.ARM, None, self._arm_if_needed, checked=True)
            except CommandRefused:  # nobody takes off alone: disarm whoever did arm, then report the refusal
                await self.link.for_all(self._disarm_if_armed, self._ids)
                raise
        await self.takeoff(None, altitude_m)

    def _start_problem(self) -> str | None:
        """Why the vehicles' real positions forbid a take-off (too close together, inside an obstacle), or None
        (``START_TOLERANCE_M`` for GPS scatter at rest: a row laid out at exactly the planned distance flies)."""
        return start_problem(self.plan, self._positions()[:, :2], self._guidance.obstacles_core,
                             tolerance_m=START_TOLERANCE_M)

    async def _disarm_if_armed(self, system_id: int) -> None:
        tel = self.link.telemetry(system_id)
        if tel.armed and not tel.in_air:
            await self.link.disarm(system_id)

    async def _arm_if_needed(self, system_id: int) -> None:
        if not self.link.telemetry(system_id).armed:
            await self._arm_from_hold(system_id)

    async def ensure_formation(self) -> None:
        """Reference steps need the formation flying: start it on the mission reference if it is not."""
        if not self._formation_active:
            reason = self.check(Command.FORMATION_START)
            if reason is not None:
                raise CommandRefused(reason, command=Command.FORMATION_START)
            await self._start_formation(mission=True)

    async def wait_settled(self, index: int, state: Callable[[], str]) -> None:
        """Until every streaming vehicle is within ``limits.settle_error_m`` of its slot (truth of the last tick),
        or ``limits.settle_timeout_s`` has passed (an event says the next step starts anyway). Mission time is
        frozen meanwhile (the caller is between reference steps); a pause restarts the timeout. A step that
        starts in motion (chained gotos) is not held."""
        if self._guidance.starts_at_rest(index):
            await self._until_settled(state, "the next step starts anyway")

    async def _until_settled(self, state: Callable[[], str], otherwise: str) -> None:
        """:meth:`wait_settled`'s wait; ``otherwise``: what the timeout's event says happens."""
        limits = self.plan.limits
        started_s = self._clock()
        deadline_s = started_s + limits.settle_timeout_s
        while True:
            error_m = self._settle_error_m()
            if error_m is not None and error_m <= limits.settle_error_m:
                waited_s = self._clock() - started_s
                if waited_s >= 1.0:
                    self._emit("mission", f"formation settled ({error_m:.2f} m) after {waited_s:.1f} s")
                return
            if not self._formation_active and state() in RUNNING:
                raise GroundStationError(self._formation_off_reason)
            if state() == "paused":
                deadline_s = self._clock() + limits.settle_timeout_s
            elif self._clock() >= deadline_s:
                shown = "unknown" if error_m is None else f"{error_m:.2f} m"
                self._emit("mission", f"formation not settled within {limits.settle_timeout_s:g} s (error "
                           f"{shown} > {limits.settle_error_m:g} m): {otherwise}", level="warning")  # fmt: skip
                return
            await asyncio.sleep(self._loop.period_s)

    def _settle_error_m(self) -> float | None:
        """Largest error of the vehicles flying in the formation at the last tick: horizontal, to its slot, or
        vertical, to the formation's altitude (a vehicle in or coming down from its take-off layer, a climb to
        the mission altitude); None: none known."""
        errors = self._frame.slot_error_m
        if errors is None:
            return None
        active = np.array([i in self._streaming for i in self._ids])
        if not active.any():
            return None
        height_m = np.abs(self._positions()[:, 2] - self._guidance.formation_down_m())
        return max_finite(np.concatenate((errors[active], height_m[active])))

    async def wait_reference_step(self, index: int, state: Callable[[], str]) -> None:
        """Until mission time passes the end of step ``index`` (mission time runs only while not paused)."""
        while not self._guidance.step_done(index):
            if not self._formation_active and state() in ("running", "paused"):
                raise GroundStationError(self._formation_off_reason)
            await asyncio.sleep(self._loop.period_s)

    async def mission_land(self, *, rtl: bool, timeout_s: float) -> None:
        """Land everyone (``rtl``: the formation returns first, :meth:`_return_in_formation`) and wait until all
        are on the ground and disarmed.

        A landing is PX4's AUTO.LAND, which the safety filter cannot steer: PX4 holds a land point (where the
        command found the vehicle, moved on by its braking distance) on its estimate while it descends, and the
        truth strays from it (estimate error, a slow velocity loop: p95 1.2 m per vehicle over 20 Monte Carlo trials), so two
        neighbours 2.9 m apart came 0.98 m apart (trial 232). So a formation lands from its slots (settled, as
        before a goto), and only vehicles whose predicted land points are ``limits.min_separation_m +
        limits.estimate_margin_m + 2 limits.land_drift_m`` apart descend together: closer ones land in waves
        (``core.limits.landing_waves``), each once the one before is on the ground and the formation has settled
        again, while the others keep flying the formation under the safety filter, which avoids the landing
        vehicles as moving bodies. Waves rather
        than spreading the formation first (a change the mission did not plan, needing room it may not have) or
        descending in offboard (PX4 still lands the last metre on its own): no airspace is needed, the filter
        keeps watching whoever waits, and only the pairs that need it cost time (one descent per extra wave)."""
        if rtl and self._formation_active:  # back over the launch point in formation, then landed as above
            await self._return_in_formation()
            rtl = False
        while not rtl and self._formation_active:  # each wave from a settled formation
            await self._until_settled(lambda: self._runner.state, "landing anyway")
            waves = self._landing_waves()
            if len(waves) < 2:
                break
            await self._land_wave(waves[0], timeout_s)
        await self._leave_formation(Command.RTL if rtl else Command.LAND, None,
                                    self.link.return_to_launch if rtl else self.link.land)  # fmt: skip
        await self._each("landed", None, lambda sid: self.link.wait_until(
            lambda t: not t.armed and not t.in_air, sid, timeout_s, "landed and disarmed"), checked=True)  # fmt: skip

    async def _return_in_formation(self) -> None:
        """An ``rtl`` while the formation flies (a mission's, the operator's): the formation in force flies back to
        the launch point (the centroid of where this station took its vehicles off; else where the mission's first
        formation assembles) at ``RETURN_SPEED_MPS``, under the safety filter; :meth:`mission_land` then lands it
        there in waves, on its slots, not on each vehicle's own home. PX4's RTL would climb every vehicle to RTL_RETURN_ALT (60 m)
        and fly each straight to its home at that one altitude: the paths cross (the demo ending in ``rtl`` came
        0.09-1.36 m apart by truth in 8 of 8 lockstep seeds) and the vehicles descend at homes closer than the
        landing clearance together."""
        homes = self._homes_ne_m[np.isfinite(self._homes_ne_m).all(axis=1)]
        centre = homes.mean(axis=0) if len(homes) else self._guidance.mission_start_centre_ne_m
        speed = min(RETURN_SPEED_MPS, self.plan.limits.max_speed_mps)
        try:
            self._guidance.return_to(centre, speed)
        except FormationError as exc:
            raise GroundStationError(f"the formation cannot return to the launch point: {exc}") from exc
        self._emit("mission", f"returning in formation to the launch point ({centre[0]:.1f}, {centre[1]:.1f}) m "
                              f"north/east at {speed:g} m/s, then landing there")  # fmt: skip
        while not self._guidance.reference_done():
            if not self._formation_active:
                raise GroundStationError(self._formation_off_reason)
            await asyncio.sleep(self._loop.period_s)

    def _landing_clearance_m(self) -> float:
        limits = self.plan.limits
        return limits.min_separation_m + limits.estimate_margin_m + 2.0 * limits.land_drift_m

    def _landing_zone_m(self) -> float:
        """How far the safety filter keeps a vehicle in the formation from a landing one's land point (its body:
        ``OTHER_RADIUS_M`` + ``land_drift_m``, plus the minimum separation and the estimate margin)."""
        limits = self.plan.limits
        return OTHER_RADIUS_M + limits.land_drift_m + limits.min_separation_m + limits.estimate_margin_m

    def _landing_waves(self) -> list[list[int]]:
        """The vehicles flying in the formation in landing waves by PX4's land points (their estimated positions
        moved on by the braking distance, ``core.limits.px4_land_point_ne``); the last wave also takes everyone
        else in the air."""
        tel = self.link.all_telemetry()
        ids = [i for i in self._ids if i in self._streaming]
        points = np.array([px4_land_point_ne(tel[i].pos_ned_m, tel[i].vel_ned_mps) for i in ids]).reshape(-1, 2)
        waves = [[ids[k] for k in wave] for wave in landing_waves(points, self._landing_clearance_m(),
                                                                 self._landing_zone_m())]  # fmt: skip
        if len(waves) > 1:
            self._emit("mission", f"landing in {len(waves)} waves ({'; '.join(_plural_ids(w) for w in waves)}): "
                                  f"land points closer than {self._landing_clearance_m():g} m do not descend "
                                  "together")  # fmt: skip
        return waves

    async def _land_wave(self, wave: list[int], timeout_s: float) -> None:
        """``wave`` lands (leaving the formation, if one flies: the filter avoids the landing ones) and the others
        go on as they are until the wave is on the ground."""
        self._landing.update(wave)
        self._streaming.difference_update(wave)
        await self._each(Command.LAND, None, self.link.land, checked=True, ids=wave)
        await self._each("landed", None, lambda sid: self.link.wait_until(
            lambda t: not t.in_air, sid, timeout_s, "landed"), checked=True, ids=wave)  # fmt: skip

    async def mission_failed(self, reason: str) -> None:
        """The mission could not go on: whoever is in the air holds."""
        self._emit("mission", f"mission failed: {reason}", level="error")
        if self._formation_active:
            await self._stop_streaming_into_hold("mission failed")

    def left_formation(self) -> dict[int, str]:
        """Vehicles that left the formation during the mission run (failsafe, PX4, pilot), and why."""
        return dict(self._left)

    async def wait_landed(self, timeout_s: float) -> None:
        """Until every vehicle that can hear is on the ground (CommandRefused naming those that are not)."""
        ids = [i for i, t in self.link.all_telemetry().items() if t.connected]
        results = await self.link.for_all(lambda sid: self.link.wait_until(
            lambda t: not t.in_air, sid, timeout_s, "landed"), ids)  # fmt: skip
        bad = sorted(i for i, e in results.items() if e is not None)
        if bad:
            self._refuse("landed", None, f"{_plural_ids(bad)} not on the ground within {timeout_s:g} s")
        self._emit("command", "landed: every vehicle that can hear is on the ground")

    async def secure_fleet(self) -> str:
        """After a mission that did not finish: every vehicle in the air holds (not one landing or returning on
        its own), then after ``limits.land_after_failure_s`` (null: never) all land, waited for. Returns the
        fleet's final state in words."""
        air = [i for i, t in self.link.all_telemetry().items() if t.in_air]
        if not air:
            return "every vehicle on the ground"
        if self._formation_active:
            await self._stop_streaming_into_hold("mission ended")
        await self._hold_all(reason="mission ended early")
        after_s = self.plan.limits.land_after_failure_s
        if after_s is None:
            return f"{_plural_ids(air)} holding in the air (limits.land_after_failure_s: null)"
        self._emit("failsafe", f"{_plural_ids(air)} in the air: landing in {after_s:g} s "
                               "(limits.land_after_failure_s)", level="warning")  # fmt: skip
        await asyncio.sleep(after_s)
        try:
            await self.land()
            await self.wait_landed(LANDED_TIMEOUT_S)
        except CommandRefused as exc:
            return f"landing failed: {exc.reason}"
        return f"{_plural_ids(air)} landed after the failure"

    def mission_result(self) -> MissionResult:
        return replace(self._runner.result(), min_separation_m=self._failsafe.min_separation_seen_m,
                       max_formation_error_m=self._control.max_formation_error_m)  # fmt: skip

    # -- events and snapshots ------------------------------------------------------------------------------

    def note(self, kind: str, text: str, *, level: str = "info") -> None:
        """Record an event from outside the engine (the station process's operator watch)."""
        self._emit(kind, text, level=level)

    def _emit(self, kind: str, text: str, *, system_id: int | None = None, level: str = "info") -> None:
        self._record(Event(self._clock(), kind, text, system_id=system_id, level=level))

    def _record(self, event: Event) -> None:
        self._events.append(event)
        if self._log is not None:
            self._log.event(event)
        if self._on_event is not None:
            with contextlib.suppress(Exception):
                self._on_event(event)


async def _retry_unanswered(action: Callable[[int], Awaitable[None]], system_id: int) -> None:
    """``action(system_id)``, tried again when the vehicle never answered (lost packets; MAVSDK gave up after
    its own 4 sends): every station command is idempotent. Refusals and other errors are not retried."""
    for attempt in range(NO_ANSWER_RETRIES + 1):
        try:
            return await action(system_id)
        except ActionFailed as exc:
            if exc.failure is not Failure.NO_ANSWER or attempt == NO_ANSWER_RETRIES:
                raise


def _plural_ids(ids: Iterable[int]) -> str:
    ids = sorted(ids)
    return f"vehicle{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))}"

