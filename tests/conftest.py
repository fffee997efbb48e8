"""The CPU-bound tiers (lockstep flights, Monte Carlo, safety-filter properties, fuzzing) run on one xdist worker
(``--dist loadgroup``) and, where the tests run as root (CI's container), at a lower CPU priority, so that the
real-time flights on the other workers keep their cores: on 2 cores a lockstep test beside a flight could starve
its control loop into the stall watchdog (4 missed 50 ms periods). The priority only orders who waits for the CPU
(virtual-time results do not depend on it); without root a worker could not get its priority back, so none is
lowered.

Each xdist worker, and every process it starts, draws free UDP ports from its own slice of the range (see
``_own_port_range``).

The emulator's numba kernels are compiled once, in the controlling process before any worker starts
(``pytest_configure``; the safety filter's compile when this module imports the station), so the workers and every
emulator process load them from numba's on-disk cache instead of each compiling them (~6 s of CPU) at once."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from groundstation.headless import SIM_PORTS_ENV
from sim_stub.geo import Geodetic, ned_to_geodetic
from sim_stub.kinematics import compile_kernels
from sim_stub.ports import DEFAULT_RANGE, RANGE_ENV

HERE = Path(__file__).resolve().parent
CPU_BOUND = {"sim/test_lockstep.py", "sim/test_px4_formation.py", "core/test_safety_filter.py",
             "mission/test_fuzz.py", "engine/test_engine_on_fake_link.py"}  # fmt: skip
CPU_BOUND_NICE = 10


def _own_port_range() -> None:
    """This xdist worker's slice of the free-port range, for sim_stub's picker and ``fly --sim``'s (its children
    inherit it). A block found free may stay unbound for minutes -- a module's emulator sends to ground ports that
    a station binds only during each test -- and another worker found it free too and bound it (CI: five tests of
    tests/link/test_fleet.py, "UDP port 31373 ... is already in use by another program")."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw"):
        return
    count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    index = int(worker[2:]) % count  # a replaced worker gets a new id
    low, high = DEFAULT_RANGE
    width = (high - low) // count
    os.environ[RANGE_ENV] = os.environ[SIM_PORTS_ENV] = f"{low + index * width}-{low + (index + 1) * width}"


_own_port_range()


def pytest_configure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput"):  # the controlling process (or a run without xdist)
        compile_kernels()
        ned_to_geodetic(np.zeros((1, 3)), Geodetic(0.0, 0.0, 0.0))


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
