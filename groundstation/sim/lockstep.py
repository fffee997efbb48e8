"""Lockstep simulation: the real :class:`~groundstation.engine.station.Station` closed around the emulator's plant, in
virtual time, in one process, deterministic for a seed.

This module is the one place in ``groundstation`` that imports ``sim_stub`` (tests/test_architecture.py): like
``fly --sim`` (which starts the emulator as a subprocess), it closes the station's loop around the emulator's
vehicle model -- a :class:`sim_stub.SwarmEngine` with its PX4 commander/navigator state machine, physics,
reported estimate and link faults -- but without sockets or threads:

- a :class:`~groundstation.sim.virtual_loop.VirtualTimeLoop` runs everything; its clock is the station's clock
  and the emulator's, and jumps to the next scheduled callback whenever nothing is ready, so a minute of flight
  takes as long as its computation;
- the emulator's UDP endpoints (``SwarmEngine.open``) and the station's
  :class:`~groundstation.sim.lockstep_link.LockstepLink` (the FleetLink protocol over MAVSDK's wire behaviour) meet on
  the loop's in-memory network, so every command, ACK, STATUSTEXT, parameter and setpoint is a real MAVLink frame
  and the emulator's own packet loss / latency faults apply (seeded by the emulator's RNG);
- the physics advance with ``SwarmEngine.tick`` at a fixed step (``physics_hz``, 50 Hz) in a virtual-time
  callback, and the truth is sampled after the ticks (every tick, at most TRUTH_HZ) for the judged figures.

API: :func:`run_lockstep` (a whole mission, judged: :class:`LockstepResult`), :func:`fly_lockstep` (the same on a
running VirtualTimeLoop), :class:`Lockstep` (station + plant + recorder, to drive step by step in
``run_virtual``), :class:`LockstepFault` (emulator faults at the start, at a time or after a mission step).

The station code is unchanged (``Station(link_factory=LockstepLink, watchdog=False)``: the watchdog thread is
left out, since a virtual-time loop can neither stall nor run late).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from groundstation.core.frames import GeodeticOrigin, geodetic_to_ned
from groundstation.core.limits import separation_m
from groundstation.engine.state import Event, MissionResult
from groundstation.engine.station import Station
from groundstation.errors import GroundStationError
from groundstation.headless import with_gcs_ports
from groundstation.mission.convert import flight_plan
from groundstation.mission.schema import Mission
from groundstation.sim.lockstep_link import LockstepLink
from groundstation.sim.virtual_loop import VirtualTimeLoop, run_virtual
from sim_stub import PX4_HOME, FaultSpec, Geodetic, SwarmConfig, SwarmEngine, VehicleTruth

PHYSICS_HZ = 50.0  # SwarmEngine.tick step (the demo's truth figures agree with 100 Hz to ~1 cm: see the tests)
GCS_BASE_PORT, VEHICLE_BASE_PORT = 14540, 14580  # virtual addresses: PX4 SITL's convention, never in use
TRUTH_HZ = 25.0  # truth sampled every physics tick, at most this often (closest approaches: within ~1 cm)
SAMPLE_HZ = 10.0  # the station's slots sampled this often for the formation error (the flight tests: 10 Hz)
MOVING_MPS = 1.9  # a settled sample counts as "moving" when the reference flies at least this fast
FLYING_ABOVE_M = 1.0  # truth: a vehicle is flying when not landed and above this height
CONNECT_TIMEOUT_S = 15.0
RESPONSES = ("fast", "px4")


@dataclass(frozen=True)
class LockstepFault:
    """A fault injected into the emulator (``sim_stub.FAULTS``: link_down, packet_loss, refuse_arming, ...).

    Applied at the start (neither ``at_s`` nor ``step``), at virtual time ``at_s`` (seconds from the start), or
    ``after_s`` seconds after the mission step whose text contains ``step`` (e.g. ``"goto"``) begins."""

    system_id: int  # 0 = every vehicle
    fault: str
    params: Mapping[str, float | str] = field(default_factory=dict)
    at_s: float | None = None
    step: str | None = None
    after_s: float = 0.0


@dataclass(frozen=True)
class LockstepResult:
    """The mission's result and the emulator's truth-judged figures of one lockstep run (horizontal metres)."""

    mission: MissionResult
    seed: int
    # closest two flying vehicles, truth at TRUTH_HZ (inf: never two flying): horizontal distance, or the altitude
    # difference where that is larger and at least the minimum separation (core.limits.separation_m)
    min_separation_m: float
    min_landing_separation_m: float  # the same while at least one of the two is in AUTO.LAND (inf: never)
    min_obstacle_clearance_m: float  # closest flying vehicle to a collision radius (negative = inside; inf: none)
    max_formation_error_m: float | None  # largest truth-to-slot distance while flying in formation
    settled_formation_error_m: float | None  # the same, only while the station reports the formation settled
    settled_formation_p95_m: float | None  # 95th percentile of the settled samples
    landed_disarmed: bool  # every vehicle on the ground and disarmed at the end
    simulated_s: float  # virtual seconds from the start (connect) to the end (mission + settle_after_s)
    wall_s: float  # the whole run (set-up, connect, mission, settle, judging)
    cpu_s: float  # this process's CPU time for it (wall_s minus what other processes took)
    physics_hz: float
    events: tuple[Event, ...] = ()
    final_truth: tuple[VehicleTruth, ...] = ()
    truth_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) truth samples (TRUTH_HZ)
    truth_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))  # (T, n, 3) station frame
    formation_error_by_step: Mapping[str, float] = field(default_factory=dict)  # settled maximum per step
    settled_moving_p95_m: float | None = None  # settled samples with the reference moving (>= 1.9 m/s)
    settled_hover_p95_m: float | None = None  # settled samples with the reference at rest
    believed_hover_p95_m: float | None = None  # the same samples as the station believed them (its estimates)

    @property
    def ok(self) -> bool:
        return self.mission.ok

    @property
    def speedup(self) -> float:
        """Simulated seconds per wall second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else math.inf

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (``groundstation simulate --vehicles ... --json``)."""

        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else round(float(x), 4)

        return {**dataclasses.asdict(self.mission), "seed": self.seed, "physics_hz": self.physics_hz,
                "truth_min_separation_m": num(self.min_separation_m),
                "truth_min_obstacle_clearance_m": num(self.min_obstacle_clearance_m),
                "truth_max_formation_error_m": num(self.max_formation_error_m),
                "truth_settled_formation_error_m": num(self.settled_formation_error_m),
                "truth_settled_formation_p95_m": num(self.settled_formation_p95_m),
                "landed_disarmed": self.landed_disarmed, "simulated_s": round(self.simulated_s, 3),
                "wall_s": round(self.wall_s, 3), "cpu_s": round(self.cpu_s, 3),
                "speedup": round(self.speedup, 1)}  # fmt: skip


def format_summary(s: Mapping[str, Any]) -> str:
    """A few human lines from :meth:`LockstepResult.summary`."""

    def metres(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f} m"

    lines = [
        f"mission {s['state']}: {s['reason']} (steps {s['steps_done']}/{s['steps_total']}, seed {s['seed']})",
        (f"  truth: min separation {metres(s['truth_min_separation_m'])}, obstacle clearance "
         f"{metres(s['truth_min_obstacle_clearance_m'])}, formation error max "
         f"{metres(s['truth_max_formation_error_m'])} / settled {metres(s['truth_settled_formation_error_m'])} "
         f"(p95 {metres(s['truth_settled_formation_p95_m'])})"),
        f"  end: {'all landed and disarmed' if s['landed_disarmed'] else 'NOT all landed and disarmed'}",
        (f"  {s['simulated_s']:.1f} s simulated in {s['wall_s']:.2f} s ({s['speedup']:.0f}x real time; "
         f"{s['cpu_s']:.2f} s CPU), physics {s['physics_hz']:g} Hz"),
    ]
    return "\n".join(lines)


class _Engine(SwarmEngine):
    """The emulator engine on the loop's virtual clock (``now_s``), never run with its own real-time task."""

    def __init__(self, config: SwarmConfig, clock: Callable[[], float]) -> None:
        self._virtual_clock = clock  # before SwarmEngine.__init__, which reads now_s()
        super().__init__(config)

    def now_s(self) -> float:
        return self._virtual_clock()


