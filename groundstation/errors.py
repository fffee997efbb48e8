"""One exception tree for everything a user can get wrong or the world can refuse.

User mistakes (a bad mission, an impossible formation, a refused command) are reported with a plain message and
no traceback by the CLI and the TUI. Foreign errors (MAVSDK, YAML, pydantic) are translated where they enter,
keeping the cause (``raise ... from exc``).
"""

from __future__ import annotations


class GroundStationError(Exception):
    """Base of every error this package raises on purpose."""


class FormationError(GroundStationError, ValueError):
    """A formation, graph, leader set or control parameter that cannot work (names the problem)."""


class MissionError(GroundStationError):
    """A mission file that is not valid: names the file, the line where known, the field and what was expected."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        field: str | None = None,
        expected: str | None = None,
    ) -> None:
        self.file = file
        self.line = line
        self.field = field
        self.expected = expected
        self.message = message
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = self.file or "<mission>"
        if self.line is not None:
            where += f":{self.line}"
        text = f"{where}: "
        if self.field:
            text += f"{self.field}: "
        text += self.message
        if self.expected:
            text += f" (expected {self.expected})"
        return text


class MissionErrors(GroundStationError):
    """Several mission errors found in one pass; ``errors`` lists them all."""

    def __init__(self, errors: list[MissionError]) -> None:
        self.errors = errors
        super().__init__("\n".join(str(e) for e in errors))


class LinkError(GroundStationError):
    """A connection to the vehicles failed or a vehicle is missing."""


class CommandRefused(GroundStationError):
    """A command the vehicle (or the station's own safety rules) refused; says which vehicle and why."""

    def __init__(self, reason: str, *, system_id: int | None = None, command: str | None = None) -> None:
        self.reason = reason
        self.system_id = system_id
        self.command = command
        super().__init__(self.__str__())

    def __str__(self) -> str:
        who = f"vehicle {self.system_id}" if self.system_id is not None else "station"
        what = f"{self.command} refused" if self.command else "refused"
        return f"{who}: {what}: {self.reason}"
