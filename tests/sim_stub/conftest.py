"""Fixtures: emulated swarms on free ports (stopped at teardown)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sim_stub import Swarm, free_port_blocks


@pytest.fixture
def make_swarm() -> Iterator[Callable[..., Swarm]]:
    """Start in-process swarms on free ports; all are stopped at teardown."""
    started: list[Swarm] = []

    def make(count: int = 4, **config: Any) -> Swarm:
        gcs, veh = free_port_blocks(count)
        swarm = Swarm(count=count, gcs_base_port=gcs, vehicle_base_port=veh, **config)
        started.append(swarm)
        return swarm

    yield make
    for swarm in started:
        swarm.stop()