def swarm_config(mission: Mission, *, seed: int, layout_ne_m: Sequence[tuple[float, float]] | None = None,
                 response: str | Sequence[str] | Mapping[int, str] | None = None, physics_hz: float = PHYSICS_HZ,
                 params: Mapping[str, float] | None = None, faults: Sequence[FaultSpec] = (),
                 ground_alt_m: Sequence[float] | None = None) -> SwarmConfig:
    """The emulator for ``mission``'s fleet as ``fly --sim`` starts it (home, layout, system ids), on the virtual
    PX4 SITL ports; ``response`` selects the vehicles' velocity response profile (``SwarmConfig.response``);
    ``ground_alt_m`` each vehicle's ground altitude above the first home (``SwarmConfig.ground_alt_m``)."""
    ids = [v.system_id for v in mission.fleet]
    if ids != list(range(ids[0], ids[0] + len(ids))):
        raise GroundStationError(f"lockstep needs consecutive system ids in the fleet, got {ids}")
    sim = mission.sim
    home = (Geodetic(sim.home.lat_deg, sim.home.lon_deg, sim.home.alt_m) if sim.home is not None else
            Geodetic(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
            if mission.origin is not None else PX4_HOME)  # fmt: skip
    if layout_ne_m is None and sim.start_offsets_ne_m:
        layout_ne_m = sim.start_offsets_ne_m
    extra: dict[str, Any] = {}
    if response is not None:
        value = _response_value(response, ids)
        wanted = {value} if isinstance(value, str) else set(value.values())
        unknown = sorted(wanted - set(RESPONSES))
        if unknown:
            raise GroundStationError(f"unknown vehicle response {unknown[0]!r} (expected one of {', '.join(RESPONSES)})")
        extra["response"] = value
    return SwarmConfig(
        count=len(ids), gcs_base_port=GCS_BASE_PORT, vehicle_base_port=VEHICLE_BASE_PORT,
        system_id_offset=ids[0] - 1, home=home,
        layout_ne_m=None if layout_ne_m is None else [(float(n), float(e)) for n, e in layout_ne_m],
        line_spacing_m=sim.start_spacing_m, physics_hz=physics_hz, params=dict(params or {}),
        faults=list(faults), seed=seed, ground_alt_m=None if ground_alt_m is None else list(ground_alt_m),
        **extra)  # fmt: skip


def _response_value(wanted: str | Sequence[str] | Mapping[int, str], ids: list[int]) -> str | dict[int, str]:
    """``SwarmConfig.response``: one name for every vehicle, or {system id: name} (from a mapping or a sequence in
    fleet order)."""
    if isinstance(wanted, str):
        return wanted
    per_id = dict(wanted) if isinstance(wanted, Mapping) else dict(zip(ids, wanted, strict=False))
    if not isinstance(wanted, Mapping) and len(per_id) != len(ids):
        raise GroundStationError(f"{len(wanted)} vehicle responses for {len(ids)} vehicles")
    names = set(per_id.values())
    return names.pop() if len(names) == 1 and set(per_id) == set(ids) else per_id


class Lockstep:
    """Station + emulator plant + truth recorder on the running :class:`VirtualTimeLoop`.

    ``async with Lockstep(mission, seed=1) as ls:`` then drive ``ls.station`` as any caller does (``connect``,
    ``run_mission``, ...); ``ls.engine`` is the emulator (``inject``, ``set_param``, ``truth``)."""

    def __init__(
        self,
        mission: Mission,
        *,
        seed: int,
        layout_ne_m: Sequence[tuple[float, float]] | None = None,
        response: str | Sequence[str] | Mapping[int, str] | None = None,
        faults: Sequence[LockstepFault | FaultSpec] = (),
        packet_loss_pct: float | Mapping[int, float] = 0.0,
        latency_ms: float | Mapping[int, float] = 0.0,
        physics_hz: float = PHYSICS_HZ,
        params: Mapping[str, float] | None = None,
        vehicle_params: Mapping[int, Mapping[str, float]] | None = None,
        ground_alt_m: Sequence[float] | None = None,
    ) -> None:
        if physics_hz < mission.rate_hz:
            raise GroundStationError(f"physics at {physics_hz:g} Hz is slower than the station loop")
        self.seed = seed
        self.physics_hz = float(physics_hz)
        # the lockstep wire never leaves the process: no signing (the relay's signing is tested on the real link)
        self.mission = with_gcs_ports(mission, GCS_BASE_PORT).model_copy(update={"signing": None})
        start: list[FaultSpec] = []
        self._timed: list[LockstepFault] = []
        for fault in faults:
            if isinstance(fault, FaultSpec):
                start.append(fault)
            elif fault.at_s is None and fault.step is None:
                start.append(FaultSpec(fault.system_id, fault.fault, dict(fault.params)))
            else:
                self._timed.append(fault)
        for sid, pct in _per_link(packet_loss_pct).items():
            start.append(FaultSpec(sid, "packet_loss", {"up_pct": pct, "down_pct": pct}))
        for sid, ms in _per_link(latency_ms).items():
            start.append(FaultSpec(sid, "latency", {"latency_ms": ms}))
        self.config = swarm_config(self.mission, seed=seed, layout_ne_m=layout_ne_m, response=response,
                                   physics_hz=physics_hz, params=params, faults=start,
                                   ground_alt_m=ground_alt_m)  # fmt: skip
        self._vehicle_params = vehicle_params or {}
        self.events: list[Event] = []
        self._t: list[float] = []
        self._truth: list[list[VehicleTruth]] = []  # every physics tick, at most TRUTH_HZ
        # station samples while the formation flies (the guidance stepped since the previous sample): (virtual
        # time, mission time or None outside the mission's reference, slots (n, 2), index of the truth sample)
        # (t, mission time, slots, truth index, settled, reference speed, step text, believed error, in formation)
        self._samples: list[tuple[float, float | None, np.ndarray, int, bool, float, str, float | None, np.ndarray]] = []
        self._last_guidance: object = None
        self._failed: asyncio.Future[None] | None = None
        self._physics: asyncio.TimerHandle | None = None
        self._handles: list[asyncio.TimerHandle] = []
        self._step_faults: list[LockstepFault] = []

    @property
    def loop(self) -> VirtualTimeLoop:
        return self._loop

    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        if not isinstance(loop, VirtualTimeLoop):
            raise GroundStationError("Lockstep runs on a VirtualTimeLoop (use run_lockstep or run_virtual)")
        self._loop = loop
        self._t0 = loop.time()
        self._failed = loop.create_future()
        self.engine = _Engine(self.config, loop.time)
        for sid, values in self._vehicle_params.items():
            for name, value in values.items():
                self.engine.set_param(sid, name, value)
        await self.engine.open()
        self.station = Station(flight_plan(self.mission), clock=loop.time, on_event=self.events.append,
                               link_factory=LockstepLink, watchdog=False)  # fmt: skip
        self._dt = 1.0 / self.physics_hz
        self._truth_every = max(1, int(self.physics_hz / TRUTH_HZ + 1e-9))
        self._k = 0
        self._physics_tick()
        try:
            await self.station.__aenter__()
        except BaseException:
            self._stop_callbacks()
            self.engine.close()
            raise
        self._sample_period = 1.0 / SAMPLE_HZ
        self._last_guidance = self.station.guidance.sample
        # half a station period off its ticks: a sample never coincides with a tick
        self._handles.append(loop.call_at(loop.time() + 0.5 / self.mission.rate_hz, self._sample_station))
        for fault in self._timed:
            if fault.at_s is not None:
                self._handles.append(loop.call_at(self._t0 + fault.at_s, self._inject, fault))
            else:
                self._step_faults.append(fault)
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.station.__aexit__(*exc)
        finally:
            self._stop_callbacks()
            self.engine.close()

    def _stop_callbacks(self) -> None:
        for handle in [*self._handles, self._physics]:
            if handle is not None:
                handle.cancel()
        self._handles.clear()
        self._physics = None

    @property
    def failed(self) -> asyncio.Future[None]:
        """Done (with the exception) when the plant or the recorder raised: the run cannot go on."""
        assert self._failed is not None
        return self._failed

    def now_s(self) -> float:
        """Virtual seconds since the start."""
        return self._loop.time() - self._t0

    def truth(self) -> list[VehicleTruth]:
        return self.engine.truth(self._loop.time())

    def inject(self, system_id: int, fault: str, **params: float | str) -> None:
        """Apply an emulator fault now (``SwarmEngine.inject``; 0 = every vehicle)."""
        ids = [v.system_id for v in self.engine.vehicles] if system_id == 0 else [system_id]
        for sid in ids:
            self.engine.inject(sid, fault, **params)

    # -- virtual-time callbacks ------------------------------------------------------------------------------

    def _fail(self, exc: BaseException) -> None:
        if self._failed is not None and not self._failed.done():
            self._failed.set_exception(exc)
        self._stop_callbacks()

    def _physics_tick(self) -> None:
        """One SwarmEngine.tick at the fixed step (the first at the start), truth sampled, next one scheduled."""
        try:
            now = self._t0 + self._k * self._dt
            if self._k:
                self.engine.tick(now, self._dt)
            if self._k % self._truth_every == 0:
                self._t.append(now - self._t0)
                self._truth.append(self.engine.truth(now))
            self._k += 1
            self._physics = self._loop.call_at(self._t0 + self._k * self._dt, self._physics_tick)
        except Exception as exc:  # noqa: BLE001 -- the run must end with it, not a logged callback error
            self._fail(exc)

    def _sample_station(self) -> None:
        """While the formation flies: the station's slots and mission time, for the formation error (truth vs
        slots); the mission step for step-triggered faults."""
        try:
            now = self._loop.time()
            guidance = self.station.guidance
            sample = guidance.sample
            if sample is not self._last_guidance:  # the guidance stepped since the last sample: in formation
                self._last_guidance = sample
                mission_s = guidance.time_s if guidance.in_mission else None
                slots = np.asarray(sample.slots_ne_m, dtype=float)
                settled, speed = self.station.formation_judgement
                errors = self.station.slot_errors_m()
                belief = float(np.nanmax(errors)) if errors is not None and np.isfinite(errors).any() else None
                in_formation = np.ones(len(slots), bool) if errors is None else np.isfinite(errors)
                self._samples.append((now - self._t0, mission_s, slots, len(self._t) - 1, settled, speed,
                                      sample.step_text, belief, in_formation))  # fmt: skip
            if self._step_faults:
                step = self.station.snapshot().mission_step
                for fault in [f for f in self._step_faults if f.step is not None and f.step in step]:
                    self._step_faults.remove(fault)
                    self._handles.append(self._loop.call_at(now + fault.after_s, self._inject, fault))
            self._handles = [h for h in self._handles if not h.cancelled() and h.when() > now]
            self._handles.append(self._loop.call_at(now + self._sample_period, self._sample_station))
        except Exception as exc:  # noqa: BLE001
            self._fail(exc)

    def _inject(self, fault: LockstepFault) -> None:
        try:
            self.inject(fault.system_id, fault.fault, **dict(fault.params))
        except Exception as exc:  # noqa: BLE001
            self._fail(exc)

    # -- judging on truth ------------------------------------------------------------------------------------

    def _frame_offset_m(self) -> np.ndarray:
        """(3,) the station's common-frame origin in the emulator's frame (truth minus this = station frame)."""
        origin = self.station.link.origin
        if origin is None:
            return np.zeros(3)
        home = self.config.home
        return np.asarray(geodetic_to_ned(origin.lat_deg, origin.lon_deg, origin.alt_m,
                                          GeodeticOrigin(home.lat_deg, home.lon_deg, home.alt_m)))  # fmt: skip

    def result(self, mission: MissionResult, wall_s: float, cpu_s: float = math.nan) -> LockstepResult:
        """The judged figures of everything recorded so far."""
        offset = self._frame_offset_m()
        t = np.array(self._t)
        n = len(self.mission.fleet)
        pos = np.array([[v.pos_ned_m for v in row] for row in self._truth]).reshape(len(t), n, 3) - offset
        flying = np.array([[not v.landed and v.altitude_m > FLYING_ABOVE_M for v in row]
                           for row in self._truth], dtype=bool).reshape(len(t), n)  # fmt: skip
        ne = pos[:, :, :2]
        iu = np.triu_indices(n, 1)
        # (T, pairs): horizontal, unless a pair is a minimum separation apart in altitude (take-off layers)
        gaps = separation_m(pos[:, iu[0]] - pos[:, iu[1]], self.mission.limits.min_separation_m)
        both = flying[:, iu[0]] & flying[:, iu[1]]
        min_sep = float(gaps[both].min()) if both.any() else math.inf
        landing = np.array([[v.mode == "AUTO.LAND" for v in row] for row in self._truth], dtype=bool).reshape(len(t), n)
        while_landing = both & (landing[:, iu[0]] | landing[:, iu[1]])
        min_landing_sep = float(gaps[while_landing].min()) if while_landing.any() else math.inf
        clearance = math.inf
        for o in self.station.guidance.obstacles:
            d = np.linalg.norm(ne - (o.north_m, o.east_m), axis=-1) - o.collision_radius_m
            if flying.any():
                clearance = min(clearance, float(d[flying].min()))
        errors, settled, by_step, moving, hover, believed = self._formation_errors(ne)
        end = self.engine.truth(self._loop.time())
        return LockstepResult(
            mission=mission, seed=self.seed, min_separation_m=min_sep, min_landing_separation_m=min_landing_sep,
            min_obstacle_clearance_m=clearance,
            max_formation_error_m=max(errors) if errors else None,
            settled_formation_error_m=max(settled) if settled else None,
            settled_formation_p95_m=float(np.percentile(settled, 95)) if settled else None,
            landed_disarmed=all(v.landed and not v.armed for v in end), simulated_s=float(t[-1]) if len(t) else 0.0,
            wall_s=wall_s, cpu_s=cpu_s, physics_hz=self.physics_hz, events=tuple(self.events), final_truth=tuple(end),
            truth_t_s=t, truth_pos_ned_m=pos, formation_error_by_step=by_step, settled_moving_p95_m=_p95(moving),
            settled_hover_p95_m=_p95(hover), believed_hover_p95_m=_p95(believed))  # fmt: skip

    def _formation_errors(self, ne: np.ndarray) -> tuple[list[float], list[float], dict[str, float], list[float],
                                                          list[float], list[float]]:  # fmt: skip
        """Truth-to-slot errors (max over the vehicles flying in the formation: not those landing, held or
        dropped, which the station has no slot for) while in formation: all samples; the settled ones (the station
        says the mission runs, its formation settled after the last change and nothing is being avoided); the
        settled maximum per mission step; the settled ones with the reference moving at >= MOVING_MPS and at rest;
        and the station's own belief (its estimates vs slots) in those at-rest samples."""
        errors: list[float] = []
        settled: list[float] = []
        by_step: dict[str, float] = {}
        moving: list[float] = []
        hover: list[float] = []
        believed: list[float] = []
        for _t, _mission_s, slots, k, is_settled, speed, step, belief, in_formation in self._samples:
            if slots.shape != ne[k].shape or not in_formation.any():
                continue
            err = float(np.linalg.norm(ne[k] - slots, axis=1)[in_formation].max())
            errors.append(err)
            if not is_settled:
                continue
            settled.append(err)
            by_step[step] = max(err, by_step.get(step, 0.0))
            if speed >= MOVING_MPS:
                moving.append(err)
            elif speed < 0.01:
                hover.append(err)
                if belief is not None:
                    believed.append(belief)
        return errors, settled, by_step, moving, hover, believed


def _p95(values: list[float]) -> float | None:
    return float(np.percentile(values, 95)) if values else None


def _per_link(value: float | Mapping[int, float]) -> dict[int, float]:
    """{system id (0 = every vehicle): value} of a link fault given for all or per vehicle; zeros left out."""
    items = value.items() if isinstance(value, Mapping) else [(0, value)]
    return {int(sid): float(v) for sid, v in items if v}


async def fly_lockstep(mission: Mission, *, seed: int, timeout_s: float = 900.0, settle_after_s: float = 2.0,
                       **options: Any) -> LockstepResult:
    """Connect, run the mission to its end (or ``timeout_s`` virtual seconds: aborted), simulate
    ``settle_after_s`` more, and judge; on the running VirtualTimeLoop. ``options``: :class:`Lockstep`'s."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    async with Lockstep(mission, seed=seed, **options) as ls:
        await _until_failed(ls, ls.station.connect(timeout_s=CONNECT_TIMEOUT_S))
        await ls.station.run_mission()
        waiter = asyncio.ensure_future(ls.station.wait_mission())
        done = await _until_failed(ls, asyncio.wait({waiter}, timeout=timeout_s))
        if waiter not in done[0]:
            await ls.station.abort_mission()
            await waiter
        result = waiter.result()
        await _until_failed(ls, asyncio.sleep(settle_after_s))
        return ls.result(result, time.perf_counter() - wall0, time.process_time() - cpu0)


async def _until_failed(ls: Lockstep, awaitable: Any) -> Any:
    """``awaitable``'s result, unless the plant failed first (its exception is raised)."""
    task = asyncio.ensure_future(awaitable)
    await asyncio.wait({task, ls.failed}, return_when=asyncio.FIRST_COMPLETED)
    if ls.failed.done():
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        ls.failed.result()
    return task.result()


def run_lockstep(
    mission: Mission,
    *,
    seed: int,
    layout_ne_m: Sequence[tuple[float, float]] | None = None,
    response: str | Sequence[str] | Mapping[int, str] | None = None,
    faults: Sequence[LockstepFault | FaultSpec] = (),
    packet_loss_pct: float | Mapping[int, float] = 0.0,
    latency_ms: float | Mapping[int, float] = 0.0,
    physics_hz: float = PHYSICS_HZ,
    params: Mapping[str, float] | None = None,
    vehicle_params: Mapping[int, Mapping[str, float]] | None = None,
    timeout_s: float = 900.0,
    settle_after_s: float = 2.0,
) -> LockstepResult:
    """Fly ``mission`` in lockstep on a fresh virtual-time loop and judge it on the emulator's truth.

    ``layout_ne_m``: start (north, east) of each vehicle (default: the mission's ``sim`` layout); ``response``:
    the vehicles' velocity response ("fast", "px4", or one per vehicle); ``faults``: emulator faults at the start
    or timed (:class:`LockstepFault`); ``packet_loss_pct`` / ``latency_ms``: on every link, or per system id
    (a mapping), both ways, drawn from the emulator's seeded RNG; ``physics_hz``: the SwarmEngine.tick rate;
    ``params`` / ``vehicle_params``: PX4 parameters for all / per system id; ``timeout_s``: virtual seconds the
    mission may take before it is aborted; ``settle_after_s``: simulated after the mission ends."""
    return run_virtual(fly_lockstep(
        mission, seed=seed, timeout_s=timeout_s, settle_after_s=settle_after_s, layout_ne_m=layout_ne_m,
        response=response, faults=faults, packet_loss_pct=packet_loss_pct, latency_ms=latency_ms,
        physics_hz=physics_hz, params=params, vehicle_params=vehicle_params))  # fmt: skip
