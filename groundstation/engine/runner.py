"""Mission runner: walks a mission's steps with the station's own commands, as one owned background task.

Discrete steps (takeoff, land, rtl) are station commands; reference steps (formation, goto, hold) are segments
of the mission reference, which the control loop follows while mission time advances. Pausing freezes mission
time (the formation holds its place); aborting or failing leaves the vehicles to the station (which holds them).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any, Protocol

from groundstation.engine.state import RUNNING, MissionResult
from groundstation.errors import GroundStationError
from groundstation.mission.plan import FlightPlan, LandStep, RtlStep, Step, TakeoffStep

LANDED_TIMEOUT_S = 60.0


class MissionHost(Protocol):
    """What the runner needs of the engine (the station implements it): its clock and one call per kind of
    step. Every call raises GroundStationError (or CommandRefused) when the step cannot go on."""

    def clock(self) -> float: ...
    def restart_mission_time(self) -> None: ...  # the mission reference from mission time 0
    async def mission_takeoff(self, altitude_m: float | None) -> None: ...
    async def mission_land(self, *, rtl: bool, timeout_s: float) -> None: ...
    async def ensure_formation(self) -> None: ...
    async def wait_settled(self, index: int, state: Callable[[], str]) -> None: ...
    async def wait_reference_step(self, index: int, state: Callable[[], str]) -> None: ...
    def left_formation(self) -> dict[int, str]: ...
    async def mission_failed(self, reason: str) -> None: ...


def step_text(step: Step) -> str:
    """Human text of one step: ``takeoff 5 m``, ``formation triangle``, ``goto 2 waypoints``, ``hold 5 s``."""
    if isinstance(step, TakeoffStep):
        return "takeoff" + (f" {step.altitude_m:g} m" if step.altitude_m else "")
    kind = step.kind
    if kind == "formation":
        return f"formation {step.shape}"
    if kind == "goto":
        return f"goto {len(step.waypoints_ne_m)} waypoint{'s' if len(step.waypoints_ne_m) > 1 else ''}"
    if kind == "hold":
        return f"hold {step.duration_s:g} s"
    return kind


class MissionRunner:
    """State ``idle`` -> ``running`` <-> ``paused`` -> ``done`` | ``incomplete`` (every step done, but a vehicle
    left the formation) | ``aborted`` | ``failed``."""

    def __init__(self, host: MissionHost, plan: FlightPlan) -> None:
        self._host = host
        self._plan = plan
        self.state = "idle"
        self.step_text = ""
        self.reason = ""
        self._task: asyncio.Task[None] | None = None
        self._started_s: float | None = None
        self._ended_s: float | None = None
        self._steps_done = 0
        self._in_reference = False

    @property
    def advancing(self) -> bool:
        """Mission time runs: the mission is running (not paused) inside a reference step."""
        return self.state == "running" and self._in_reference

    def start(self, spawn: Callable[[Coroutine[Any, Any, None], str], asyncio.Task[Any]]) -> None:
        self.state, self.reason, self._steps_done = "running", "", 0
        self._started_s, self._ended_s = self._host.clock(), None
        self._host.restart_mission_time()
        self._task = spawn(self._run(), "mission")

    def pause(self) -> None:
        self.state = "paused"

    def resume(self) -> None:
        self.state = "running"

    async def cancel(self, reason: str = "aborted", *, state: str = "aborted") -> None:
        """End a running mission (no-op when none runs, or when called from the mission itself)."""
        task = self._task
        if self.state not in RUNNING or task is None or task is asyncio.current_task():
            return
        self._finish(state, reason)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    async def wait(self) -> MissionResult:
        """Wait for the mission to end; its result (also when it was aborted or failed)."""
        if self._task is None:
            raise GroundStationError("no mission was started")
        await asyncio.gather(self._task, return_exceptions=True)
        return self.result()

    def result(self) -> MissionResult:
        end = self._ended_s if self._ended_s is not None else self._host.clock()
        return MissionResult(
            ok=self.state == "done",
            state=self.state,
            reason=self.reason,
            duration_s=end - (self._started_s or end),
            steps_done=self._steps_done,
            steps_total=len(self._plan.steps),
        )

    def _finish(self, state: str, reason: str) -> None:
        if self.state in RUNNING:
            self.state, self.reason, self._ended_s = state, reason, self._host.clock()
            self._in_reference = False

    async def _run(self) -> None:
        host = self._host
        settle_first = False  # the first reference step (the assembly) starts at once
        try:
            for index, step in enumerate(self._plan.steps):
                while self.state == "paused":
                    await asyncio.sleep(0.05)
                self.step_text = f"{index + 1}/{len(self._plan.steps)} {step_text(step)}"
                if isinstance(step, TakeoffStep):
                    await host.mission_takeoff(step.altitude_m)
                elif isinstance(step, (LandStep, RtlStep)):
                    await host.mission_land(rtl=isinstance(step, RtlStep), timeout_s=LANDED_TIMEOUT_S)
                else:
                    await host.ensure_formation()
                    if settle_first and step.kind in ("goto", "formation"):  # from a converged formation
                        await host.wait_settled(index, lambda: self.state)
                    settle_first = True
                    self._in_reference = True
                    await host.wait_reference_step(index, lambda: self.state)
                    self._in_reference = False
                self._steps_done = index + 1
            left = host.left_formation()
            if left:  # never "done" with a vehicle that did not fly it
                self._finish("incomplete", "all steps done, but " + "; ".join(left[k] for k in sorted(left)))
            else:
                self._finish("done", "all steps done")
        except GroundStationError as exc:
            self._finish("failed", str(exc))
            await host.mission_failed(str(exc))
        finally:
            self._in_reference = False
            self.step_text = "" if self.state == "done" else self.step_text
