"""Every path of ``ControlStep`` (call, ``integrate``, ``advance``, multi-step ``run``, a change of dt) gives the plain
law's numbers (``control_accel`` + ``integrate``), and returns fresh arrays."""

import numpy as np
import pytest

from groundstation.core import ControlParams, ControlStep, Obstacles, make_formation, slot_positions_ne
from groundstation.core.control import control_accel, integrate
from groundstation.errors import FormationError


def _close(got, want):
    """Equal to ~1e-12 of the largest magnitude."""
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(want).max())))


CASES = {  # id: (shape, n, obstacles, ControlParams overrides, expected path)
    "fused-small": ("triangle", 6, 4, {}, "fused"),
    "fused-mid": ("square", 16, 20, {}, "fused"),  # offsets and formation term in two products
    "fused-no-obstacles-v-min": (
        "square",
        4,
        0,
        {"rotation_rule": "counterclockwise", "v_min_mps": 0.5},
        "fused",
    ),
    "paper-rule": ("triangle", 6, 4, {"rotation_rule": "paper"}, "sparse"),
    "eta1-below-1": ("triangle", 6, 4, {"eta1": 0.6}, "sparse"),
    "sparse-many-obstacles": ("square", 25, 100, {"v_min_mps": 0.5}, "sparse"),  # screened obstacle pairs
    # n = 81: the default (complete) graph's low-rank stress, the sorted separation sweep
    "low-rank-large-n": ("square", 81, 30, {}, "sparse-low-rank"),
}


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_every_path_equals_the_plain_law(case):
    shape, n, m, overrides, path = case
    rng = np.random.default_rng(n + m)
    f = make_formation(shape, n, 5.0)
    obstacles = Obstacles(rng.uniform(-10, 10, (m, 2)), np.full(m, 1.0), np.full(m, 6.0))
    params = ControlParams(a_max_mps2=40.0, mass_kg=1.7, **overrides)
    step = ControlStep(f, obstacles, params)
    assert step.path == path
    span = 12 if n < 20 else 25

    def state():
        pos, vel = rng.uniform(-span, span, (n, 2)), rng.normal(size=(n, 2))
        slots, slot_vel = slot_positions_ne(f, rng.normal(size=2), rng.uniform(0, 6)), rng.normal(size=(n, 2))
        return pos, vel, slots, slot_vel

    for k in range(5):  # single steps; dt changes between calls
        pos, vel, slots, slot_vel = state()
        if k == 0:
            pos[0] = pos[1]  # two vehicles on top of each other: no direction, no NaN
        dt = (0.05, 0.02, 0.05, 0.01, 0.01)[k]
        want = control_accel(pos, vel, slots, slot_vel, f, obstacles, params)
        got = step(pos, vel, slots, slot_vel)
        _close(got, want)
        want_pv = integrate(pos, vel, want, dt, params, f.leader_mask)
        for got_pv in (step.integrate(pos, vel, want, dt), step.advance(pos, vel, slots, slot_vel, dt)):
            _close(got_pv[0], want_pv[0])
            _close(got_pv[1], want_pv[1])
        kept = [got.copy(), *(a.copy() for a in got_pv)]
        step(*state())  # the returned arrays are not work buffers
        step.advance(*state(), dt)
        for a, b in zip((got, *got_pv), kept, strict=True):
            assert np.array_equal(a, b)

    # multi-step run along moving slots, at two time steps in turn (and an advance call in between): each step of
    # the run is the plain law's step from the run's previous state (no error growth to allow for)
    steps = 12
    slots = np.stack([slot_positions_ne(f, [0.4 * t, -0.2 * t], 0.05 * t) for t in range(steps)])
    slot_vel = np.tile([0.4, -0.2], (steps, n, 1))
    p, v = slots[0] + rng.normal(scale=2.0, size=(n, 2)), rng.normal(size=(n, 2))
    for dt in (0.05, 0.02, 0.05):
        pos, vel = np.zeros((steps + 1, n, 2)), np.zeros((steps + 1, n, 2))
        pos[0], vel[0] = p, v
        step.run(pos, vel, slots, slot_vel, dt)
        for t in range(steps):
            accel = control_accel(pos[t], vel[t], slots[t], slot_vel[t], f, obstacles, params)
            want_p, want_v = integrate(pos[t], vel[t], accel, dt, params, f)
            _close(pos[t + 1], want_p)
            _close(vel[t + 1], want_v)
        p, v = step.advance(pos[-1], vel[-1], slots[0], slot_vel[0], 0.03)
    with pytest.raises(FormationError, match=f"formation has {n} slots but {n - 1} vehicles"):
        step(*(a[:-1] for a in state()))
