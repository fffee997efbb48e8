"""The CPU-bound tiers (lockstep flights, Monte Carlo, safety-filter properties, fuzzing) run on one xdist worker
(``--dist loadgroup``), so that the real-time flights on the others keep a core: on 2 cores a lockstep test beside a
flight could starve its control loop into the stall watchdog."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
CPU_BOUND = {"sim/test_lockstep.py", "sim/test_px4_formation.py", "core/test_safety_filter.py",
             "mission/test_fuzz.py", "engine/test_engine_on_fake_link.py"}  # fmt: skip


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.resolve().relative_to(HERE).as_posix() in CPU_BOUND:
            item.add_marker(pytest.mark.xdist_group("cpu-bound"))
