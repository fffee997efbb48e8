"""The operator's event: what the link, the engine and the station process report (command results, refusals,
STATUSTEXT, failsafes). Below every layer, like :mod:`groundstation.errors`: the link emits them, the engine keeps
their history, the server sends them, the TUI shows them."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Event:
    """Something the operator should see in the event log: command result, refusal, STATUSTEXT, failsafe."""

    time_s: float  # station monotonic time
    kind: str  # "command", "refused", "statustext", "failsafe", "formation", "mission", "link", "info"
    text: str
    system_id: int | None = None
    level: str = "info"  # "info", "warning", "error"
