"""Status bar (loop, mission, separation, last command result) and the event log."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import RichLog, Static

from groundstation.engine.state import Event, StationSnapshot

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
    """Two lines: mission step and formation; then loop rate and lateness, minimum separation and ``message``."""
    loop = snap.loop
    out = Text(no_wrap=True, overflow="ellipsis")
    mission = snap.mission_state if not snap.mission_step else f"{snap.mission_state}: {snap.mission_step}"
    out.append(f"mission {mission}", style="bold")
    shape = f"{snap.formation} {snap.spacing_m:.3g} m {snap.heading_deg:.0f}\u00b0"
    active = snap.formation_active
    out.append(f" | formation {shape}{' flying' if active else ''}", style="green" if active else "")
    out.append("\n")
    out.append(f"loop {loop.rate_hz:g} Hz, late p99 {loop.lateness_p99_s * 1e3:.1f} ms", style="bold")
    if loop.overruns:
        out.append(f" ({loop.overruns} overruns)", style="yellow")
    if snap.min_separation_m is not None:
        out.append(f" | min sep {snap.min_separation_m:.1f} m")
    if message:
        out.append(" | ")
        out.append(message)
    return out


class StatusBar(Static):
    """Two fixed lines; :meth:`show` repaints only when the text changed (never re-lays the screen out)."""

    def show(self, text: Text) -> None:
        if text != getattr(self, "_text", None):
            self._text = text
            self.update(text, layout=False)

    DEFAULT_CSS = "StatusBar { height: 2; background: $boost; padding: 0 1; text-wrap: nowrap; text-overflow: ellipsis; }"


def event_text(event: Event, t0_s: float) -> Text:
    """One event log line: minutes:seconds since ``t0_s`` (station time), kind, vehicle, text, styled by level."""
    minutes, seconds = divmod(max(event.time_s - t0_s, 0.0), 60.0)
    out = Text()
    out.append(f"{int(minutes):2d}:{seconds:04.1f} ", style="dim")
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
        self._t0_s: float | None = None  # station time of the first event shown: the log counts from there

    def show(self, snap: StationSnapshot) -> None:
        events = snap.events
        start = 0
        if self._last is not None:
            for i in range(len(events) - 1, -1, -1):
                if events[i] is self._last or events[i] == self._last:
                    start = i + 1
                    break
        for event in events[start:]:
            if self._t0_s is None:
                self._t0_s = event.time_s
            self.write(event_text(event, self._t0_s))
        if events:
            self._last = events[-1]

    def note(self, text: Text | str) -> None:
        """A line from the TUI itself (a command it did not send, and why)."""
        self.write(text)
