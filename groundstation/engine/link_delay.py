"""Each link's one-way delay measured during formation flight, without ever blocking the control loop.

A background task per vehicle times a parameter read (``link.round_trip_s``), ``PROBE_GAP_S`` apart; the delay is
half the second fastest round trip (``PICK``) of the last ``window`` probes: not the fastest, which with jitter
tends to the delay's lowest value (300 +- 100 ms reads as 0.20 s), not what the setpoints and telemetry meet. A
lost request or answer only makes a probe slower (MAVSDK resends it 0.5 s later), so on a lossy link a window of
lost probes would look like a slow link: the window is sized to the link's loss, measured from the position
stream (positions received over ``LOSS_WINDOW_S`` against the rate requested; the same loss assumed on the
uplink), so that a good link's window has fewer than PICK probes through with at most ``FALSE_SLOW_P``, and held
at its largest over the last ``LOSS_WINDOW_S`` (a lossy link's lucky streak must not shrink it). Without
loss it is 5 probes (a link turning slow is seen 4 probes later, ~7 s at 300 ms each way), at 10 % loss each
way 15, at 20 % 24 (``MAX_WINDOW``; the loss bound measured from 5 s halves, see :meth:`LinkDelayMonitor.loss`).
"""

from __future__ import annotations

import asyncio
import bisect
import collections
import contextlib
import math
from collections.abc import Awaitable, Callable, Iterable, Mapping

from groundstation.errors import CommandRefused
from groundstation.link.types import VehicleTelemetry

# Between the answer to one probe of a vehicle and its next probe: at least this, and at least the last round trip
# + RESEND_S, so that the answer to a resend of the last probe (sent while its first answer was on the way) comes
# before the next probe, not as its answer.
PROBE_GAP_S = 1.0
RESEND_S = 0.5  # MAVSDK resends a parameter request whose answer has not come within this
DRAIN_S = 4.0  # a probe in flight ends within this (MAVSDK's parameter timeout: 3 s)
FALSE_SLOW_P = 1e-6  # per probe: chance that loss slowed all but PICK - 1 of a good link's window
PICK = 2  # the second fastest round trip of the window counts (the fastest tends to the delay's lowest value)
MAX_WINDOW = 24  # probes
LOSS_WINDOW_S = 10.0  # the position stream's loss is measured over this long (positions counted at each tick)
MAX_LOSS = 0.9  # a stream losing more is the link failsafes' business (stale, lost)


def _false_slow_p(n: int, loss: float) -> float:
    """Chance that fewer than PICK of n probes came through without a loss (``loss`` per packet, two a probe)."""
    q = 1.0 - (1.0 - loss) ** 2  # a probe lost
    return sum(math.comb(n, k) * (1.0 - q) ** k * q ** (n - k) for k in range(PICK))


def _loss_limit(n: int) -> float:
    """The largest per-packet loss for which a window of n probes keeps ``_false_slow_p`` <= FALSE_SLOW_P."""
    lo, hi = 0.0, 1.0
    for _ in range(60):  # bisection: the chance grows with the loss
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _false_slow_p(n, mid) <= FALSE_SLOW_P else (lo, mid)
    return lo


_LOSS_LIMITS = [_loss_limit(n) for n in range(PICK, MAX_WINDOW)]  # increasing with n


def _window_for(loss: float) -> int:
    """The fewest probes (PICK.. MAX_WINDOW) whose false-slow chance at ``loss`` is at most FALSE_SLOW_P."""
    return PICK + bisect.bisect_left(_LOSS_LIMITS, loss)


