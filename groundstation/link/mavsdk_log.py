"""MAVSDK's log, routed: its stdout printing swallowed (pitfall 18), its WARN/ERROR lines handed to the open links.

``mavsdk.log_subscribe`` is process-global (one callback for every ``Mavsdk`` instance, called on MAVSDK's own
threads), so this module keeps the one subscription for as long as any link is attached.
"""

from __future__ import annotations

from collections.abc import Callable

from mavsdk import LogLevel, log_subscribe, log_unsubscribe

LogSink = Callable[[str, str], None]  # (level "warning" or "error", message); called on MAVSDK's threads

_LEVEL = {LogLevel.WARN: "warning", LogLevel.ERROR: "error"}
_sinks: list[LogSink] = []


def attach(sink: LogSink) -> None:
    """Start handing MAVSDK's warnings and errors to ``sink`` (the first sink silences MAVSDK's stdout)."""
    if not _sinks:
        log_subscribe(_route)
    _sinks.append(sink)


def detach(sink: LogSink) -> None:
    """Stop handing lines to ``sink``; the last one gives MAVSDK its stdout logging back."""
    if sink in _sinks:
        _sinks.remove(sink)
        if not _sinks:
            log_unsubscribe()


def _route(level: LogLevel, message: str, _file: str | None, _line: int) -> bool:
    """Swallow the line (True); hand a WARN/ERROR to every sink."""
    name = _LEVEL.get(level)
    if name is not None:
        for sink in _sinks.copy():  # a copy: links attach and detach on the loop thread meanwhile
            sink(name, message)
    return True
