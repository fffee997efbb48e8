"""APF repulsion, rotational force and separation: gradients, ranges, directions."""

import numpy as np
import pytest

from groundstation.core import (
    Obstacles,
    repulsion,
    repulsion_potential,
    rotational_force,
    separation_force,
    separation_potential,
)
from groundstation.errors import FormationError

OBS = Obstacles(np.array([[0.0, 0.0], [30.0, 10.0]]), np.array([2.0, 5.0]), np.array([10.0, 20.0]))


def _fd_gradient(f, pos, h=1e-6):
    grad = np.zeros_like(pos)
    for i in range(pos.shape[0]):
        for k in range(2):
            d = np.zeros_like(pos)
            d[i, k] = h
            grad[i, k] = (f(pos + d) - f(pos - d)) / (2 * h)
    return grad


def test_repulsion_is_negative_gradient_of_potential():
    rng = np.random.default_rng(1)
    pos = np.vstack([rng.uniform(-10, 10, (20, 2)), rng.uniform(15, 45, (20, 2))])
    pos = pos[
        np.min(np.linalg.norm(pos[:, None] - OBS.centers_ne_m, axis=2) - OBS.collision_radius_m, axis=1) > 0.5
    ]
    grad = _fd_gradient(lambda p: repulsion_potential(p, OBS, 30.0).sum(), pos)
    force = repulsion(pos, OBS, 30.0)
    assert np.abs(force).max() > 1.0  # the sample really is inside the bands
    assert np.allclose(force, -grad, rtol=1e-5, atol=1e-4)


def test_repulsion_zero_outside_detection_and_pushes_away():
    far = np.array([[10.01, 0.0], [0.0, -10.5], [30.0, 30.5]])
    assert np.all(repulsion(far, OBS, 30.0) == 0.0)
    assert np.all(repulsion_potential(far, OBS, 30.0) == 0.0)
    near = np.array([[-6.0, 0.0]])
    f = repulsion(near, OBS, 30.0)
    assert f[0, 0] < 0 and abs(f[0, 1]) < 1e-12  # away from the axis
    # Scale-aware: the same relative position in a 100x larger world gets the same force.
    big = Obstacles(OBS.centers_ne_m * 100, OBS.collision_radius_m * 100, OBS.influence_radius_m * 100)
    assert np.allclose(repulsion(near * 100, big, 30.0), f)


def test_repulsion_unbounded_toward_collision_radius():
    dists = 2.0 + np.array([1.0, 0.1, 0.01, 0.001])
    mags = np.linalg.norm(repulsion(np.column_stack([dists, np.zeros(4)]), OBS, 30.0), axis=1)
    assert np.all(np.diff(mags) > 0) and mags[-1] > 1e6


def test_rotational_force_is_tangent_and_bounded_by_eta():
    pos = np.array([[-4.0, 1.0], [0.0, 7.0], [3.0, -3.0]])
    one = Obstacles(np.zeros((1, 2)), np.array([2.0]), np.array([10.0]))
    rot = rotational_force(pos, np.full((3, 2), 50.0), one, 30.0, 0.05, 1.0)
    rep = repulsion(pos, one, 30.0)
    assert np.allclose(np.einsum("nk,nk->n", rot, pos), 0.0)  # perpendicular to the radius
    assert np.allclose(np.linalg.norm(rot, axis=1), 0.05 * np.linalg.norm(rep, axis=1))
    # Clockwise seen from above (north up, east right): a north offset is pushed east, and so on.
    assert np.all(pos[:, 0] * rot[:, 1] - pos[:, 1] * rot[:, 0] > 0)
    off = rotational_force(pos, np.full((3, 2), 50.0), one, 30.0, 0.05, 0.5)  # active within 5 m only
    assert np.allclose(off[0], rot[0]) and np.all(off[1] == 0) and np.allclose(off[2], rot[2])


def test_paper_rule_turns_toward_target_side():
    one = Obstacles(np.zeros((1, 2)), np.array([2.0]), np.array([10.0]))
    pos = np.array([[-5.0, 0.0], [-5.0, 0.0]])
    targets = np.array([[20.0, 5.0], [20.0, -5.0]])  # east of the obstacle, then west of it
    rot = rotational_force(pos, targets, one, 30.0, 0.05, 1.0, rule="paper")
    assert rot[0, 1] > 0 and rot[1, 1] < 0
    with pytest.raises(FormationError, match="unknown rotation rule"):
        rotational_force(pos, targets, one, 30.0, 0.05, 1.0, rule="sideways")


def test_separation_is_gradient_and_short_range():
    pos = np.array([[0.0, 0.0], [1.8, 0.4], [0.3, 2.2], [20.0, 20.0]])
    grad = _fd_gradient(lambda p: separation_potential(p, 1.0, 3.0, 30.0), pos)
    force = separation_force(pos, 1.0, 3.0, 30.0)
    assert np.allclose(force, -grad, rtol=1e-5, atol=1e-4)
    assert np.all(force[3] == 0) and np.linalg.norm(force[0]) > 1.0


def test_bad_obstacles_are_refused():
    with pytest.raises(FormationError, match="influence > collision"):
        Obstacles(np.zeros((1, 2)), np.array([5.0]), np.array([5.0]))
    assert len(Obstacles.empty()) == 0
