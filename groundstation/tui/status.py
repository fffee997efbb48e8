"""Status bar (loop, mission, separation, last command result) and the event log."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import RichLog, Static

from groundstation.state import Event, StationSnapshot

LEVEL_STYLE = {"info": "", "warning": "yellow", "error": "bold red"}
KIND_STYLE = {
    "command": "cyan",
    "refused": "red",
    "statustext": "magenta",
    "failsafe": "bold red",
    "formation": "green",
    "mission": "blue",
    "link": "yellow",
    "info": "dim",
}


def status_text(snap: StationSnapshot, message: Text | str = "") -> Text:
    """Two lines: loop rate and lateness, formation, mission step, minimum separation; then ``message``."""
    loop = snap.loop
    out = Text(no_wrap=True, overflow="ellipsis")
    out.append(f"loop {loop.rate_hz:.1f} Hz p99 late {loop.lateness_p99_s * 1e3:.1f} ms", style="bold")
    if loop.overruns:
        out.append(f" ({loop.overruns} overruns)", style="yellow")
    if snap.min_separation_m is not None:
        out.append(f" | min sep {snap.min_separation_m:.1f} m")
    shape = f"{snap.formation} {snap.spacing_m:g} m {snap.heading_deg:g}\u00b0"
    out.append(
        f" | {shape}{' flying' if snap.formation_active else ''}",
        style="green" if snap.formation_active else "",
    )
    mission = snap.mission_state if not snap.mission_step else f"{snap.mission_state} {snap.mission_step}"
    out.append(f" | mission {mission}")
    out.append("\n")
    out.append(message)
    return out


class StatusBar(Static):
    """Two fixed lines; :meth:`show` repaints only when the text changed (never re-lays the screen out)."""

    def show(self, text: Text) -> None:
        if text != getattr(self, "_text", None):
            self._text = text
            self.update(text, layout=False)

    DEFAULT_CSS = "StatusBar { height: 2; background: $boost; padding: 0 1; text-wrap: nowrap; text-overflow: ellipsis; }"


def event_text(event: Event) -> Text:
    """One event log line: station time, kind, vehicle, text, styled by level."""
    out = Text()
    out.append(f"{event.time_s:7.1f} ", style="dim")
    out.append(f"{event.kind:<10}", style=KIND_STYLE.get(event.kind, ""))
    if event.system_id is not None:
        out.append(f"v{event.system_id} ", style="bold")
    out.append(event.text, style=LEVEL_STYLE.get(event.level, ""))
    return out


class EventLog(RichLog):
    """The event log; :meth:`show` appends the snapshot's events not shown yet."""

    DEFAULT_CSS = "EventLog { border: round $primary; border-title-align: left; }"

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id, max_lines=1000, wrap=True, markup=False, min_width=20)
        self.border_title = "Events"
        self._last: Event | None = None

    def show(self, snap: StationSnapshot) -> None:
        events = snap.events
        start = 0
        if self._last is not None:
            for i in range(len(events) - 1, -1, -1):
                if events[i] is self._last or events[i] == self._last:
                    start = i + 1
                    break
        for event in events[start:]:
            self.write(event_text(event))
        if events:
            self._last = events[-1]

    def note(self, text: Text | str) -> None:
        """A line from the TUI itself (a command it did not send, and why)."""
        self.write(text)
