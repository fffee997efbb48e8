"""FixedRateLoop and Watchdog with an injected clock: minutes of schedule in milliseconds."""

from __future__ import annotations

import asyncio

import pytest

from groundstation.engine.loop import FixedRateLoop, Tick, Watchdog


class FakeClock:
    """Manual time: ``sleep`` advances it (plus an optional scheduler delay) and yields to the event loop."""

    def __init__(self) -> None:
        self.now = 100.0
        self.wake_delay_s = 0.0

    def __call__(self) -> float:
        return self.now

    async def sleep(self, dt: float) -> None:
        self.now += dt + (self.wake_delay_s if dt > 0 else 0.0)
        await asyncio.sleep(0)


def run_ticks(loop: FixedRateLoop, count: int, on_tick) -> list[Tick]:
    ticks: list[Tick] = []

    def tick(t: Tick) -> None:
        ticks.append(t)
        on_tick(t)
        if len(ticks) >= count:
            loop.stop()

    loop._tick = tick
    asyncio.run(loop.run())
    return ticks


def test_deadlines_are_absolute_so_a_minute_at_20hz_has_no_drift() -> None:
    clock = FakeClock()
    clock.wake_delay_s = 0.003  # every wake-up is 3 ms late: must not accumulate
    loop = FixedRateLoop(lambda t: None, rate_hz=20, clock=clock, sleep=clock.sleep)
    ticks = run_ticks(loop, 1200, lambda t: None)
    assert ticks[-1].deadline_s == pytest.approx(ticks[0].deadline_s + 1199 * 0.05)
    stats = loop.statistics()
    assert stats.ticks == 1200 and stats.overruns == 0
    assert stats.lateness_p50_s == pytest.approx(0.003, abs=1e-9)
    assert stats.lateness_max_s == pytest.approx(0.003, abs=1e-9)


def test_a_slow_tick_skips_missed_deadlines_and_counts_overruns() -> None:
    clock = FakeClock()
    loop = FixedRateLoop(lambda t: None, rate_hz=10, clock=clock, sleep=clock.sleep)

    def compute(t: Tick) -> None:
        clock.now += 0.35 if t.index == 3 else 0.01  # tick 3 takes 3.5 periods

    ticks = run_ticks(loop, 8, compute)
    deadlines = [round(t.deadline_s - ticks[0].deadline_s, 6) for t in ticks]
    assert deadlines == [0.0, 0.1, 0.2, 0.3, 0.7, 0.8, 0.9, 1.0]  # 0.4, 0.5, 0.6 skipped, not bunched
    stats = loop.statistics()
    assert stats.overruns == 3
    assert stats.compute_max_s == pytest.approx(0.35)
    assert stats.lateness_max_s == pytest.approx(0.0)


def test_reset_statistics_starts_a_fresh_window() -> None:
    clock = FakeClock()
    loop = FixedRateLoop(lambda t: None, rate_hz=10, clock=clock, sleep=clock.sleep)
    run_ticks(loop, 5, lambda t: setattr(clock, "now", clock.now + (0.25 if t.index == 2 else 0.0)))
    assert loop.statistics().overruns == 2
    loop.reset_statistics()
    run_ticks(loop, 3, lambda t: None)
    stats = loop.statistics()
    assert stats.ticks == 3 and stats.overruns == 0 and stats.compute_max_s == 0.0


def test_rate_outside_5_to_50_hz_is_refused() -> None:
    with pytest.raises(ValueError, match="5-50 Hz"):
        FixedRateLoop(lambda t: None, rate_hz=100)


def test_watchdog_fires_once_per_stall_and_rearms() -> None:
    clock = FakeClock()
    beat = [clock.now]
    fired: list[float] = []
    dog = Watchdog(lambda: beat[0], lambda: fired.append(clock.now), timeout_s=0.2, clock=clock)
    clock.now += 0.1
    assert not dog.check()
    clock.now += 0.15
    assert dog.check() and not dog.check()  # fired once for this stall
    beat[0] = clock.now  # the loop came back
    clock.now += 0.05
    assert not dog.check()
    clock.now += 0.3
    assert dog.check()
    assert dog.stalls == 2 and len(fired) == 2


def test_watchdog_thread_catches_a_blocked_event_loop() -> None:
    """A tick that blocks the asyncio thread (time.sleep) must still trip the watchdog thread."""
    import threading
    import time

    fired = threading.Event()

    async def main() -> None:
        loop = FixedRateLoop(lambda t: time.sleep(0.5) if t.index == 5 else None, rate_hz=50)
        dog = Watchdog(lambda: loop.last_tick_end_s, fired.set, timeout_s=0.1)
        dog.start()
        task = asyncio.create_task(loop.run())
        await asyncio.sleep(0.8)
        loop.stop()
        await task
        dog.close()
        assert loop.statistics().overruns >= 20

    asyncio.run(main())
    assert fired.is_set()
