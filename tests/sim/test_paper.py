"""The paper's six-vehicle run (missions/paper-6uav.yaml, Section 6.1.1), judged on the simulated states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from groundstation.core import make_formation, pairwise_distances
from groundstation.mission.loader import load_mission
from groundstation.sim import SimulationResult, simulate

PAPER = Path(__file__).parents[2] / "missions" / "paper-6uav.yaml"


@pytest.fixture(scope="module")
def run() -> SimulationResult:
    return simulate(load_mission(PAPER))


def test_no_vehicle_enters_a_collision_radius(run: SimulationResult) -> None:
    assert run.metrics.collisions == 0
    assert np.all(np.array(run.metrics.min_obstacle_distance_m) > run.obstacles.collision_radius_m)


def test_followers_feel_every_obstacle(run: SimulationResult) -> None:
    """Someone passes through each influence band (the point of the paper), yet leaders' slots stay clear."""
    assert np.all(np.array(run.metrics.min_obstacle_distance_m) < run.obstacles.influence_radius_m)


def test_separation_stays_above_the_missions_minimum(run: SimulationResult) -> None:
    assert run.metrics.min_separation_m > load_mission(PAPER).limits.min_separation_m  # 50 m


def test_final_line_holds_the_distances_the_stress_matrix_implies(run: SimulationResult) -> None:
    implied = pairwise_distances(make_formation("line", 6, 250.0).body_slots_m)[0]
    final = np.array(run.metrics.final_distance_from_1_m)
    np.testing.assert_allclose(final, implied, atol=5.0)
    np.testing.assert_allclose(final, [0, 250, 500, 500, 250, 1000], atol=5.0)  # Fig. 10a, but 6 at 1000 m


def test_the_formation_reaches_the_target_moving_at_the_leader_speed(run: SimulationResult) -> None:
    assert run.metrics.time_to_target_s is not None
    assert run.metrics.final_slot_error_m < 5.0
    np.testing.assert_allclose(np.linalg.norm(run.vel_ne_mps[-1], axis=-1), 45.0, atol=1.0)


def test_follower_speeds_respect_table_4(run: SimulationResult) -> None:
    low, high = run.metrics.follower_speed_mps
    assert 8.0 - 1e-6 <= low and high <= 62.0 + 1e-6
