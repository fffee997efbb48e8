"""The operator commands the TUI offers (keys, buttons, help), and the engine interface it needs.

Each engine :class:`Command` gets its label, key and help here; the coroutine performing it is the command's
``method``. Whether a command applies now is decided by the engine (``check``), never here.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Protocol

from groundstation.engine.commands import Command
from groundstation.engine.state import StationSnapshot
from groundstation.errors import CommandRefused


class StationView(Protocol):
    """What the TUI needs from the engine to draw; :class:`groundstation.engine.station.Station` satisfies it."""

    def snapshot(self) -> StationSnapshot: ...

    def check(self, command: Command | str, system_id: int | None = None) -> str | None: ...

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

    def check(self, command: Command | str, system_id: int | None = None) -> str | None:
        return self.REASON

    async def _refused(self, *args: Any, **kwargs: Any) -> None:
        raise CommandRefused(self.REASON)

    connect = arm = takeoff = start_formation = stop_formation = set_formation = _refused
    hold = land = rtl = kill = run_mission = pause_mission = resume_mission = abort_mission = _refused


@dataclass(frozen=True, slots=True)
class CommandSpec:
    """One operator command as the screen shows it."""

    command: Command
    label: str  # button label
    key: str  # key for the whole fleet; the upper-case key targets the selected vehicle when per_vehicle
    help: str

    @property
    def name(self) -> str:
        """The command's wire name (button ids, key actions, ``check``)."""
        return self.command.value

    @property
    def per_vehicle(self) -> bool:
        return self.command.per_vehicle

    def coroutine(self, station: Any, system_id: int | None) -> Awaitable[None]:
        """The engine call for the fleet (``system_id=None``) or one vehicle."""
        method: Callable[..., Awaitable[None]] = getattr(station, self.command.method)
        return method(system_id) if self.per_vehicle else method()


COMMANDS: tuple[CommandSpec, ...] = (
    CommandSpec(Command.CONNECT, "Connect", "c", "connect to every vehicle of the mission"),
    CommandSpec(Command.ARM, "Arm", "a", "arm"),
    CommandSpec(Command.TAKEOFF, "Take off", "t", "take off to the mission altitude"),
    CommandSpec(Command.FORMATION_START, "Formation", "f", "start formation flight (offboard)"),
    CommandSpec(Command.FORMATION_STOP, "Stop", "s", "stop formation flight, hold"),
    CommandSpec(Command.HOLD, "Hold", "h", "hold position"),
    CommandSpec(Command.LAND, "Land", "l", "land where they are"),
    CommandSpec(Command.RTL, "RTL", "r", "return to launch"),
    CommandSpec(Command.KILL, "Kill", "k", "KILL motors (asks for a second key: y)"),
    CommandSpec(Command.MISSION_RUN, "Run", "m", "run the mission's steps"),
    CommandSpec(Command.MISSION_PAUSE, "Pause", "p", "pause the mission (p again resumes)"),
    CommandSpec(Command.MISSION_RESUME, "Resume", "p", "resume a paused mission"),
    CommandSpec(Command.MISSION_ABORT, "Abort", "x", "abort the mission, all hold"),
)
BY_NAME = {c.name: c for c in COMMANDS}
MISSION_BUTTONS = tuple(c.name for c in COMMANDS if c.name.startswith("mission_"))
FLEET_BUTTONS = tuple(c.name for c in COMMANDS if c.name not in MISSION_BUTTONS)
VEHICLE_BUTTONS = tuple(c.name for c in COMMANDS if c.per_vehicle)
SHAPES = ("square", "triangle", "line")
