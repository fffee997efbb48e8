"""Section 6.1.2: without the rotational force the follower stalls in front of the obstacle(s); with it, it
reaches its slot without entering a collision radius."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from groundstation.mission.loader import load_mission
from groundstation.sim import simulate

MISSIONS = Path(__file__).parents[2] / "missions"


@pytest.mark.parametrize("name", ["local-minimum-single", "local-minimum-double"])
def test_rotational_force_frees_the_trapped_follower(name: str) -> None:
    mission = load_mission(MISSIONS / f"{name}.yaml")
    stuck = simulate(mission, rotation=False)
    free = simulate(mission)
    obstacle_north_m = max(o.north_m for o in mission.obstacles)
    assert stuck.metrics.time_to_target_s is None
    assert stuck.pos_ne_m[-1, 3, 0] < obstacle_north_m  # still on the start side of the obstacle
    assert np.linalg.norm(stuck.vel_ne_mps[-1, 3]) < 0.05  # and not moving: a stall, not a slow escape
    assert free.metrics.time_to_target_s is not None
    assert free.metrics.final_slot_error_m < mission.simulation.target_tolerance_m
    assert free.metrics.collisions == 0
