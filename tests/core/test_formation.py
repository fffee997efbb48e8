"""Formation shapes, slots, leaders and user-facing errors."""

import numpy as np
import pytest

from groundstation.core import make_formation, slot_positions_ne, slot_velocities_ne
from groundstation.errors import FormationError


def test_line_of_four_is_evenly_spaced_abreast():
    f = make_formation("line", 4, 5.0)
    slots = slot_positions_ne(f, [100.0, -20.0], 0.0)
    assert np.allclose(slots[:, 0], 100.0)  # abreast: perpendicular to the heading (north)
    east = np.sort(slots[:, 1])
    assert np.allclose(np.diff(east), 5.0)
    assert np.isclose(east.mean(), -20.0)


def test_paper_six_line_distances_are_what_the_maths_gives():
    # Table 1's graph flattened: 250, 500, 500, 250 m from vehicle 1 forces vehicle 6 to 1000 m (paper says 750).
    f = make_formation("line", 6, 250.0)
    slots = slot_positions_ne(f, [0.0, 0.0], 0.3)
    dist = np.linalg.norm(slots - slots[0], axis=1)
    assert np.allclose(dist, [0, 250, 500, 500, 250, 1000])
    assert np.allclose(make_formation("triangle", 6, 250.0).stress, f.stress)


def test_triangle_six_is_the_paper_triangle():
    f = make_formation("triangle", 6, 10.0)
    slots = slot_positions_ne(f, [0.0, 0.0], 0.0)
    assert np.argmax(slots[:, 0]) == 0  # apex in front (north)
    assert np.isclose(slots[1, 0], slots[2, 0]) and slots[1, 1] < slots[2, 1]
    assert np.allclose(slots[3:, 0], slots[3, 0]) and slots[3, 1] < slots[4, 1] < slots[5, 1]
    for i, j in f.edges:
        assert np.linalg.norm(slots[i] - slots[j]) > 9.99


def test_square_has_four_corners():
    slots = slot_positions_ne(make_formation("square", 4, 8.0), [0.0, 0.0], 0.0)
    assert np.allclose(np.abs(slots), 4.0)


def test_heading_rotates_forward_to_east_and_scale_stretches():
    f = make_formation("triangle", 4, 4.0)
    north = slot_positions_ne(f, [0.0, 0.0], 0.0)
    east = slot_positions_ne(f, [0.0, 0.0], np.pi / 2, scale=2.0)
    assert np.argmax(east[:, 1]) == 0  # apex points east
    assert np.allclose(east, 2.0 * np.column_stack([-north[:, 1], north[:, 0]]))
    assert np.allclose(east.mean(axis=0), 0.0)


def test_slot_velocities_match_finite_differences():
    f = make_formation("triangle", 6, 5.0)
    center, vel, h, h_rate, s, s_rate, dt = (
        np.array([3.0, 4.0]),
        np.array([1.0, -2.0]),
        0.4,
        0.2,
        1.5,
        -0.1,
        1e-6,
    )

    def at(t):
        return slot_positions_ne(f, center + vel * t, h + h_rate * t, s + s_rate * t)

    fd = (at(dt) - at(-dt)) / (2 * dt)
    assert np.allclose(slot_velocities_ne(f, vel, h, h_rate, s, s_rate), fd, atol=1e-6)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("triangle", 5, 1.0), "triangle needs 4 or 6 vehicles, got 5"),
        (("square", 6, 1.0), "square needs a square number of vehicles"),
        (("line", 3, 1.0), "line needs at least 4 vehicles, got 3"),
        (("hexagon", 6, 1.0), "unknown formation shape 'hexagon'"),
        (("line", 4, 0.0), "spacing must be a positive number"),
        (("line", 4, float("nan")), "spacing must be a positive number"),
        (("line", 4.5, 1.0), "number of vehicles must be an integer"),
    ],
)
def test_bad_formation_is_one_clear_error(args, message):
    with pytest.raises(FormationError, match=message):
        make_formation(*args)


def test_leaders_must_span_the_plane():
    with pytest.raises(FormationError, match=r"leaders \[3, 4, 5\] do not affinely span"):
        make_formation("triangle", 6, 1.0, leaders=(3, 4, 5))
    with pytest.raises(FormationError, match="distinct vehicle indices"):
        make_formation("triangle", 6, 1.0, leaders=(0, 0, 9))
    f = make_formation("triangle", 6, 1.0, leaders=(0, 3, 5))
    assert f.leaders == (0, 3, 5) and f.leader_mask.tolist() == [True, False, False, True, False, True]