class LinkDelayMonitor:
    """Probe round trips and position counts per vehicle (system ids); the delay judged over a loss-sized
    window. Times in seconds on the station's clock."""

    def __init__(self, ids: Iterable[int], position_rate_hz: float) -> None:
        self._rate_hz = position_rate_hz
        self._trips = {i: collections.deque[float](maxlen=MAX_WINDOW) for i in ids}
        self._counts = {i: collections.deque[tuple[float, int]]() for i in self._trips}
        self._windows = {i: collections.deque[tuple[float, int]]() for i in self._trips}  # (time, measured window)

    def reset(self) -> None:
        """A new formation flight: no probe counts yet (positions keep counting)."""
        for trips in self._trips.values():
            trips.clear()

    def probed(self, system_id: int, round_trip_s: float) -> None:
        self._trips[system_id].append(round_trip_s)

    def observe(self, now_s: float, telemetry: Mapping[int, VehicleTelemetry]) -> None:
        """One tick's position counts (``VehicleTelemetry.positions_received``)."""
        for sid, counts in self._counts.items():
            tel = telemetry.get(sid)
            if tel is None:
                continue
            counts.append((now_s, tel.positions_received))
            while counts[0][0] < now_s - LOSS_WINDOW_S:
                counts.popleft()
            windows = self._windows[sid]  # newest last, windows decreasing: the first is the largest
            if self._measured(sid):
                window = _window_for(self.loss(sid))
                while windows and windows[-1][1] <= window:
                    windows.pop()
                windows.append((now_s, window))
            while windows and windows[0][0] < now_s - LOSS_WINDOW_S:
                windows.popleft()

    def loss(self, system_id: int) -> float:
        """The position stream's loss over LOSS_WINDOW_S: the smaller of its two halves' upper bounds (mean + 2
        standard deviations), so that a delay stepping up (the packets on their way arrive late, once) does not
        read as loss."""
        counts = self._counts[system_id]
        if not self._measured(system_id):
            return MAX_LOSS
        mid = len(counts) // 2
        return min(self._loss_bound(counts[0], counts[mid]), self._loss_bound(counts[mid], counts[-1]))

    def _measured(self, system_id: int) -> bool:
        """Whether the position stream has been counted long enough for a loss figure."""
        counts = self._counts[system_id]
        return len(counts) >= 3 and counts[-1][0] - counts[0][0] >= 0.5 * LOSS_WINDOW_S

    def _loss_bound(self, start: tuple[float, int], end: tuple[float, int]) -> float:
        expected = (end[0] - start[0]) * self._rate_hz
        if expected <= 0.0:
            return MAX_LOSS
        lost = min(max(1.0 - (end[1] - start[1]) / expected, 0.0), MAX_LOSS)
        return min(lost + 2.0 * math.sqrt(lost * (1.0 - lost) / expected) + 1.0 / expected, MAX_LOSS)

    def window(self, system_id: int) -> int:
        """Probes over which the PICK-th fastest counts: the largest loss-sized window of the last LOSS_WINDOW_S
        (``_window_for``; MAX_WINDOW before the loss is measured). The loss figure is the smaller of two halves'
        bounds (so that a delay step does not read as loss), which a lucky streak of a lossy link also lowers: 10 %
        datagram loss once lost nothing for ~3 s, the window fell from 14 probes to 5 just as 4 of the last 5
        probes had waited for MAVSDK's resend, and a good vehicle was dropped (Monte Carlo, rtl, seed 1 trial
        35). Held, a lossy link's window stays wide through such a streak."""
        windows = self._windows[system_id]
        return windows[0][1] if windows else MAX_WINDOW

    def delay_s(self, system_id: int) -> tuple[float, int] | None:
        """(one-way delay, probes it is judged over), or None before a full window: half the PICK-th fastest
        round trip of the window."""
        n = self.window(system_id)
        trips = self._trips[system_id]
        if len(trips) < n:
            return None
        return 0.5 * sorted(list(trips)[-n:])[PICK - 1], n


async def probe_until(stop: asyncio.Event, system_ids: Iterable[int],
                      round_trip_s: Callable[[int], Awaitable[float]], monitor: LinkDelayMonitor) -> None:  # fmt: skip
    """Time ``round_trip_s`` on every vehicle, each on its own, PROBE_GAP_S or more apart, until ``stop`` is set;
    returns once every probe in flight has ended. Never cancel it instead: a MAVSDK call runs on in its thread,
    and one still waiting when the link closes never returns (the loop's shutdown would wait for it for ever). A
    probe the vehicle never answers (MAVSDK gives up after 3 s) is no measurement (a silent link is the link
    failsafes' business)."""

    async def one(sid: int) -> None:
        trip_s = 0.0
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), max(PROBE_GAP_S, trip_s + RESEND_S))
            if stop.is_set():
                return
            try:
                trip_s = await round_trip_s(sid)
            except CommandRefused:
                continue
            monitor.probed(sid, trip_s)

    await asyncio.gather(*(one(i) for i in system_ids))
