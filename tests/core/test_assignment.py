"""Slot assignment (CAPT with the leaders' span constraint), exact closest approach, sequencing, permutation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from groundstation.core import make_formation, rotation_ne
from groundstation.core.assignment import (
    assign_slots,
    closest_approach,
    leaders_span,
    path_closest_approach,
    permute_formation,
    phase_waypoints,
    plan_path,
    plan_phases,
    squared_distances,
)
from groundstation.errors import FormationError


def _brute_force(start, goal, nominal=None, leaders=()):
    n = len(start)
    cost = squared_distances(start, goal)
    best = None
    for perm in itertools.permutations(range(n)):
        perm = np.array(perm)
        if nominal is not None and not leaders_span(nominal, leaders, perm):
            continue
        value = cost[np.arange(n), perm].sum()
        if best is None or value < best[0] - 1e-9:
            best = (value, perm)
    return best


def _sampled_closest(start, waypoints, samples=2001):
    u = np.linspace(0.0, 1.0, samples)[:, None, None]
    best, pos = np.inf, start
    for target in waypoints:
        path = pos + u * (target - pos)
        d = np.linalg.norm(path[:, :, None] - path[:, None], axis=-1)[:, *np.triu_indices(len(start), 1)]
        best = min(best, d.min())
        pos = target
    return best


def test_assignment_is_the_minimum_sum_of_squared_distances() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(2, 7))
        start, goal = rng.normal(size=(n, 2)) * 5, rng.normal(size=(n, 2)) * 5
        perm = assign_slots(start, goal)
        cost = squared_distances(start, goal)
        assert cost[np.arange(n), perm].sum() == pytest.approx(_brute_force(start, goal)[0], rel=1e-9)


def test_leaders_end_on_slots_that_span_the_plane_at_the_least_cost() -> None:
    """The 4-triangle's base is collinear: three leaders may not take it. Compared with the brute force."""
    triangle = make_formation("triangle", 4, 5.0)
    rng = np.random.default_rng(1)
    constrained = 0
    for _ in range(300):
        start = rng.uniform(-10, 10, size=(4, 2))
        goal = triangle.body_slots_m @ rotation_ne(rng.uniform(0, 2 * np.pi)).T
        perm = assign_slots(start, goal, nominal=triangle.nominal, leaders=(0, 1, 2))
        assert leaders_span(triangle.nominal, (0, 1, 2), perm)
        cost = squared_distances(start, goal)
        assert cost[np.arange(4), perm].sum() == pytest.approx(_brute_force(start, goal, triangle.nominal,
                                                                            (0, 1, 2))[0], rel=1e-9)  # fmt: skip
        constrained += not leaders_span(triangle.nominal, (0, 1, 2), assign_slots(start, goal))
    assert constrained > 20  # the constraint was binding often enough to be tested


def test_ties_keep_the_preferred_slots() -> None:
    square = make_formation("square", 4, 5.0).body_slots_m
    turned = square @ rotation_ne(np.pi / 2).T  # the same points in another order
    keep = assign_slots(square, square, prefer=np.array([0, 1, 2, 3]))
    assert keep.tolist() == [0, 1, 2, 3]
    moved = assign_slots(square, turned)
    np.testing.assert_allclose(turned[moved], square, atol=1e-12)  # every vehicle takes the slot it is on
    line = np.array([[0.0, -1.0], [0.0, 1.0]])
    assert assign_slots(np.zeros((2, 2)), line, prefer=np.array([1, 0])).tolist() == [1, 0]


def test_no_spanning_placement_is_a_formation_error() -> None:
    triangle = make_formation("triangle", 4, 5.0)
    with pytest.raises(FormationError, match="span"):
        assign_slots(np.zeros((4, 2)), triangle.body_slots_m, nominal=triangle.nominal, leaders=(0, 1))


