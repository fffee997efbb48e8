"""Python's cyclic garbage collector on the control loop's schedule while formation setpoints stream.

A full (generation 2) collection scans every object of the process and holds the interpreter lock throughout: the
station's event loop, its watchdog thread and MAVSDK's callbacks all wait. Measured in the test suite (one worker
process with the TUI or pytest loaded, 130-300 k objects, three such workers on 2 cores): 65-185 ms per full
collection, one of which, with the machine's own scheduling delay, stalled the loop 0.21 s and tripped the 0.2 s
watchdog mid-flight. Idle, the same 2-core machine takes 27 ms (median; 40 ms at most) for 250 k objects: a 20 Hz
tick late by half a period, at no time the station chose.

So while :meth:`CollectorHold.hold` is in force (the station holds it exactly while the watchdog watches the formation
loop), automatic collection is off and :meth:`CollectorHold.collect_young` -- called by the loop after each tick --
collects the young generations with CPython's own thresholds (``gc.get_threshold``), which takes well under a
millisecond. Full collections wait until the hold is released (the formation stops), when automatic collection comes
back and CPython schedules them as usual. The cost is memory, not time: cyclic garbage that survives two young
collections during a flight is reclaimed after it (the demo in lockstep, 79.5 s: none at all).

The hold is process-wide state, counted: with several holders (stations) in one process, automatic collection comes
back when the last one releases, and only if it was on before the first hold.
"""

from __future__ import annotations

import gc
import threading

_lock = threading.Lock()
_holders = 0
_was_enabled = True


class CollectorHold:
    """One holder's share of the process-wide "no automatic full collections" state (see the module docstring)."""

    def __init__(self) -> None:
        self.held = False

    def hold(self) -> None:
        """Automatic collection off (idempotent for this holder)."""
        global _holders, _was_enabled
        with _lock:
            if self.held:
                return
            if _holders == 0:
                _was_enabled = gc.isenabled()
                gc.disable()
            _holders += 1
            self.held = True

    def release(self) -> None:
        """This holder's hold ends; automatic collection resumes when no holder is left (idempotent)."""
        global _holders
        with _lock:
            if not self.held:
                return
            self.held = False
            _holders -= 1
            if _holders == 0 and _was_enabled:
                gc.enable()

    def collect_young(self) -> None:
        """While held: collect generation 0 (or 0 and 1) when CPython would have, and never generation 2."""
        if not self.held:
            return
        threshold0, threshold1, _ = gc.get_threshold()
        count0, count1, _ = gc.get_count()
        if threshold0 and count0 >= threshold0:
            gc.collect(1 if count1 >= threshold1 else 0)
