"""The operator commands the TUI offers (keys, buttons, help), and the engine interface it needs.

Each command maps a :meth:`Station.check` name to the Station coroutine that performs it. Whether a command
applies now is decided by the engine (``check``), never here.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Protocol

from groundstation.errors import CommandRefused
from groundstation.state import StationSnapshot


class StationView(Protocol):
    """What the TUI needs from the engine to draw; :class:`groundstation.station.Station` satisfies it."""

    def snapshot(self) -> StationSnapshot: ...

    def check(self, command: str, system_id: int | None = None) -> str | None: ...

    async def hold(self, system_id: int | None = None) -> None: ...

    async def set_formation(
        self, shape: str, spacing_m: float | None = None, heading_deg: float | None = None
    ) -> None: ...


class SnapshotView:
    """A fixed snapshot with no engine behind it (replays, screenshots): every command is refused."""

    REASON = "showing a fixed snapshot (no station)"

    def __init__(self, snapshot: StationSnapshot) -> None:
        self._snapshot = snapshot

    def snapshot(self) -> StationSnapshot:
        return self._snapshot

    def check(self, command: str, system_id: int | None = None) -> str | None:
        return self.REASON

    async def _refused(self, *args: Any, **kwargs: Any) -> None:
        raise CommandRefused(self.REASON)

    connect = arm = takeoff = start_formation = stop_formation = set_formation = _refused
    hold = land = rtl = kill = run_mission = pause_mission = resume_mission = abort_mission = _refused


@dataclass(frozen=True, slots=True)
class CommandSpec:
    """One operator command."""

    name: str  # the Station.check() name
    method: str  # the Station coroutine method
    label: str  # button label
    key: str  # key for the whole fleet; the upper-case key targets the selected vehicle when per_vehicle
    per_vehicle: bool
    help: str

    def coroutine(self, station: Any, system_id: int | None) -> Awaitable[None]:
        """The engine call for the fleet (``system_id=None``) or one vehicle."""
        method: Callable[..., Awaitable[None]] = getattr(station, self.method)
        return method(system_id) if self.per_vehicle else method()


COMMANDS: tuple[CommandSpec, ...] = (
    CommandSpec("connect", "connect", "Connect", "c", False, "connect to every vehicle of the mission"),
    CommandSpec("arm", "arm", "Arm", "a", True, "arm"),
    CommandSpec("takeoff", "takeoff", "Take off", "t", True, "take off to the mission altitude"),
    CommandSpec(
        "formation_start", "start_formation", "Formation", "f", False, "start formation flight (offboard)"
    ),
    CommandSpec("formation_stop", "stop_formation", "Stop", "s", False, "stop formation flight, hold"),
    CommandSpec("hold", "hold", "Hold", "h", True, "hold position"),
    CommandSpec("land", "land", "Land", "l", True, "land where they are"),
    CommandSpec("rtl", "rtl", "RTL", "r", True, "return to launch"),
    CommandSpec("kill", "kill", "Kill", "k", True, "KILL motors (asks for a second key: y)"),
    CommandSpec("mission_run", "run_mission", "Run", "m", False, "run the mission's steps"),
    CommandSpec("mission_pause", "pause_mission", "Pause", "p", False, "pause the mission (p again resumes)"),
    CommandSpec("mission_resume", "resume_mission", "Resume", "p", False, "resume a paused mission"),
    CommandSpec("mission_abort", "abort_mission", "Abort", "x", False, "abort the mission, all hold"),
)
BY_NAME = {c.name: c for c in COMMANDS}
FLEET_BUTTONS = (
    "connect",
    "arm",
    "takeoff",
    "formation_start",
    "formation_stop",
    "hold",
    "land",
    "rtl",
    "kill",
)
VEHICLE_BUTTONS = tuple(c.name for c in COMMANDS if c.per_vehicle)
MISSION_BUTTONS = ("mission_run", "mission_pause", "mission_resume", "mission_abort")
SHAPES = ("square", "triangle", "line")
