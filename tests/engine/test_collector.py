"""While formation setpoints stream, no full garbage collection pauses the process (the control loop, the
watchdog and MAVSDK's callbacks with it), young garbage is still reclaimed, and automatic collection is back
once the formation stops. The real Station on the fake link (tests/fakelink.py), in virtual time."""

from __future__ import annotations

import asyncio
import gc
import weakref
from typing import Any

from groundstation.engine.state import Event
from groundstation.engine.station import Station
from tests.engine.test_engine_on_fake_link import fly, in_the_air
from tests.fakelink import FakeFleet

GROWTH = 20_000  # long-lived objects added per 0.1 s of flight: CPython alone would run full collections


class _Cycle:
    """An object in a reference cycle with itself: only the cyclic collector reclaims it."""

    def __init__(self) -> None:
        self.me = self


def test_a_flight_that_grows_the_heap_runs_no_full_collection_yet_reclaims_young_cycles() -> None:
    full_collections: list[bool] = []  # one entry per full collection: True when formation setpoints streamed
    streaming = [False]
    reclaimed: list[int] = []

    def watch(phase: str, info: dict[str, Any]) -> None:
        if phase == "start" and info["generation"] == 2:
            full_collections.append(streaming[0])

    async def scenario(station: Station, fleet: FakeFleet, events: list[Event]) -> tuple[bool, int, bool]:
        await in_the_air(station)
        await station.start_formation()
        streaming[0] = station.snapshot().formation_active
        assert streaming[0], "the formation did not start"
        kept: list[list[int]] = []
        for k in range(30):  # 3 s of flight
            kept.extend([i] for i in range(GROWTH))
            cycle = _Cycle()
            weakref.finalize(cycle, reclaimed.append, k)
            del cycle
            await asyncio.sleep(0.1)
        in_flight, reclaimed_in_flight = gc.isenabled(), len(reclaimed)
        await station.stop_formation()
        streaming[0] = station.snapshot().formation_active
        return in_flight, reclaimed_in_flight, gc.isenabled()

    assert gc.isenabled()
    gc.callbacks.append(watch)
    try:
        (enabled_in_flight, reclaimed_in_flight, enabled_after), _, _ = fly(scenario)
    finally:
        gc.callbacks.remove(watch)
    while_streaming = sum(full_collections)  # each entry: did setpoints stream during that full collection
    assert while_streaming == 0, full_collections
    assert not enabled_in_flight and enabled_after and gc.isenabled()
    assert reclaimed_in_flight >= 25, reclaimed  # the last ones may still be young when the formation stops