def test_closest_approach_is_exact() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        start, goal = rng.uniform(-5, 5, size=(5, 2)), rng.uniform(-5, 5, size=(5, 2))
        exact = closest_approach(start, goal)[0]
        assert exact <= _sampled_closest(start, [goal]) + 1e-12
        assert exact == pytest.approx(_sampled_closest(start, [goal], 20001), abs=2e-3)
    swap = closest_approach(np.array([[0.0, -1.0], [0.0, 1.0]]), np.array([[0.0, 1.0], [0.0, -1.0]]))
    assert swap == (0.0, 0, 1)


def test_capt_keeps_a_clearance_between_separated_starts_and_goals() -> None:
    """Turpin et al.: starts and goals >= delta apart -> synchronised straight lines >= delta / sqrt(2) apart."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(3, 10))
        start = np.column_stack(np.unravel_index(rng.choice(100, n, replace=False), (10, 10))) * 2.0
        goal = np.column_stack(np.unravel_index(rng.choice(100, n, replace=False), (10, 10))) * 2.0 + 0.7
        perm = assign_slots(start, goal)
        assert closest_approach(start, goal[perm])[0] >= 2.0 / np.sqrt(2) - 1e-9


def test_sequenced_phases_are_clear_and_end_on_the_goals() -> None:
    rng = np.random.default_rng(4)
    found = 0
    for _ in range(400):
        start = rng.uniform(-6, 6, size=(4, 2))
        goal = rng.uniform(-6, 6, size=(4, 2))
        if min(closest_approach(start, start)[0], closest_approach(goal, goal)[0]) < 2.0:
            continue
        phases = plan_phases(start, goal, 1.5)
        if phases is None or len(phases) < 2:
            continue
        found += 1
        path = phase_waypoints(start, goal, phases)
        np.testing.assert_allclose(path[-1], goal)
        assert sorted(np.concatenate(phases).tolist()) == sorted(set(np.concatenate(phases).tolist()))
        assert path_closest_approach(start, path) >= 1.5
        assert _sampled_closest(start, path) >= 1.5 - 1e-9
    assert found > 10


def test_expansion_clears_a_change_that_no_sequence_can() -> None:
    """Triangle (follower on the base's right) to the line at the same heading: the apex's path passes 1.99 m
    from the follower's start and goal, in any order; flown expanded, the change keeps 2 m."""
    triangle, line = make_formation("triangle", 4, 5.0), make_formation("line", 4, 5.0)
    start = triangle.body_slots_m[[0, 1, 3, 2]]
    perm = assign_slots(start, line.body_slots_m, nominal=line.nominal, leaders=(0, 1, 2))
    goal = line.body_slots_m[perm]
    assert closest_approach(start, goal)[0] == pytest.approx(1.987, abs=1e-3)
    assert plan_phases(start, goal, 2.0) is None
    path, closest = plan_path(start, goal, 2.0)
    assert len(path) == 3 and closest >= 2.0
    np.testing.assert_allclose(path[-1], goal)
    assert _sampled_closest(start, path) >= 2.0 - 1e-9


def test_permuted_formation_is_the_stress_of_the_permuted_nominal() -> None:
    f = make_formation("triangle", 6, 250.0)
    perm = np.array([2, 0, 1, 5, 3, 4])
    p = permute_formation(f, perm, (0, 1, 2))
    np.testing.assert_allclose(p.nominal, f.nominal[perm])
    np.testing.assert_allclose(p.body_slots_m, f.body_slots_m[perm])
    np.testing.assert_allclose(p.stress @ np.hstack([p.nominal, np.ones((6, 1))]), 0.0, atol=1e-9)
    for i, j in itertools.combinations(range(6), 2):
        assert p.stress[i, j] == f.stress[perm[i], perm[j]]
        assert ((i, j) in p.edges) == (tuple(sorted((perm[i], perm[j]))) in f.edges)
    assert p.leaders == (0, 1, 2)
    assert permute_formation(f, np.arange(6), f.leaders) is f
    with pytest.raises(FormationError, match="affinely span"):
        permute_formation(make_formation("triangle", 4, 5.0), np.array([3, 1, 2, 0]), (0, 1, 2))
