"""The pure kinematics step: speed limits, acceleration limits, free fall and ground contact, vectorisation."""

from __future__ import annotations

import numpy as np
import pytest

from sim_stub.kinematics import Command, KinematicState, Limits, step


def limits(n: int) -> Limits:
    return Limits(*(np.full(n, v) for v in (12.0, 3.0, 1.5, 3.0, 4.0, 3.0, np.radians(45))))


def hover(n: int, altitude_m: float = 10.0) -> KinematicState:
    pos = np.zeros((n, 3))
    pos[:, 2] = -altitude_m
    return KinematicState(pos, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n, dtype=bool))


def run(state: KinematicState, vel_cmd: np.ndarray, motors: np.ndarray, seconds: float) -> KinematicState:
    n = len(motors)
    cmd = Command(vel_cmd, np.full(n, np.nan), motors, np.zeros(n))
    for _ in range(int(seconds / 0.01)):
        state = step(state, cmd, limits(n), 0.01)
    return state


def test_tracks_velocity_within_limits_and_accelerates_no_faster_than_allowed():
    cmd = np.array([[2.0, 0.0, 0.0], [30.0, 0.0, -10.0]])
    after_half_s = run(hover(2), cmd, np.ones(2, dtype=bool), 0.5)
    assert np.all(np.linalg.norm(after_half_s.vel_ned_mps[:, :2], axis=1) <= 3.0 * 0.5 + 1e-9)
    steady = run(hover(2), cmd, np.ones(2, dtype=bool), 8.0)
    assert steady.vel_ned_mps[0] == pytest.approx([2.0, 0.0, 0.0], abs=1e-3)
    assert steady.vel_ned_mps[1] == pytest.approx([12.0, 0.0, -3.0], abs=1e-3)  # MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP


def test_motors_off_falls_and_stops_on_the_ground():
    state = run(hover(1, 5.0), np.zeros((1, 3)), np.zeros(1, dtype=bool), 0.5)
    assert state.vel_ned_mps[0, 2] == pytest.approx(9.81 * 0.5, rel=0.02)
    landed = run(state, np.zeros((1, 3)), np.zeros(1, dtype=bool), 2.0)
    assert landed.on_ground[0] and landed.pos_ned_m[0, 2] == 0.0 and not landed.vel_ned_mps.any()


def test_vectorised_step_equals_one_vehicle_at_a_time():
    rng = np.random.default_rng(1)
    cmd = rng.uniform(-5, 5, (6, 3))
    motors = rng.random(6) > 0.3
    together = run(hover(6), cmd, motors, 1.0)
    for i in range(6):
        alone = run(hover(1), cmd[i:i + 1], motors[i:i + 1], 1.0)
        assert together.pos_ned_m[i] == pytest.approx(alone.pos_ned_m[0])
