"""ControlStep (the prepared step behind control_accel): same results as the functions, fresh outputs."""

import numpy as np
import pytest

from groundstation.core import (
    ControlParams,
    ControlStep,
    Obstacles,
    control_accel,
    integrate,
    make_formation,
    slot_positions_ne,
    velocity_command,
)
from groundstation.core.control import _accel_sparse, _integrate_plain


@pytest.mark.parametrize(
    ("shape", "n", "m", "rule", "v_min"),
    [
        ("triangle", 6, 4, "clockwise", 0.0),  # fused
        ("square", 4, 0, "counterclockwise", 0.5),  # fused, no obstacles, lower speed limit
        ("triangle", 6, 4, "paper", 0.0),  # sparse path
        ("square", 81, 3, "clockwise", 0.5),  # low rank, sorted separation sweep
    ],
)
def test_prepared_step_equals_the_pair_sparse_step(shape, n, m, rule, v_min):
    rng = np.random.default_rng(n + m)
    f = make_formation(shape, n, 5.0)
    obstacles = Obstacles(rng.uniform(-10, 10, (m, 2)), np.full(m, 1.0), np.full(m, 6.0))
    params = ControlParams(a_max_mps2=40.0, mass_kg=1.7, rotation_rule=rule, v_min_mps=v_min)
    step = ControlStep(f, obstacles, params)
    span = 12 if n < 20 else 25
    for _ in range(10):
        pos, vel = rng.uniform(-span, span, (n, 2)), rng.normal(size=(n, 2))
        pos[0] = pos[1]  # two vehicles on top of each other: no direction, no NaN
        slots, slot_vel = slot_positions_ne(f, rng.normal(size=2), rng.uniform(0, 6)), rng.normal(size=(n, 2))
        want = _accel_sparse(pos, vel, slots, slot_vel, f, obstacles, params)
        got = step(pos, vel, slots, slot_vel)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-9)
        assert np.allclose(
            control_accel(pos, vel, slots, slot_vel, f, obstacles, params), want, rtol=1e-9, atol=1e-9
        )
        want_pv = _integrate_plain(pos, vel, want, 0.05, params, f)
        for mask in (f, f.leader_mask):
            assert np.allclose(
                velocity_command(vel, got, 0.05, params, mask), want_pv[1], rtol=1e-9, atol=1e-9
            )
        for got_pv in (
            step.advance(pos, vel, slots, slot_vel, 0.05),
            integrate(pos, vel, got, 0.05, params, f),
        ):
            assert np.allclose(got_pv[0], want_pv[0], rtol=1e-9, atol=1e-9)
            assert np.allclose(got_pv[1], want_pv[1], rtol=1e-9, atol=1e-9)


def test_outputs_are_not_work_buffers_and_run_matches_advance():
    f = make_formation("triangle", 6, 5.0)
    obstacles = Obstacles(np.array([[3.0, 0.0]]), np.array([1.0]), np.array([6.0]))
    params = ControlParams.paper(separation_min_m=1.0, separation_influence_m=4.0)
    step = ControlStep(f, obstacles, params)
    rng = np.random.default_rng(3)
    slots = np.repeat(slot_positions_ne(f, [0.0, 0.0], 0.2)[None], 30, axis=0)
    slot_vel = np.zeros_like(slots)
    pos = np.zeros((31, 6, 2))
    vel = np.zeros((31, 6, 2))
    pos[0] = slots[0] + rng.normal(scale=2.0, size=(6, 2))
    first = step(pos[0], vel[0], slots[0], slot_vel[0])
    kept = first.copy()
    step(pos[0] + 1.0, vel[0], slots[0], slot_vel[0])
    assert np.array_equal(first, kept)
    p, v = pos[0], vel[0]
    for k in range(30):
        p, v = step.advance(p, v, slots[k], slot_vel[k], 0.01)
    step.run(pos, vel, slots, slot_vel, 0.01)
    assert np.allclose(pos[-1], p, rtol=1e-12, atol=1e-9) and np.allclose(vel[-1], v, rtol=1e-12, atol=1e-9)
