"""The reference generator: slots, velocities, timing, turns, changes and assignments over mission time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import yaml

from groundstation.core import make_formation, pairwise_distances, rotation_ne, slot_positions_ne
from groundstation.core.assignment import leaders_span, squared_distances
from groundstation.mission.convert import flight_plan
from groundstation.mission.reference import REFERENCE_ACCEL_FRACTION, Reference
from groundstation.mission.schema import FormationStep, Mission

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


def parse_mission(text: str) -> Mission:
    """The schema only: these tests build references that ``check`` may refuse (e.g. a line assembled from the
    emulator's default start row crosses two vehicles' paths)."""
    return Mission.model_validate(yaml.safe_load(text))


def _reference(steps: str) -> Reference:
    return Reference.from_plan(flight_plan(parse_mission(FLEET + "steps:\n" + steps)))


ACCEL = 3.0 * REFERENCE_ACCEL_FRACTION  # the default max_accel_mps2 (3 m/s^2), the share the reference uses


def _samples(ref: Reference, dt: float = 1e-3):
    t = np.arange(-1.0, ref.duration_s + 1.0, dt)
    return t, ref.sample(t)


def test_slots_are_the_core_formation_around_the_centre_and_follow_the_path() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - goto: {waypoints_ne_m: [[31, 2]], speed_mps: 3}\n")
    square = make_formation("square", 4, 5.0)
    # 30 m at 3 m/s, ramping at 1.5 m/s^2: 3 s (4.5 m) up, 7 s at 3 m/s, 3 s down
    assert ref.duration_s == pytest.approx(13.0)
    start = ref.at(0.0)
    np.testing.assert_allclose(start.slots_ne_m, slot_positions_ne(square, np.array([1.0, 2.0]), 0.0))
    np.testing.assert_allclose(start.slots_vel_ne_mps, 0.0)
    middle = ref.at(6.5)
    np.testing.assert_allclose(middle.center_ne_m, [16.0, 2.0])
    np.testing.assert_allclose(middle.slots_vel_ne_mps, np.tile([3.0, 0.0], (4, 1)))
    assert (middle.step_index, middle.step_text, middle.done) == (2, "goto (31, 2) m NE at 3 m/s", False)
    np.testing.assert_allclose(ref.at(1.5).center_vel_ne_mps, [1.5, 0.0])  # half-way up the smoothstep
    end = ref.at(14.0)
    assert end.done and np.allclose(end.center_ne_m, [31.0, 2.0]) and np.allclose(end.slots_vel_ne_mps, 0.0)


MIXED = (
    "  - formation: triangle\n  - takeoff\n"
    "  - goto: {waypoints_ne_m: [[20, 2], [20, 30]], speed_mps: 2, corner_radius_m: 6, face_path: true}\n"
    "  - formation: {shape: line, heading_deg: 45, transition_s: 6, wait: false}\n  - hold: 8\n"
    "  - goto: {waypoints_ne_m: [[30, 30], [30, 10]], speed_mps: 2, face_path: true}\n"
    "  - formation: {shape: square, heading_deg: 200, transition_s: 1}\n"
    "  - goto: {waypoints_ne_m: [[10, 10]], speed_mps: 3}\n"
    "  - formation: {shape: triangle, wait: false}\n"
    "  - goto: {waypoints_ne_m: [[0, 10]], speed_mps: 1.5}\n  - hold: 2\n"
)


def test_slot_velocities_and_accelerations_are_the_derivatives_and_velocities_never_step() -> None:
    """Every step kind (rounded and sharp corners facing the path, waited and overlapping changes, chained
    gotos, holds): finite differences of the slots give the velocities, of the velocities the accelerations,
    and the velocities are continuous."""
    ref = _reference(MIXED)
    t, samples = _samples(ref)
    h = 1e-6
    after, before = ref.sample(t + h), ref.sample(t - h)
    np.testing.assert_allclose((after.slots_ne_m - before.slots_ne_m) / (2 * h), samples.slots_vel_ne_mps,
                               atol=1e-5)  # fmt: skip
    # the accelerations, except exactly where an arc starts or ends (the centripetal term switches on there)
    switch = np.linalg.norm(after.slots_acc_ne_mps2 - before.slots_acc_ne_mps2, axis=-1).max(axis=1) > 1e-3
    arc_ends = ref._path.start_s[1:][ref._path.is_arc[1:] != ref._path.is_arc[:-1]]
    assert np.all(np.abs(t[switch][:, None] - arc_ends).min(axis=1) < 2 * h) and switch.sum() <= len(arc_ends)
    np.testing.assert_allclose(((after.slots_vel_ne_mps - before.slots_vel_ne_mps) / (2 * h))[~switch],
                               samples.slots_acc_ne_mps2[~switch], atol=1e-4)  # fmt: skip
    # the centre is the slots' centroid, except during a change flown in sequenced legs (a subset moves first:
    # the centre then follows the plan's centre, not the centroid; known, see the assignment's phases)
    sequenced = np.zeros(t.shape, dtype=bool)
    for a in ref.assignments:
        if len(a.phases) > 1:
            sequenced |= (t >= a.start_s) & (t <= a.end_s)
    np.testing.assert_allclose(samples.slots_acc_ne_mps2.mean(axis=1)[~sequenced],
                               samples.center_acc_ne_mps2[~sequenced], atol=1e-9)  # fmt: skip
    jumps = np.linalg.norm(np.diff(samples.slots_vel_ne_mps, axis=0), axis=-1)
    assert jumps.max() < 4 * ACCEL * 1e-3  # no velocity step anywhere (at most a few times accel * dt)


def test_accelerations_stay_within_the_reference_share_and_are_continuous_without_arcs() -> None:
    """Centre ramps, sharp corners (stop, turn on the spot), waited changes with a heading turn: every slot's
    acceleration is within ``REFERENCE_ACCEL_FRACTION`` of the limit and continuous (no arcs: no centripetal
    switch-on)."""
    ref = _reference(
        "  - takeoff\n  - formation: line\n"
        "  - goto: {waypoints_ne_m: [[20, 2], [20, 30], [5, 30]], speed_mps: 3, face_path: true}\n"
        "  - formation: {shape: triangle, heading_deg: 120, transition_s: 1}\n"
        "  - formation: {shape: square, heading_deg: 300}\n"
        "  - goto: {waypoints_ne_m: [[5, 31]], speed_mps: 4}\n  - hold: 1\n"
    )
    _, samples = _samples(ref)
    slot_acc, centre_acc = samples.slots_acc_ne_mps2, samples.center_acc_ne_mps2
    assert np.linalg.norm(centre_acc, axis=-1).max() <= ACCEL * 1.001
    assert np.linalg.norm(slot_acc, axis=-1).max() <= ACCEL * 1.02
    assert np.linalg.norm(slot_acc, axis=-1).max() > 0.9 * ACCEL  # the limit is used, not just respected
    assert np.linalg.norm(np.diff(slot_acc, axis=0), axis=-1).max() < 0.02  # continuous: small jerk * dt


def test_gotos_start_and_end_at_rest_unless_the_next_continues_straight_on() -> None:
    ref = _reference(
        "  - takeoff\n  - formation: square\n"
        "  - goto: {waypoints_ne_m: [[21, 2]], speed_mps: 2}\n"
        "  - formation: {shape: line, wait: false}\n"
        "  - goto: {waypoints_ne_m: [[41, 2]], speed_mps: 3}\n"  # straight on: no stop, 2 -> 3 m/s
        "  - goto: {waypoints_ne_m: [[41, 12], [51, 12]], speed_mps: 2}\n"  # a turn: stop, and at the corner
        "  - hold: 1\n  - goto: {waypoints_ne_m: [[61, 12]], speed_mps: 2}\n"
    )
    speed = [float(np.linalg.norm(ref.at(t).center_vel_ne_mps)) for t in ref.step_start_s]
    assert speed[2] == 0.0 and speed[4] == pytest.approx(2.0) and speed[5] == 0.0 and speed[7] == 0.0
    corner = ref.sample(np.linspace(ref.step_start_s[5], ref.step_end_s[5], 4001))
    at_corner = np.argmin(np.linalg.norm(corner.center_ne_m - [41.0, 12.0], axis=1))
    assert np.linalg.norm(corner.center_vel_ne_mps[at_corner]) < 0.02
    assert np.linalg.norm(ref.at(ref.duration_s).center_vel_ne_mps) == 0.0
    peak = np.linalg.norm(ref.sample(np.linspace(*ref.step_start_s[4:6], 2001)).center_vel_ne_mps, axis=1).max()
    assert peak == pytest.approx(3.0)


def test_a_short_goto_flies_a_lower_peak_speed() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - goto: {waypoints_ne_m: [[3, 2]], speed_mps: 3}\n")
    speed = np.linalg.norm(ref.sample(np.linspace(0, ref.duration_s, 4001)).center_vel_ne_mps, axis=1)
    assert speed.max() == pytest.approx(np.sqrt(2.0 * ACCEL / 1.5), rel=1e-4)  # 2 m: v^2 = L a / 1.5
    np.testing.assert_allclose(ref.at(ref.duration_s).center_ne_m, [3.0, 2.0], atol=1e-9)


def test_face_path_turns_the_formation_with_the_corner() -> None:
    ref = _reference(
        "  - takeoff\n  - formation: line\n"
        "  - goto: {waypoints_ne_m: [[20, 2], [20, 30]], speed_mps: 2, corner_radius_m: 6, face_path: true}\n"
    )
    end = ref.at(ref.duration_s)
    assert end.heading_rad == pytest.approx(np.pi / 2)  # north-bound, then east-bound: a quarter turn right
    np.testing.assert_allclose(end.center_ne_m, [20.0, 30.0], atol=1e-9)
    samples = ref.sample(np.linspace(0, ref.duration_s, 4001))
    centre_speed = np.linalg.norm(samples.center_vel_ne_mps, axis=1)
    assert centre_speed.max() == pytest.approx(2.0) and centre_speed[0] == centre_speed[-1] == 0.0
    arc = np.abs(np.linalg.norm(samples.center_ne_m - [14.0, 8.0], axis=1) - 6.0) < 1e-9
    assert arc.sum() > 100
    np.testing.assert_allclose(centre_speed[arc], 2.0)  # the arc at full speed
    # the heading follows the path direction, lagging while the rotation rate ramps (a 7.5-m line on a 6-m arc:
    # ramps over most of the arc, to keep the outer slots within the acceleration)
    direction = np.arctan2(samples.center_vel_ne_mps[arc, 1], samples.center_vel_ne_mps[arc, 0])
    assert np.abs(samples.heading_rad[arc] - direction).max() < 0.3
    assert abs(samples.heading_rad[arc][0] - direction[0]) < 0.01
    assert abs(samples.heading_rad[arc][-1] - direction[-1]) < 0.01


def test_shape_change_is_a_clear_straight_assignment_into_the_new_shape() -> None:
    ref = _reference("  - takeoff\n  - formation: square\n  - formation: line\n  - hold: 1\n")
    change = ref.assignments[1]
    assert ref.step_start_s == (0.0, 0.0, 0.0, change.end_s) and ref.duration_s == pytest.approx(change.end_s + 1)
    assert change.end_s - change.start_s >= 4.0  # transition_s, or longer for the acceleration
    samples = ref.sample(np.linspace(0.0, change.end_s, 801))
    gaps = np.array([pairwise_distances(s)[np.triu_indices(4, 1)].min() for s in samples.slots_ne_m])
    assert gaps.min() >= change.closest_m - 1e-9 and change.closest_m >= 2.0 and change.clear
    line = make_formation("line", 4, 5.0)
    slots = slot_positions_ne(line, np.array([1.0, 2.0]), 0.0)[list(change.slot_of_vehicle)]
    np.testing.assert_allclose(ref.at(change.end_s + 0.5).slots_ne_m, slots, atol=1e-12)
    assert (ref.at(1.0).shape, ref.at(change.end_s + 0.5).shape) == ("line", "line")


def test_assignments_permute_the_formation_and_its_stress_to_fleet_order() -> None:
    mission = parse_mission(FLEET + "steps:\n  - takeoff\n  - formation: triangle\n  - formation: line\n")
    # vehicle 3 (the follower) near the apex, the leaders near the base: the follower may not take the apex
    start = np.array([[1.0, -3.0], [1.0, 2.0], [1.0, 7.0], [5.3, 2.0]])
    ref = Reference.from_plan(flight_plan(mission), start_positions_ne_m=start)
    assert len(ref.assignments) == len(ref.formations) == 2
    triangle = make_formation("triangle", 4, 5.0)
    for a, formation in zip(ref.assignments, ref.formations, strict=True):
        perm = np.array(a.slot_of_vehicle)
        base = make_formation(a.shape, 4, 5.0)
        assert a.formation is formation and formation.leaders == (0, 1, 2)
        assert leaders_span(base.nominal, (0, 1, 2), perm)
        np.testing.assert_allclose(a.stress, base.stress[np.ix_(perm, perm)])
        np.testing.assert_allclose(formation.nominal, base.nominal[perm])
    first = np.array(ref.assignments[0].slot_of_vehicle)
    assert first[3] != 0  # not the apex
    goal = slot_positions_ne(triangle, np.array([1.0, 2.0]), 0.0)
    cost = squared_distances(start, goal)
    valid = [p for p in itertools.permutations(range(4)) if leaders_span(triangle.nominal, (0, 1, 2), np.array(p))]
    assert cost[np.arange(4), first].sum() == pytest.approx(min(cost[np.arange(4), p].sum() for p in valid))
    np.testing.assert_allclose(ref.at(0.0).slots_ne_m, goal[first])
    late = ref.at(ref.duration_s + 1.0)
    assert late.formation_index == 1 and ref.assignment_at(late.t_s) is ref.assignments[1]
    # without start positions, the fleet order is the slot order
    assert Reference.from_plan(flight_plan(mission)).assignments[0].slot_of_vehicle == (0, 1, 2, 3)


def test_turning_a_square_by_a_quarter_moves_no_slot() -> None:
    """Every vehicle takes the slot it is on; only the heading turns (over transition_s)."""
    ref = _reference("  - takeoff\n  - formation: square\n  - formation: {shape: square, heading_deg: 90}\n")
    change = ref.assignments[1]
    assert change.phases == () and change.rotation_rad == 0.0
    t = np.linspace(0.0, change.end_s, 101)
    samples = ref.sample(t)
    np.testing.assert_allclose(samples.slots_ne_m - samples.slots_ne_m[0], 0.0, atol=1e-12)
    assert samples.heading_rad[-1] == pytest.approx(np.pi / 2)


def test_any_sequence_of_shapes_and_headings_keeps_the_slots_apart() -> None:
    """300 seeded random sequences of square, triangle and line at random headings (and 180-degree turns) from
    random starts (20 x 20 m, >= 2 m apart), 4 vehicles at 5 m: the exact closest approach of every change is
    >= limits.min_separation_m (2 m), every leader placement spans the plane, every change ends on its formation;
    one in ten checked against a sampling of the reference."""
    rng = np.random.default_rng(2024)
    mission = parse_mission(FLEET + "steps:\n  - formation: square\n")
    shapes = ("square", "triangle", "line")
    closest, turns = np.inf, 0
    for trial in range(300):
        steps, heading = [], float(rng.integers(360))
        for _ in range(7):
            heading = (heading + 180.0) % 360 if rng.random() < 0.25 else float(rng.integers(360))
            steps.append(FormationStep(shape=str(rng.choice(shapes)), heading_deg=heading))
        while True:
            start = rng.uniform(-10.0, 10.0, size=(4, 2)) + [1.0, 2.0]
            if pairwise_distances(start)[np.triu_indices(4, 1)].min() >= 2.0:
                break
        ref = Reference.from_plan(flight_plan(mission.model_copy(update={"steps": steps})), start_positions_ne_m=start)
        for previous, a in itertools.pairwise(ref.assignments):
            turns += abs(abs(a.heading_rad - previous.heading_rad) - np.pi) < 1e-9
            assert a.clear and a.closest_m >= 2.0
            base = make_formation(a.shape, 4, 5.0)
            assert leaders_span(base.nominal, (0, 1, 2), np.array(a.slot_of_vehicle))
            end = ref.at(a.end_s)
            expected = base.body_slots_m @ rotation_ne(a.heading_rad).T + [1.0, 2.0]
            np.testing.assert_allclose(end.slots_ne_m, expected[list(a.slot_of_vehicle)], atol=1e-9)
            closest = min(closest, a.closest_m)
        if trial % 10 == 0:
            slots = ref.sample(np.arange(0.0, ref.duration_s + 0.01, 0.01)).slots_ne_m
            gaps = np.linalg.norm(slots[:, :, None] - slots[:, None], axis=-1)[:, *np.triu_indices(4, 1)]
            assert gaps.min() >= min(a.closest_m for a in ref.assignments[1:]) - 1e-9
    assert closest >= 2.0 and turns > 100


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
        for name in ("slots_ne_m", "slots_vel_ne_mps", "slots_acc_ne_mps2", "center_ne_m", "center_vel_ne_mps",
                     "center_acc_ne_mps2", "heading_rad"):
            np.testing.assert_allclose(
                getattr(one, name), getattr(many, name)[0], rtol=0, atol=1e-12, err_msg=name
            )
        assert one.formation is ref.formations[int(many.formation_index[0])]
        assert one.step_index == many.step_index[0] and one.step_text == ref.step_texts[one.step_index]
        assert one.done == (t >= ref.duration_s) and one.t_s == t
