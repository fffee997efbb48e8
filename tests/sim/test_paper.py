"""The paper's six-vehicle run (missions/paper-6uav.yaml, Section 6.1.1), judged on the simulated states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from groundstation.core import make_formation, pairwise_distances
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from groundstation.mission.reference import Reference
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
    leaders = run.slots_ne_m[:, run.leader_mask]
    assert np.linalg.norm(leaders[:, :, None] - run.obstacles.centers_ne_m, axis=-1).min() > 300.0


def test_separation_stays_above_the_missions_minimum(run: SimulationResult) -> None:
    assert run.metrics.min_separation_m > load_mission(PAPER).limits.min_separation_m  # 50 m


def test_no_two_vehicles_come_closer_than_200_m(run: SimulationResult) -> None:
    """The triangle-to-line change keeps the vehicles' order (the slots stay >= 216.5 m apart) and the outer
    followers have room to give way to the obstacles: the whole run stays above 200 m (a mirrored line made
    vehicles 2 and 3 swap sides: 83 m)."""
    assert run.metrics.min_separation_m >= 200.0


def test_the_triangle_to_line_change_keeps_the_order() -> None:
    mission = load_mission(PAPER)
    reference = Reference.from_plan(flight_plan(mission), start_positions_ne_m=mission.simulation.initial_positions_ne_m)
    triangle, line = reference.assignments
    assert triangle.slot_of_vehicle == line.slot_of_vehicle == (0, 1, 2, 3, 4, 5)  # from Table 2: i on slot i
    assert (triangle.shape, line.shape) == ("triangle", "line")
    assert line.phases == ((0, 1, 2, 3, 4, 5),) and line.rotation_rad == 0.0
    assert line.closest_m == pytest.approx(250.0 * np.sqrt(3.0) / 2.0)
    across = [f.body_slots_m[:, 1] for f in (triangle.formation, line.formation)]  # body y: left to right
    assert np.argsort(across[1], kind="stable").tolist() == [3, 1, 0, 4, 2, 5]  # vehicles 4, 2, 1, 5, 3, 6
    left = across[0][:, None] < across[0][None, :] - 1e-9
    assert np.all((across[1][:, None] < across[1][None, :])[left])  # whoever was left of another stays left
    np.testing.assert_allclose(line.stress, triangle.stress)  # the paper's stress (Table 1) throughout


def test_the_formation_flies_on_without_stopping_from_the_first_goto_to_the_target() -> None:
    """The three gotos continue each other (the line change does not wait; the turn starts with its arc)."""
    reference = Reference.from_plan(flight_plan(load_mission(PAPER)))
    np.testing.assert_allclose(reference.step_start_speed_mps, [0, 0, 0, 45, 45, 45, 0], atol=1e-9)
    t = np.arange(0.0, reference.duration_s, 0.05)
    speed = np.linalg.norm(reference.sample(t).center_vel_ne_mps, axis=1)
    assert speed[(t > 5.0) & (t < reference.duration_s - 5.0)].min() == pytest.approx(45.0)


def test_final_line_holds_the_distances_the_stress_matrix_implies(run: SimulationResult) -> None:
    implied = pairwise_distances(make_formation("line", 6, 250.0).body_slots_m)[0]
    final = np.array(run.metrics.final_distance_from_1_m)
    np.testing.assert_allclose(final, implied, atol=5.0)
    np.testing.assert_allclose(final, [0, 250, 500, 500, 250, 1000], atol=5.0)  # Fig. 10a, but 6 at 1000 m


def test_the_formation_reaches_the_target_moving_at_the_leader_speed(run: SimulationResult) -> None:
    assert run.metrics.time_to_target_s is not None
    assert run.metrics.final_slot_error_m < 5.0
    np.testing.assert_allclose(np.linalg.norm(run.vel_ne_mps[-1], axis=-1), 45.0, atol=1.0)
    # the run ends as the centre passes the target (7550, 4975), before the reference brakes beyond it
    np.testing.assert_allclose(run.slots_ne_m[-1].mean(axis=0), [7550.0, 4975.0], atol=1.0)


def test_follower_speeds_respect_table_4(run: SimulationResult) -> None:
    low, high = run.metrics.follower_speed_mps
    assert 8.0 - 1e-6 <= low and high <= 62.0 + 1e-6
