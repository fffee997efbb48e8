"""The CPU-bound tiers (lockstep flights, Monte Carlo, safety-filter properties, fuzzing) run on one xdist worker
(``--dist loadgroup``) and, where the tests run as root (CI's container), at a lower CPU priority, so that the
real-time flights on the other workers keep their cores: on 2 cores a lockstep test beside a flight could starve
its control loop into the stall watchdog (4 missed 50 ms periods). The priority only orders who waits for the CPU
(virtual-time results do not depend on it); without root a worker could not get its priority back, so none is
lowered."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
CPU_BOUND = {"sim/test_lockstep.py", "sim/test_px4_formation.py", "core/test_safety_filter.py",
             "mission/test_fuzz.py", "engine/test_engine_on_fake_link.py"}  # fmt: skip
CPU_BOUND_NICE = 10


def _cpu_bound(item: pytest.Item) -> bool:
    return item.path.resolve().relative_to(HERE).as_posix() in CPU_BOUND


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _cpu_bound(item):
            item.add_marker(pytest.mark.xdist_group("cpu-bound"))


@pytest.fixture(autouse=True)
def _cpu_bound_yields(request: pytest.FixtureRequest) -> Iterator[None]:
    """A CPU-bound test runs at a lower priority (children inherit it); the worker's priority comes back after."""
    if not (_cpu_bound(request.node) and hasattr(os, "geteuid") and os.geteuid() == 0):
        yield
        return
    before = os.getpriority(os.PRIO_PROCESS, 0)
    os.setpriority(os.PRIO_PROCESS, 0, before + CPU_BOUND_NICE)
    try:
        yield
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)
