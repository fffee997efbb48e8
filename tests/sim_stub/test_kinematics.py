"""The pure kinematics step: both responses' limits, free fall and ground contact, vectorisation, per-vehicle
responses. (The "px4" response against PX4's own data: test_px4_response.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from sim_stub import kinematics as k
from sim_stub.kinematics import Command, KinematicState, step
from sim_stub.px4 import PARAMS

DEFAULTS = {name: spec.default for name, spec in PARAMS.items()}


def limits(n: int, response: str = "fast", **params: float) -> k.Limits:
    return k.limits_from_params([DEFAULTS | params] * n, [response] * n)


def hover(n: int, altitude_m: float = 10.0) -> KinematicState:
    pos = np.zeros((n, 3))
    pos[:, 2] = -altitude_m
    return KinematicState.at_rest(pos, on_ground=False)


def run(state: KinematicState, vel_cmd: np.ndarray, motors: np.ndarray, seconds: float,
        lim: k.Limits | None = None, dt_s: float = 0.01, shaped: bool = False) -> KinematicState:
    n = len(motors)
    lim = lim if lim is not None else limits(n)
    cmd = Command(vel_cmd, np.full(n, np.nan), motors, np.zeros(n), np.full(n, shaped))
    for _ in range(round(seconds / dt_s)):
        state = step(state, cmd, lim, dt_s)
    return state


def take(state: KinematicState, i: int) -> KinematicState:
    return KinematicState(*(field[i:i + 1] for field in state))


# ---- "fast" -------------------------------------------------------------------------------------------------------

def test_tracks_velocity_within_limits_and_accelerates_no_faster_than_allowed():
    cmd = np.array([[2.0, 0.0, 0.0], [30.0, 0.0, -10.0]])
    after_half_s = run(hover(2), cmd, np.ones(2, dtype=bool), 0.5)
    assert np.all(np.linalg.norm(after_half_s.vel_ned_mps[:, :2], axis=1) <= 3.0 * 0.5 + 1e-9)
    steady = run(hover(2), cmd, np.ones(2, dtype=bool), 8.0)
    assert steady.vel_ned_mps[0] == pytest.approx([2.0, 0.0, 0.0], abs=1e-3)
    assert steady.vel_ned_mps[1] == pytest.approx([12.0, 0.0, -3.0], abs=1e-3)  # MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP


@pytest.mark.parametrize("response", k.RESPONSES)
def test_motors_off_falls_and_stops_on_the_ground(response):
    lim = limits(1, response)
    state = run(hover(1, 5.0), np.zeros((1, 3)), np.zeros(1, dtype=bool), 0.5, lim)
    assert state.vel_ned_mps[0, 2] == pytest.approx(9.81 * 0.5, rel=0.02)
    landed = run(state, np.zeros((1, 3)), np.zeros(1, dtype=bool), 2.0, lim)
    assert landed.on_ground[0] and landed.pos_ned_m[0, 2] == 0.0 and not landed.vel_ned_mps.any()


@pytest.mark.parametrize("response", k.RESPONSES)
def test_vectorised_step_equals_one_vehicle_at_a_time(response):
    rng = np.random.default_rng(1)
    cmd = rng.uniform(-5, 5, (6, 3))
    motors = rng.random(6) > 0.3
    together = run(hover(6), cmd, motors, 1.0, limits(6, response))
    for i in range(6):
        alone = run(hover(1), cmd[i:i + 1], motors[i:i + 1], 1.0, limits(1, response))
        assert together.pos_ned_m[i] == pytest.approx(alone.pos_ned_m[0])
        assert together.vel_ned_mps[i] == pytest.approx(alone.vel_ned_mps[0])


# ---- "px4" and mixed fleets ---------------------------------------------------------------------------------------

def test_each_vehicle_flies_its_own_response_and_gains():
    values = [DEFAULTS, DEFAULTS, DEFAULTS | {"MPC_XY_VEL_P_ACC": 4.0}]
    lim = k.limits_from_params(values, ["fast", "px4", "px4"])
    cmd = np.tile([2.0, 0.0, 0.0], (3, 1))
    mixed = run(hover(3), cmd, np.ones(3, dtype=bool), 1.0, lim)
    fast = run(hover(1), cmd[:1], np.ones(1, dtype=bool), 1.0, limits(1, "fast"))
    px4 = run(hover(1), cmd[:1], np.ones(1, dtype=bool), 1.0, limits(1, "px4"))
    assert mixed.vel_ned_mps[0] == pytest.approx(fast.vel_ned_mps[0])
    assert mixed.vel_ned_mps[1] == pytest.approx(px4.vel_ned_mps[0])
    # after 1 s: fast ~2 m/s (3 m/s^2, 0.25 s lag), PX4 ~75 % of the way and creeping, P = 4 further
    assert mixed.vel_ned_mps[0, 0] > 1.9
    assert 1.2 < mixed.vel_ned_mps[1, 0] < 1.7 < mixed.vel_ned_mps[2, 0]
    with pytest.raises(ValueError, match="unknown response"):
        k.limits_from_params([DEFAULTS], ["slow"])


def test_px4_response_waits_out_the_dead_time_and_respects_the_speed_limits():
    lim = limits(1, "px4")
    state = run(hover(1), np.array([[3.0, 0.0, 0.0]]), np.ones(1, dtype=bool), 0.04, lim)
    assert state.vel_ned_mps[0, 0] == pytest.approx(0.0, abs=1e-9)  # 45 ms of setpoint latency
    state = run(state, np.array([[3.0, 0.0, 0.0]]), np.ones(1, dtype=bool), 0.03, lim)
    assert state.vel_ned_mps[0, 0] > 0.0
    steady = run(hover(1), np.array([[30.0, 0.0, -10.0]]), np.ones(1, dtype=bool), 40.0, lim)
    assert steady.vel_ned_mps[0] == pytest.approx([12.0, 0.0, -3.0], abs=0.05)  # MPC_XY_VEL_MAX, _Z_VEL_MAX_UP


def test_px4_response_is_about_the_same_at_other_physics_rates():
    cmd = np.array([[2.0, 1.0, -1.0]])
    ref = run(hover(1), cmd, np.ones(1, dtype=bool), 3.0, limits(1, "px4"), dt_s=0.01)
    for dt_s in (0.004, 0.02, 0.05):
        other = run(hover(1), cmd, np.ones(1, dtype=bool), 3.0, limits(1, "px4"), dt_s=dt_s)
        assert other.vel_ned_mps[0] == pytest.approx(ref.vel_ned_mps[0], abs=0.03)


def test_px4_takes_off_lands_and_resets_its_loop_on_the_ground():
    lim = limits(1, "px4")
    ground = KinematicState.at_rest(np.zeros((1, 3)))
    armed_idle = run(ground, np.zeros((1, 3)), np.ones(1, dtype=bool), 1.0, lim)
    assert armed_idle.on_ground[0] and armed_idle.pos_ned_m[0, 2] == 0.0
    climbing = run(armed_idle, np.array([[0.0, 0.0, -1.5]]), np.ones(1, dtype=bool), 3.0, lim, shaped=True)
    assert not climbing.on_ground[0] and climbing.vel_ned_mps[0, 2] == pytest.approx(-1.5, abs=0.2)
    landed = run(climbing, np.array([[0.0, 0.0, 0.7]]), np.ones(1, dtype=bool), 12.0, lim, shaped=True)
    assert landed.on_ground[0] and landed.pos_ned_m[0, 2] == 0.0
    assert not landed.vel_int_mps2.any() and not landed.tilt_rad.any()  # integrators reset, level
    assert k.attitude_rad(landed) == (0.0, 0.0) or not np.any(k.attitude_rad(landed))


def test_px4_attitude_is_the_tilt_within_mpc_tiltmax_air():
    lim = limits(1, "px4", MPC_TILTMAX_AIR=20.0)
    state = run(hover(1), np.array([[10.0, 0.0, 0.0]]), np.ones(1, dtype=bool), 1.0, lim)
    roll, pitch = k.attitude_rad(state)
    assert np.degrees(-pitch[0]) == pytest.approx(20.0, abs=0.5) and abs(roll[0]) < 1e-9  # nose down, north
    east = state._replace(yaw_rad=np.array([np.pi / 2]))  # facing east: the same tilt is a roll to the left
    roll, pitch = k.attitude_rad(east)
    assert np.degrees(roll[0]) == pytest.approx(-20.0, abs=0.5) and abs(pitch[0]) < 1e-9


def test_estimate_errors_are_pure_and_zero_on_the_ground_or_when_off():
    n = 3
    model = k.estimate_model([True, True, False])
    white = np.random.default_rng(5).standard_normal((500, n, 3))
    flying = hover(n)
    flying = flying._replace(on_ground=np.array([False, True, False]))
    a = b = flying
    for w in white:
        a = k.advance_estimate(a, model, 0.05, w)
        b = k.advance_estimate(b, model, 0.05, w)
    assert np.array_equal(a.vel_err_mps, b.vel_err_mps)  # deterministic given the draws
    assert a.vel_err_mps[0].any() and not a.vel_err_mps[1].any() and not a.vel_err_mps[2].any()
    assert not a.pos_err_m[2].any()




def test_per_step_constants_follow_the_limits_model_and_step_in_use():
    """The px4 loop's and the estimate's constants are computed once per (limits or model, dt): fleets with other
    gains, tilt limits and estimate models, at changing steps, one after the other or in turn, fly exactly as with
    fresh objects every step, and each within its own tilt limit."""
    n = 2
    cmd = Command(np.tile([5.0, -2.0, -0.5], (n, 1)), np.full(n, np.nan), np.ones(n, dtype=bool), np.zeros(n))
    slow = k.estimate_model([True, True])
    fleets = [(limits(n, "px4"), k.estimate_model([True, False])),
              (limits(n, "px4", MPC_XY_VEL_P_ACC=4.0, MPC_TILTMAX_AIR=20.0),
               slow._replace(tau_s=2 * slow.tau_s, pos_gain_per_s=0.5 * slow.pos_gain_per_s))]
    steps_s = [0.02, 0.02, 0.01, 0.005, 0.02, 0.013] * 30  # changing steps (as the real-time engine's)
    white = np.random.default_rng(7).standard_normal((len(steps_s), n, 3))

    def fly(order: list[tuple[int, int]], fresh: bool) -> list[list[KinematicState]]:
        states, tracks = [hover(n) for _ in fleets], [[] for _ in fleets]
        for i, j in order:  # (fleet, step)
            lim, model = fleets[i]
            if fresh:
                lim, model = k.Limits(*map(np.copy, lim)), k.EstimateModel(*map(np.copy, model))
            states[i] = step(k.advance_estimate(states[i], model, steps_s[j], white[j]), cmd, lim, steps_s[j])
            tracks[i].append(states[i])
        return tracks

    one_after_the_other = [(i, j) for i in range(len(fleets)) for j in range(len(steps_s))]
    in_turn = [(i, j) for j in range(len(steps_s)) for i in range(len(fleets))]
    reference = fly(in_turn, fresh=True)
    for order in (one_after_the_other, in_turn):
        for cached, fresh in zip(fly(order, fresh=False), reference):
            for a, b in zip(cached, fresh):
                assert all(np.array_equal(x, y) for x, y in zip(a, b))
    tilt_deg = [max(np.degrees(np.hypot(*s.tilt_rad.T)).max() for s in track) for track in reference]
    assert tilt_deg[0] > 25.0 and tilt_deg[1] <= 20.0 + 1e-9
