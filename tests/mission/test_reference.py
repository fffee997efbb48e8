"""The reference generator: slots, velocities, timing, turns and blends over mission time."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core import make_formation, pairwise_distances, slot_positions_ne
from groundstation.mission.loader import parse_mission
from groundstation.mission.reference import Reference

FLEET = """
name: ref
spacing_m: 5
limits: {transition_s: 4}
start_center_ne_m: [1, 2]
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
"""


def _reference(steps: str) -> Reference:
    return Reference.from_mission(parse_mission(FLEET + "steps:\n" + steps))


def test_slots_are_the_core_formation_around_the_centre_and_follow_the_path() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - goto: {waypoints_ne_m: [[31, 2]], speed_mps: 3}\n")
    square = make_formation("square", 4, 5.0)
    assert ref.duration_s == pytest.approx(10.0)
    start = ref.at(0.0)
    np.testing.assert_allclose(start.slots_ne_m, slot_positions_ne(square, np.array([1.0, 2.0]), 0.0))
    middle = ref.at(5.0)
    np.testing.assert_allclose(middle.center_ne_m, [16.0, 2.0])
    np.testing.assert_allclose(middle.slots_vel_ne_mps, np.tile([3.0, 0.0], (4, 1)))
    assert (middle.step_index, middle.step_text, middle.done) == (2, "goto (31, 2) m NE at 3 m/s", False)
    end = ref.at(12.0)
    assert end.done and np.allclose(end.center_ne_m, [31.0, 2.0]) and np.allclose(end.slots_vel_ne_mps, 0.0)


def test_slot_velocities_are_the_derivatives_of_the_slots() -> None:
    ref = _reference(
        "  - formation: triangle\n  - takeoff\n"
        "  - goto: {waypoints_ne_m: [[20, 2], [20, 30]], speed_mps: 2, corner_radius_m: 6, face_path: true}\n"
        "  - formation: {shape: line, heading_deg: 45, transition_s: 6, wait: false}\n  - hold: 8\n"
    )
    t = np.linspace(0.0, ref.duration_s, 40001)
    samples = ref.sample(t)
    numeric = np.gradient(samples.slots_ne_m, t, axis=0)
    jumps = np.linalg.norm(np.diff(samples.slots_vel_ne_mps, axis=0), axis=-1).max(axis=1) > 1e-2
    smooth = ~(np.concatenate([[True], jumps]) | np.concatenate([jumps, [True]]))
    np.testing.assert_allclose(numeric[smooth], samples.slots_vel_ne_mps[smooth], atol=2e-3)


def test_face_path_turns_the_formation_with_the_corner() -> None:
    ref = _reference(
        "  - takeoff\n  - formation: line\n"
        "  - goto: {waypoints_ne_m: [[20, 2], [20, 30]], speed_mps: 2, corner_radius_m: 6, face_path: true}\n"
    )
    end = ref.at(ref.duration_s)
    assert end.heading_rad == pytest.approx(np.pi / 2)  # north-bound, then east-bound: a quarter turn right
    np.testing.assert_allclose(end.center_ne_m, [20.0, 30.0], atol=1e-9)
    centre_speed = np.linalg.norm(ref.sample(np.linspace(0, ref.duration_s - 1e-6, 500)).center_vel_ne_mps, axis=1)
    np.testing.assert_allclose(centre_speed, 2.0)


def test_shape_change_blends_into_the_new_shape_and_slots_never_meet() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - formation: line\n  - hold: 1\n")
    assert ref.step_start_s == (0.0, 0.0, 0.0, 4.0) and ref.duration_s == pytest.approx(5.0)
    samples = ref.sample(np.linspace(0.0, 4.0, 801))
    gaps = np.array([pairwise_distances(s)[np.triu_indices(4, 1)].min() for s in samples.slots_ne_m])
    assert gaps.min() > 0.2 * 5.0
    line = make_formation("line", 4, 5.0)
    np.testing.assert_allclose(ref.at(4.5).slots_ne_m, slot_positions_ne(line, np.array([1.0, 2.0]), 0.0))
    assert (ref.at(1.0).shape, ref.at(4.5).shape) == ("line", "line")


def test_at_matches_sample() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - goto: {waypoints_ne_m: [[10, 10]], speed_mps: 1}\n")
    one = ref.at(3.3)
    many = ref.sample(np.array([3.3]))
    np.testing.assert_allclose(one.slots_ne_m, many.slots_ne_m[0])
    np.testing.assert_allclose(one.slots_vel_ne_mps, many.slots_vel_ne_mps[0])


def test_at_equals_sample_across_every_step_kind() -> None:
    """The single-time path gives ``sample([t])``: takeoff, blends (waited, overlapping, turning), sharp and
    rounded corners with and without face_path, holds, land and rtl, at their boundaries and in between."""
    ref = _reference(
        "  - takeoff\n  - formation: {shape: triangle, heading_deg: 30}\n"
        "  - goto: {waypoints_ne_m: [[20, 2], [20, 30], [0, 30]], speed_mps: 2, corner_radius_m: 6,"
        " face_path: true}\n"
        "  - formation: {shape: line, heading_deg: 45, transition_s: 6, wait: false}\n  - hold: 3\n"
        "  - formation: {shape: square, transition_s: 2}\n"
        "  - goto: {waypoints_ne_m: [[0, 0], [-10, 5]], speed_mps: 3}\n"
        "  - goto: {waypoints_ne_m: [[-20, 5], [-20, 20]], speed_mps: 1.5, corner_radius_m: 4}\n"
        "  - land\n  - hold: 2\n  - rtl\n"
    )
    boundaries = [*ref.step_start_s, *ref.step_end_s, *ref._blends.start_s, *ref._path.start_s]
    grid = np.linspace(-1.0, ref.duration_s + 1.0, 1501)
    times = np.concatenate([grid, boundaries, np.add(boundaries, 1e-9)])
    for t in times:
        one, many = ref.at(t), ref.sample(np.array([t]))
        for name in ("slots_ne_m", "slots_vel_ne_mps", "center_ne_m", "center_vel_ne_mps", "heading_rad"):
            np.testing.assert_allclose(
                getattr(one, name), getattr(many, name)[0], rtol=0, atol=1e-12, err_msg=name
            )
        assert one.formation is ref.formations[int(many.formation_index[0])]
        assert one.step_index == many.step_index[0] and one.step_text == ref.step_texts[one.step_index]
        assert one.done == (t >= ref.duration_s) and one.t_s == t
