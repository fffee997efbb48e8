"""The control step: parameters, vectorised == plain loop, consensus, trap escapes, safety net, clamps."""

import numpy as np
import pytest

from groundstation.core import (
    ControlParams,
    Obstacles,
    control_accel,
    integrate,
    make_formation,
    slot_positions_ne,
    velocity_command,
)
from groundstation.errors import FormationError


def _reference_accel(pos, vel, slots, slot_vel, formation, obstacles, p):
    """Plain-loop transcription of eqs. (4), (8), (10), (13), (16) with the documented decisions."""
    n = pos.shape[0]
    out = np.zeros((n, 2))
    w = -formation.stress
    for i in range(n):
        ep, ev = pos[i] - slots[i], vel[i] - slot_vel[i]
        if i in formation.leaders:
            track = -(p.leader_kp * ep + p.leader_kv * ev)
        else:
            track = np.zeros(2)
            for j in range(n):
                if j != i:
                    track -= w[i, j] * (
                        p.kp * (ep - (pos[j] - slots[j])) + p.kv * (ev - (vel[j] - slot_vel[j]))
                    )
        track = track / p.mass_kg
        if np.linalg.norm(track) > p.a_max_mps2:
            track *= p.a_max_mps2 / np.linalg.norm(track)
        extra = np.zeros(2)
        for m in range(len(obstacles)):
            d_vec = pos[i] - obstacles.centers_ne_m[m]
            d = np.linalg.norm(d_vec)
            rc, ri = obstacles.collision_radius_m[m], obstacles.influence_radius_m[m]
            s = max((d - rc) / (ri - rc), 1e-3)
            if s < 1:
                mag = p.beta1 * (1 / s - 1) ** 2
                unit = d_vec / d
                extra += mag * unit
                if d <= p.eta1 * ri:
                    tangent = np.array([-unit[1], unit[0]])  # clockwise
                    to_target = slots[i] - pos[i]
                    if p.rotation_rule == "counterclockwise" or (
                        p.rotation_rule == "paper" and tangent @ to_target < 0
                    ):
                        tangent = -tangent
                    extra += p.zeta1 * mag * tangent
        for j in range(n):
            d_vec = pos[i] - pos[j]
            d = np.linalg.norm(d_vec)
            if j != i and d < p.separation_influence_m:
                s = max((d - p.separation_min_m) / (p.separation_influence_m - p.separation_min_m), 1e-3)
                extra += p.separation_gain * (1 / s - 1) ** 2 * d_vec / d
        total = track + extra / p.mass_kg
        if np.linalg.norm(total) > p.a_max_mps2:
            total *= p.a_max_mps2 / np.linalg.norm(total)
        out[i] = total
    return out


@pytest.mark.parametrize(
    ("shape", "n", "m", "rule"),
    [
        ("triangle", 6, 4, "clockwise"),
        ("triangle", 6, 4, "paper"),
        ("square", 16, 20, "clockwise"),
        ("square", 81, 3, "counterclockwise"),
    ],  # dense, per-obstacle, sparse obstacle pairs, low-rank + k-d tree
)
def test_vectorised_step_equals_plain_loop(shape, n, m, rule):
    rng = np.random.default_rng(n + m)
    f = make_formation(shape, n, 5.0)
    obstacles = Obstacles(rng.uniform(-10, 10, (m, 2)), np.full(m, 1.0), np.full(m, 6.0))
    params = ControlParams(
        a_max_mps2=40.0, mass_kg=1.7, rotation_rule=rule, eta1=0.8 if rule == "paper" else 1.0
    )
    span = 12 if n < 20 else 25
    for _ in range(20 if n < 20 else 3):
        pos, vel = rng.uniform(-span, span, (n, 2)), rng.normal(size=(n, 2))
        slots, slot_vel = slot_positions_ne(f, rng.normal(size=2), rng.uniform(0, 6)), rng.normal(size=(n, 2))
        got = control_accel(pos, vel, slots, slot_vel, f, obstacles, params)
        want = _reference_accel(pos, vel, slots, slot_vel, f, obstacles, params)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(("shape", "n"), [("triangle", 6), ("square", 9), ("line", 4)])
def test_followers_converge_to_slots_from_random_starts(shape, n):
    rng = np.random.default_rng(n)
    f = make_formation(shape, n, 6.0)
    params = ControlParams()
    slots = slot_positions_ne(f, [50.0, 20.0], 0.7)
    pos = slots + rng.uniform(-25, 25, (n, 2))
    pos[list(f.leaders)] = slots[list(f.leaders)]
    vel, zero = np.zeros((n, 2)), np.zeros((n, 2))
    for _ in range(3000):  # 150 s at 20 Hz
        acc = control_accel(pos, vel, slots, zero, f, Obstacles.empty(), params)
        pos, vel = integrate(pos, vel, acc, 0.05, params, f.leader_mask)
    assert np.abs(pos - slots).max() < 0.05
    assert np.abs(vel).max() < 0.05


def _fly_leader(obstacles, params, steps=4000, dt=0.02):
    """Leader 0 of a 4-triangle flies from (-15, 0) to a slot at (15, 0) straight behind the obstacles; the other
    vehicles hold slots far away. Returns (final distance to the slot, smallest clearance to a collision disc)."""
    f = make_formation("triangle", 4, 50.0)
    slots = slot_positions_ne(f, [0.0, 200.0], 0.0)
    slots[0] = [15.0, 0.0]
    pos, vel, zero = slots.copy(), np.zeros((4, 2)), np.zeros((4, 2))
    pos[0] = [-15.0, 0.0]
    clearance = np.inf
    for _ in range(steps):
        acc = control_accel(pos, vel, slots, zero, f, obstacles, params)
        pos, vel = integrate(pos, vel, acc, dt, params, f.leader_mask)
        gap = np.linalg.norm(pos[0] - obstacles.centers_ne_m, axis=1) - obstacles.collision_radius_m
        clearance = min(clearance, gap.min())
    return np.linalg.norm(pos[0] - slots[0]), clearance


