"""Fixed-rate control loop on absolute deadlines, with lateness statistics and a stall watchdog thread.

The loop knows about time and nothing else: the tick is a plain synchronous callable (read cached telemetry,
compute, send setpoints nowait), so it can never await a slow vehicle. Deadlines are ``t0 + k * period``: a late
tick does not shift the schedule, missed deadlines are skipped and counted as overruns.

MAVSDK resends the last setpoint forever on its own thread, so a stalled loop would leave the vehicles flying
their last velocity. :class:`Watchdog` runs in a **thread** (the asyncio loop itself may be the thing that is
blocked) and calls ``on_stall`` once the loop has not completed a tick for ``stall_ticks`` periods.
"""

from __future__ import annotations

import asyncio
import collections
import math
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np

from groundstation.engine.state import LoopStatistics

MIN_RATE_HZ = 5.0
MAX_RATE_HZ = 50.0
DEFAULT_RATE_HZ = 20.0


@dataclass(frozen=True, slots=True)
class Tick:
    """What the tick callable is told: its index, its scheduled deadline and how late it started (seconds)."""

    index: int
    deadline_s: float
    lateness_s: float
    period_s: float


class FixedRateLoop:
    """Calls ``tick(Tick)`` at ``rate_hz`` on absolute deadlines until :meth:`stop` or cancellation.

    ``clock`` and ``sleep`` are injected so tests can run a minute of schedule in milliseconds.
    An exception in ``tick`` propagates out of :meth:`run` (the owner decides); the schedule never hides it.
    """

    def __init__(
        self,
        tick: Callable[[Tick], None],
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        history: int = 2000,
    ) -> None:
        if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"loop rate {rate_hz} Hz outside {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz")
        self._tick = tick
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self._clock = clock
        self._sleep = sleep
        self._lateness_s: collections.deque[float] = collections.deque(maxlen=history)
        self._compute_s: collections.deque[float] = collections.deque(maxlen=history)
        self._lateness_max_s = 0.0
        self._ticks = 0
        self._overruns = 0
        self._stopping = False
        self.last_tick_end_s: float | None = None  # clock() when the last tick finished; read by the watchdog

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick."""
        self._stopping = True

    async def run(self) -> None:
        """Run ticks until stopped. Each deadline is ``t0 + k * period``; missed deadlines are skipped."""
        self._stopping = False
        t0 = self._clock()
        k = 0
        while not self._stopping:
            deadline = t0 + k * self.period_s
            await self._sleep(max(0.0, deadline - self._clock()))  # always yields, even when late
            if self._stopping:
                break
            now = self._clock()
            lateness = max(0.0, now - deadline)
            self._tick(Tick(self._ticks, deadline, lateness, self.period_s))
            end = self._clock()
            self._record(lateness, end - now)
            self.last_tick_end_s = end
            due_k = math.floor((end - t0) / self.period_s) + 1  # first deadline still in the future
            if due_k > k + 1:
                self._overruns += due_k - (k + 1)
            k = max(k + 1, due_k)

    def _record(self, lateness_s: float, compute_s: float) -> None:
        self._ticks += 1
        self._lateness_s.append(lateness_s)
        self._compute_s.append(compute_s)
        self._lateness_max_s = max(self._lateness_max_s, lateness_s)

    def reset_statistics(self) -> None:
        """Start a fresh measurement window (ticks, overruns, lateness, compute time)."""
        self._lateness_s.clear()
        self._compute_s.clear()
        self._lateness_max_s = 0.0
        self._ticks = self._overruns = 0

    def statistics(self) -> LoopStatistics:
        """Ticks, overruns, lateness p50/p99 over the recent history and max since start, compute time."""
        if not self._ticks:
            return LoopStatistics(rate_hz=self.rate_hz)
        late = np.fromiter(self._lateness_s, float)
        comp = np.fromiter(self._compute_s, float)
        return LoopStatistics(
            rate_hz=self.rate_hz,
            ticks=self._ticks,
            overruns=self._overruns,
            lateness_p50_s=float(np.percentile(late, 50)),
            lateness_p99_s=float(np.percentile(late, 99)),
            lateness_max_s=self._lateness_max_s,
            compute_p50_s=float(np.percentile(comp, 50)),
            compute_max_s=float(comp.max()),
        )


class Watchdog:
    """A daemon thread that calls ``on_stall()`` (from the thread) when the loop stops completing ticks.

    ``last_beat_s()`` returns the clock time of the last completed tick (None = not started: no watch).
    Fires once per stall; re-arms when beats resume. ``on_stall`` must be thread-safe and must not need the
    asyncio loop (that loop may be the thing that is blocked).
    """

    def __init__(
        self,
        last_beat_s: Callable[[], float | None],
        on_stall: Callable[[], None],
        *,
        timeout_s: float,
        clock: Callable[[], float] = time.monotonic,
        poll_s: float = 0.02,
    ) -> None:
        self._last_beat_s = last_beat_s
        self._on_stall = on_stall
        self.timeout_s = timeout_s
        self._clock = clock
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="groundstation-watchdog", daemon=True)
        self.stalls = 0
        self._fired_for: float | None = None
        self.enabled = True  # the owner disables it while no setpoints are being streamed

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def check(self) -> bool:
        """One watchdog check (the thread calls this every ``poll_s``). True when it fired."""
        beat = self._last_beat_s()
        if not self.enabled or beat is None:
            return False
        if self._clock() - beat <= self.timeout_s:
            self._fired_for = None
            return False
        if self._fired_for == beat:
            return False
        self._fired_for = beat
        self.stalls += 1
        self._on_stall()
        return True

    def _run(self) -> None:
        while not self._stop.wait(self._poll_s):
            self.check()
