"""The operator's commands and the one rule of when each applies (:func:`availability`).

A :class:`Command`'s value is its wire name (the server protocol's ``checks`` keys, the TUI's button ids); its
``method`` is the :class:`~groundstation.engine.station.Station` coroutine that performs it, ``args`` that
coroutine's keyword arguments. :func:`availability` is pure: the station reads its :class:`Situation` once and
asks; the TUI, the server and headless recovery ask the station (``Station.check``).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from groundstation.engine.state import RUNNING, LinkStatus

if TYPE_CHECKING:  # the TUI's process imports this module: no link (and no MAVSDK) loaded for it
    from groundstation.link.telemetry import VehicleTelemetry

AIRBORNE_HINT = ("already in air (the station does not adopt vehicles in flight: recover them with "
                 "`groundstation land|hold|rtl MISSION`)")


class Command(enum.StrEnum):
    CONNECT = "connect"
    ARM = "arm"
    TAKEOFF = "takeoff"
    FORMATION_START = "formation_start"
    FORMATION_STOP = "formation_stop"
    SET_FORMATION = "set_formation"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"
    KILL = "kill"
    MISSION_RUN = "mission_run"
    MISSION_PAUSE = "mission_pause"
    MISSION_RESUME = "mission_resume"
    MISSION_ABORT = "mission_abort"

    @property
    def method(self) -> str:
        """The Station coroutine performing it."""
        return _METHODS.get(self, self.value)

    @property
    def args(self) -> tuple[str, ...]:
        """The keyword arguments of :attr:`method`."""
        return _ARGS.get(self, ("system_id",) if self.per_vehicle else ())

    @property
    def per_vehicle(self) -> bool:
        """It can be aimed at one vehicle (``system_id``) as well as at the fleet."""
        return self in _PER_VEHICLE

    @property
    def stop(self) -> bool:
        """A stop command: it goes to every vehicle that can hear, whatever its position telemetry."""
        return self in _STOPS


_METHODS = {
    Command.FORMATION_START: "start_formation", Command.FORMATION_STOP: "stop_formation",
    Command.MISSION_RUN: "run_mission", Command.MISSION_PAUSE: "pause_mission",
    Command.MISSION_RESUME: "resume_mission", Command.MISSION_ABORT: "abort_mission",
}  # fmt: skip
_STOPS = frozenset((Command.HOLD, Command.LAND, Command.RTL, Command.KILL))
_PER_VEHICLE = _STOPS | {Command.ARM, Command.TAKEOFF}
_ARGS = {
    Command.CONNECT: ("timeout_s",), Command.TAKEOFF: ("system_id", "altitude_m"),
    Command.SET_FORMATION: ("shape", "spacing_m", "heading_deg"),
}  # fmt: skip


@dataclass(frozen=True)
class Situation:
    """What the availability of a command depends on, as the station sees it now. ``telemetry``: the link's
    freshest (empty before connecting); ``lost``: vehicles whose link is LOST or NOT_CONNECTED;
    ``start_problem``: why the vehicles' positions forbid a take-off, or None (computed only when asked)."""

    ids: tuple[int, ...]
    connected: bool
    telemetry: Mapping[int, VehicleTelemetry]
    lost: frozenset[int]
    formation_active: bool
    mission_state: str
    start_problem: Callable[[], str | None]


def availability(command: Command | str, system_id: int | None, s: Situation) -> str | None:
    """None when ``command`` (for ``system_id``, None: the fleet) applies now, else the reason it does not."""
    try:
        command = Command(command)
    except ValueError:
        return f"unknown command {command!r}"
    if system_id is not None and system_id not in s.ids:
        return f"no vehicle {system_id} in this mission"
    if command is Command.CONNECT:
        return "already connected" if s.connected else None
    if not s.connected:
        return "not connected"
    if command.value.startswith("mission_"):
        return _mission(command, s.mission_state)
    ids = list(s.ids) if system_id is None else [system_id]
    tel = {i: s.telemetry[i] for i in ids}
    if command.stop:  # to whoever can still hear (heartbeats), whatever its position telemetry
        deaf = [i for i in ids if not tel[i].connected]
        if deaf and (system_id is not None or len(deaf) == len(ids)):
            return f"vehicle {deaf[0]} not heard (no heartbeat)"
    else:
        lost = [i for i in ids if i in s.lost]
        if lost:
            return f"vehicle {lost[0]} lost"
    match command:
        case Command.ARM:
            if any(not tel[i].armed for i in ids):
                return None
            return "all vehicles armed" if system_id is None else f"vehicle {system_id} armed"
        case Command.TAKEOFF:
            return (_first(ids, lambda i: not tel[i].armed, "not armed")
                    or _first(ids, lambda i: tel[i].in_air, AIRBORNE_HINT) or s.start_problem())  # fmt: skip
        case Command.FORMATION_START:
            if s.formation_active:
                return "already flying in formation"
            return _first(s.ids, lambda i: not s.telemetry[i].in_air, "not in air")
        case Command.FORMATION_STOP:
            return None if s.formation_active else "not flying in formation"
        case Command.SET_FORMATION:
            return "mission running: its steps set the formation" if s.mission_state in RUNNING else None
        case Command.HOLD | Command.LAND | Command.RTL:
            if system_id is not None:
                return _first(ids, lambda i: not tel[i].in_air, "not in air")
            return None if any(t.in_air for t in tel.values()) else "no vehicle in air"
        case Command.KILL:
            return _first(ids, lambda i: not tel[i].armed, "not armed") if system_id is not None else None
    return None


def _mission(command: Command, state: str) -> str | None:
    match command:
        case Command.MISSION_RUN:
            return "mission already running" if state in RUNNING else None
        case Command.MISSION_PAUSE:
            return None if state == "running" else "mission not running"
        case Command.MISSION_RESUME:
            return None if state == "paused" else "mission not paused"
    return None if state in RUNNING else "no mission running"  # MISSION_ABORT


def link_lost(status: LinkStatus) -> bool:
    """A link in this state cannot take a command that needs its telemetry."""
    return status in (LinkStatus.LOST, LinkStatus.NOT_CONNECTED)


def _first(ids: Iterable[int], bad: Callable[[int], bool], what: str) -> str | None:
    """ "vehicle N <what>" for the first vehicle where ``bad`` holds, else None."""
    for i in ids:
        if bad(i):
            return f"vehicle {i} {what}"
    return None