SADDLE = Obstacles(np.array([[0.0, 0.0]]), np.array([2.0]), np.array([10.0]))
OVERLAPPING = Obstacles(np.array([[0.0, -1.5], [0.0, 1.5]]), np.array([2.0, 2.0]), np.array([10.0, 10.0]))


@pytest.mark.parametrize("obstacles", [SADDLE, OVERLAPPING], ids=["saddle", "overlapping"])
def test_rotational_force_escapes_local_minimum(obstacles):
    stuck, _ = _fly_leader(obstacles, ControlParams(zeta1=0.0))
    assert stuck > 15.0  # stalls in front of the obstacles (the slot is 15 m behind their centre)
    for params in (ControlParams(), ControlParams(zeta1=0.5)):
        miss, clearance = _fly_leader(obstacles, params)
        assert miss < 0.1
        assert clearance > 0.5


def test_paper_rotation_rule_stays_trapped_between_overlapping_obstacles():
    miss, _ = _fly_leader(OVERLAPPING, ControlParams(rotation_rule="paper"))
    assert miss > 15.0


def _swap_line(params):
    """A 4-line turns around (heading 0 -> pi): every vehicle crosses the line. Returns (min separation, max error)."""
    f = make_formation("line", 4, 5.0)
    pos = slot_positions_ne(f, [0.0, 0.0], 0.0) + [[0.3, 0.0], [-0.3, 0.0], [0.2, 0.0], [-0.2, 0.0]]
    slots = slot_positions_ne(f, [0.0, 0.0], np.pi)
    vel, zero = np.zeros((4, 2)), np.zeros((4, 2))
    closest = np.inf
    for _ in range(2400):
        acc = control_accel(pos, vel, slots, zero, f, Obstacles.empty(), params)
        pos, vel = integrate(pos, vel, acc, 0.05, params, f.leader_mask)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)[np.triu_indices(4, 1)]
        closest = min(closest, d.min())
    return closest, np.abs(pos - slots).max()


# a separation band that fits between 5-m slots and is longer than the braking distance at 3 m/s
SEPARATION_5M = {
    "separation_min_m": 1.5,
    "separation_influence_m": 4.0,
    "v_max_mps": 3.0,
    "leader_speed_mps": 3.0,
}


def test_separation_safety_net_keeps_vehicles_apart():
    params = ControlParams(**SEPARATION_5M)
    closest, error = _swap_line(params)
    assert closest > params.separation_min_m
    assert error < 0.1
    unsafe, _ = _swap_line(ControlParams(**SEPARATION_5M, separation_enabled=False))
    assert unsafe < params.separation_min_m


def test_speed_and_acceleration_limits():
    params = ControlParams(
        v_min_mps=1.0, v_max_mps=4.0, leader_speed_mps=2.0, a_max_mps2=3.0, separation_influence_m=4.0
    )
    lead = np.array([True, False, False, False])
    vel = np.array([[0.0, 3.0], [0.0, 10.0], [0.1, 0.0], [0.0, 0.0]])
    cmd = velocity_command(vel, np.zeros((4, 2)), 0.05, params, lead)
    assert np.allclose(np.linalg.norm(cmd, axis=1), [2.0, 4.0, 1.0, 0.0])
    pos, new_vel = integrate(np.zeros((4, 2)), vel, np.zeros((4, 2)), 0.5, params, lead)
    assert np.allclose(pos, new_vel * 0.5)
    f = make_formation("square", 4, 5.0)
    far = slot_positions_ne(f, [0.0, 0.0], 0.0) + 1000.0
    acc = control_accel(
        far,
        np.zeros((4, 2)),
        slot_positions_ne(f, [0.0, 0.0], 0.0),
        np.zeros((4, 2)),
        f,
        Obstacles.empty(),
        params,
    )
    assert np.allclose(np.linalg.norm(acc[:3], axis=1), 3.0)  # leaders head back at the acceleration limit
    assert np.allclose(acc[3], 0.0)  # a translated formation is in the stress's null space: no follower force


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kp": 0.0}, "kp must be a positive number"),
        ({"a_max_mps2": float("inf")}, "a_max_mps2 must be a positive number"),
        ({"v_min_mps": 9.0, "v_max_mps": 5.0}, "v_min_mps .* must not exceed v_max_mps"),
        ({"zeta1": -1.0}, "zeta1 must be a number >= 0"),
        ({"separation_min_m": 4.0, "separation_influence_m": 3.0}, "separation_min_m .* must be below"),
        ({"rotation_rule": "left"}, "unknown rotation rule 'left'"),
    ],
)
def test_bad_parameters_are_one_clear_error(kwargs, message):
    with pytest.raises(FormationError, match=message):
        ControlParams(**kwargs)


def test_paper_parameters_and_vehicle_count_mismatch():
    p = ControlParams.paper()
    assert (p.kp, p.kv, p.v_min_mps, p.v_max_mps, p.leader_speed_mps, p.beta1, p.zeta1) == (
        0.5,
        2.0,
        8.0,
        62.0,
        45.0,
        30.0,
        0.05,
    )
    f = make_formation("square", 4, 5.0)
    with pytest.raises(FormationError, match="formation has 4 slots but 3 vehicles"):
        control_accel(
            np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), f, Obstacles.empty(), p
        )
