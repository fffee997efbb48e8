"""Flight-test harness: a real Station (real MAVSDK client) against a sim_stub swarm in a child process on free
loopback ports, with a recorder that samples the emulator's ground truth next to the station's snapshot.

The emulator runs in its own process, as the vehicles do in the field: in this one it would share the
interpreter's lock with the station's control loop (its physics, telemetry and truth log are Python), and a loaded
machine then starves the loop into the stall watchdog (0.25 s, seen in CI) for a reason no field station has.
Truth is read over the emulator's control channel, off the event loop."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np

from groundstation.core.limits import separation_m
from groundstation.engine.state import StationSnapshot
from groundstation.engine.station import Station
from groundstation.headless import with_gcs_ports
from groundstation.link.mavsdk_fleet import MavsdkFleetLink
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from groundstation.mission.schema import Mission
from sim_stub import FaultSpec, SwarmConfig, SwarmProcess, VehicleTruth, free_port_blocks

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SAMPLE_S = 0.1
# "At rest" for a PX4 multicopter: hovering in HOLD, PX4 SITL's true speed was p50 0.27, p95 0.67 m/s (its EKF
# velocity error, steps.csv before offboard); the PX4-faithful emulator reproduces that wander.
HOVER_SPEED_MPS = 0.7


@dataclass(frozen=True)
class Sample:
    """One moment: the station's snapshot and the emulator's truth (fleet order), taken together."""

    wall_s: float
    snap: StationSnapshot
    truth: list[VehicleTruth]

    @property
    def pos_ne_m(self) -> np.ndarray:
        return np.array([t.pos_ned_m[:2] for t in self.truth])

    @property
    def flying(self) -> np.ndarray:
        return np.array([not t.landed and t.altitude_m > 1.0 for t in self.truth])

    def formation_error_m(self) -> float | None:
        """Largest horizontal truth-to-slot distance of the vehicles flying in the formation (those the station
        has a slot error for: not landing, held or dropped); None out of formation flight."""
        in_formation = np.array([v.slot_error_m is not None for v in self.snap.vehicles])
        if not self.snap.formation_active or len(self.snap.slots_ned_m) != len(self.truth) or not in_formation.any():
            return None
        return float(np.linalg.norm(self.pos_ne_m - np.array(self.snap.slots_ned_m), axis=1)[in_formation].max())


@dataclass
class Flight:
    """Station + swarm + recorder. Use ``async with Flight(mission) as f:``."""

    mission: Mission
    faults: list[FaultSpec] = field(default_factory=list)
    log_path: Path | None = None
    truth_log: Path | None = None  # the emulator's own truth log (JSON lines, 100 Hz), read by ``truth_log_rows``
    seed: int | None = None  # the emulator's (estimate errors, packet loss, jitter); None: a fresh one
    samples: list[Sample] = field(default_factory=list)

    async def __aenter__(self) -> Self:
        n = len(self.mission.fleet)
        gcs, veh = free_port_blocks(n)
        layout = (
            [tuple(p) for p in self.mission.sim.start_offsets_ne_m]
            if self.mission.sim.start_offsets_ne_m
            else None
        )
        self.swarm = SwarmProcess(
            SwarmConfig(
                count=n,
                gcs_base_port=gcs,
                vehicle_base_port=veh,
                layout_ne_m=layout,
                faults=list(self.faults),
                truth_log=str(self.truth_log) if self.truth_log else None,
                truth_log_hz=100.0,
                seed=self.seed,
            )
        )
        self.mission = with_gcs_ports(self.mission, gcs)
        self.station = Station(flight_plan(self.mission), log_path=self.log_path, link_factory=MavsdkFleetLink)
        try:
            await self.station.__aenter__()
            await self.station.connect()
        except BaseException:
            await self.station.__aexit__(None, None, None)
            self.swarm.stop()
            raise
        self._recorder = asyncio.create_task(self._record())
        self._closed = False
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.close_station(*exc)
        finally:
            self.swarm.stop()

    async def close_station(self, *exc: object) -> None:
        """Stop recording and close the station (the swarm flies on, e.g. for another ground station)."""
        if self._closed:
            return
        self._closed = True
        self._recorder.cancel()
        await asyncio.gather(self._recorder, return_exceptions=True)
        await self.station.__aexit__(*(exc or (None, None, None)))

    async def _record(self) -> None:
        while True:
            snap = self.station.snapshot()
            truth = await self.truth()
            self.samples.append(Sample(time.monotonic(), snap, truth))
            await asyncio.sleep(SAMPLE_S)

    async def truth(self) -> list[VehicleTruth]:
        """The emulator's truth now (fleet order), read off the event loop."""
        return await asyncio.to_thread(self.swarm.truth)

    def truth_log_rows(self) -> list[VehicleTruth]:
        """Every row of the emulator's truth log (after the flight: the log is closed with the swarm)."""
        assert self.truth_log is not None, "Flight(truth_log=...) not given"
        lines = self.truth_log.read_text(encoding="utf-8").splitlines()
        return [VehicleTruth.from_dict(json.loads(line)) for line in lines]

    async def wait_step(self, text: str, timeout_s: float = 60.0) -> None:
        """Until the mission's current step text contains ``text``."""
        deadline = time.monotonic() + timeout_s
        while text not in self.station.snapshot().mission_step:
            assert time.monotonic() < deadline, (
                f"step {text!r} not reached; at {self.station.snapshot().mission_step!r}"
            )
            await asyncio.sleep(0.05)

    async def wait_truth(self, predicate, what: str, timeout_s: float = 10.0) -> list[VehicleTruth]:
        deadline = time.monotonic() + timeout_s
        while True:
            truth = await self.truth()
            if predicate(truth):
                return truth
            assert time.monotonic() < deadline, f"{what} not seen in {timeout_s} s; truth: {truth}"
            await asyncio.sleep(0.05)

    # -- judgments on truth ------------------------------------------------------------------------------

    def min_pair_distance_m(self) -> float:
        """Smallest separation between two flying vehicles over the recorded flight: horizontal, unless the pair is
        the minimum separation apart in altitude (``core.limits.separation_m``, as the lockstep judges it)."""
        best = np.inf
        for s in self.samples:
            pos = np.array([t.pos_ned_m for t in s.truth])[s.flying]
            if len(pos) >= 2:
                i, j = np.triu_indices(len(pos), 1)
                d = separation_m(pos[i] - pos[j], self.mission.limits.min_separation_m)
                best = min(best, float(d.min()))
        return best

    def min_obstacle_clearance_m(self) -> float:
        """Smallest distance from a flying vehicle to an obstacle's collision radius (negative = inside)."""
        best = np.inf
        for s in self.samples:
            for o in s.snap.obstacles:
                d = (
                    np.linalg.norm(s.pos_ne_m[s.flying] - [o.north_m, o.east_m], axis=1)
                    - o.collision_radius_m
                )
                if d.size:
                    best = min(best, float(d.min()))
        return best


def mission(name: str) -> Mission:
    return load_mission(MISSIONS / name)
