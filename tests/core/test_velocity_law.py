"""The live velocity-level law, in closed loop with a PX4-like vehicle (the station's model simulated with its
acceleration clamp, dead time and link delay): gains from the model, tracking while moving and at rest, robustness
to a vehicle slower than the model, and the response estimator against the model it is compared with."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np
import pytest

from groundstation.core.apf import Obstacles
from groundstation.core.control import ControlParams
from groundstation.core.formation import make_formation, slot_positions_ne
from groundstation.core.response_estimate import ResponseEstimator, reference_response
from groundstation.core.vehicle_model import PX4State, VehicleModel, step_px4
from groundstation.core.velocity_law import (
    BLEND_RAD_S,
    VelocityBlend,
    VelocityLaw,
    design_gains,
    feedback_matrix,
)
from tests.sitl_data import load

DT_S = 0.05  # control tick (20 Hz)
SUB = 10  # plant steps per tick
LATENCY_S = 0.05  # one way


def gains_for(model: VehicleModel, pm_deg: float = 55.0):
    return design_gains(
        model.replace(latency_s=2 * LATENCY_S).frequency_response,
        vel_p_acc=model.vel_p_acc, vel_i_acc=model.vel_i_acc, vel_d_acc=model.vel_d_acc,
        drag_per_s=model.drag_per_s, preview_s=model.dead_time_s + LATENCY_S, loop_delay_s=0.5 * DT_S,
        telemetry_delay_s=LATENCY_S,
        phase_margin_deg=pm_deg,
    )  # fmt: skip


def centre_profile(t_s: float, speed_mps: float = 2.0, accel_mps2: float = 1.0, cruise_s: float = 15.0):
    """(centre (2,), velocity (2,), acceleration (2,)) of a trapezoidal dash north, then rest."""
    ramp = speed_mps / accel_mps2
    phases = [ramp, ramp + cruise_s, 2 * ramp + cruise_s]
    if t_s < phases[0]:
        a, v, p = accel_mps2, accel_mps2 * t_s, 0.5 * accel_mps2 * t_s**2
    elif t_s < phases[1]:
        a, v, p = 0.0, speed_mps, 0.5 * speed_mps * ramp + speed_mps * (t_s - ramp)
    elif t_s < phases[2]:
        dt = t_s - phases[1]
        a, v = -accel_mps2, speed_mps - accel_mps2 * dt
        p = 0.5 * speed_mps * ramp + speed_mps * cruise_s + speed_mps * dt - 0.5 * accel_mps2 * dt**2
    else:
        a, v, p = 0.0, 0.0, speed_mps * (ramp + cruise_s)
    return np.array([p, 0.0]), np.array([v, 0.0]), np.array([a, 0.0])


def fly(law_model: VehicleModel, plant: VehicleModel, duration_s: float = 40.0, seed: int = 0,
        drift: Callable[[float], np.ndarray] | None = None, compensate: bool = False):  # fmt: skip
    """Fly the square (3 leaders, 1 follower) through the dash; returns (t, speed, max slot error) per tick.

    ``drift``: the plant flies its *estimated* velocity while the truth moves faster by drift(t) (4, 2) m/s (PX4's
    EKF velocity error); the positions it reports are the truth (GPS-held), its velocity the estimate, and the law
    gets the blended velocity (as the station's guidance does) and, with ``compensate``, the blend's drift."""
    formation = make_formation("square", 4, 5.0)
    params = ControlParams(v_max_mps=5.0, leader_speed_mps=5.0, separation_min_m=1.5, separation_influence_m=4.0)
    law = VelocityLaw(formation, Obstacles.empty(), params, gains_for(law_model))
    rng = np.random.default_rng(seed)
    start = slot_positions_ne(formation, np.zeros(2), 0.0) + rng.normal(0.0, 0.3, (4, 2))
    state = PX4State(start, np.zeros((4, 2)), np.zeros((4, 2)), np.zeros((4, 2)))
    # append + popleft on a deque of m items delays by m items
    in_flight = deque([np.zeros((4, 2))] * round((plant.dead_time_s + LATENCY_S) / (DT_S / SUB)))
    seen = deque([(start.copy(), np.zeros((4, 2)))] * round(LATENCY_S / DT_S))  # telemetry latency
    blend, offset = VelocityBlend(4), np.zeros((4, 2))  # offset: truth minus the integrated estimate
    rows = []
    for k in range(int(duration_s / DT_S)):
        centre, vel, acc = centre_profile(k * DT_S)
        slots = slot_positions_ne(formation, centre, 0.0)
        truth = state.pos_ne_m + offset
        err = np.linalg.norm(truth - slots, axis=1).max()  # truth and slots at the same time
        rows.append((k * DT_S, float(np.linalg.norm(vel)), float(err)))
        seen.append((truth.copy(), state.vel_ne_mps.copy()))
        pos, measured_vel = seen.popleft()
        drift_in = None
        if drift is not None:
            measured_vel = blend.update(pos, measured_vel, DT_S)
            drift_in = blend.drift_ne_mps if compensate else None
        cmd = law.step(pos, measured_vel, slots, np.tile(vel, (4, 1)), np.tile(acc, (4, 1)), DT_S, drift_in)
        for _ in range(SUB):
            in_flight.append(cmd)
            step_px4(plant, state, in_flight.popleft(), DT_S / SUB)
        if drift is not None:
            offset += drift(k * DT_S) * DT_S
    return np.array(rows)


def test_gains_come_from_the_model_with_the_designed_margin() -> None:
    model = VehicleModel()
    gains = gains_for(model)
    assert 1.0 < gains.k_pos_per_s < 2.5 and gains.crossover_rad_s > 1.0  # a real position loop
    more_margin = gains_for(model, pm_deg=70.0)
    assert more_margin.k_pos_per_s < gains.k_pos_per_s
    slower = gains_for(model.replace(vel_p_acc=0.9, attitude_lag_s=0.4))
    assert slower.k_pos_per_s < gains.k_pos_per_s  # a slower vehicle gets gentler gains


def test_followers_modes_are_positive_so_the_consensus_is_stable() -> None:
    for shape, n in (("square", 9), ("triangle", 6), ("line", 6)):
        formation = make_formation(shape, n, 5.0)
        g, lam = feedback_matrix(formation)
        follow = ~formation.leader_mask
        eig = np.linalg.eigvals(g[np.ix_(follow, follow)])
        assert (eig.real > 0).all() and lam == pytest.approx(eig.real.max())


def test_the_formation_tracks_a_2_mps_dash_on_px4_dynamics() -> None:
    rows = fly(VehicleModel(), VehicleModel())
    t, speed, err = rows.T
    cruising = (speed > 1.99) & (t > 6.0)  # the initial 0.3-m scatter has been absorbed
    assert err[cruising].max() < 0.2, err[cruising].max()
    assert err[t > 35.0].max() < 0.02  # at rest after the dash


@pytest.mark.parametrize(
    ("plant", "cruise_m", "rest_m"),
    [
        (VehicleModel(vel_p_acc=1.2, attitude_lag_s=0.3), 0.6, 0.05),  # first-order lag 1.37 s (model: 0.85)
        (VehicleModel(vel_p_acc=4.0), 0.4, 0.05),  # lag 0.45 s: faster than the model
    ],
)
def test_vehicles_unlike_the_model_still_track_without_oscillating(plant, cruise_m, rest_m) -> None:
    rows = fly(VehicleModel(), plant)
    t, speed, err = rows.T
    assert err[(speed > 1.99) & (t > 6.0)].max() < cruise_m
    assert err[t > 35.0].max() < rest_m


def simulate_velocity(model: VehicleModel, u: np.ndarray) -> np.ndarray:
    """Velocity (T,) of the model (plant simulation) for a command sequence (T,) at DT_S."""
    state = PX4State(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    delay = deque([0.0] * round(model.dead_time_s / (DT_S / SUB)))
    out = np.empty(u.size)
    for k, uk in enumerate(u):
        for _ in range(SUB):
            delay.append(uk)
            step_px4(model, state, np.array([[delay.popleft(), 0.0]]), DT_S / SUB)
        out[k] = state.vel_ne_mps[0, 0]
    return out


def test_the_estimator_tells_a_slow_vehicle_from_the_model() -> None:
    model = VehicleModel()
    lag_ref, gain_ref = reference_response(lambda u: simulate_velocity(model, u), DT_S)
    assert 0.3 < lag_ref < 2.0 and 0.5 < gain_ref < 1.2
    same = reference_response(lambda u: simulate_velocity(model, u), DT_S)
    assert same == pytest.approx((lag_ref, gain_ref))
    lag_slow, _ = reference_response(lambda u: simulate_velocity(model.replace(vel_p_acc=0.6), u), DT_S)
    assert lag_slow > 1.4 * lag_ref


def test_the_estimator_ignores_a_hovering_vehicle() -> None:
    est = ResponseEstimator(2, DT_S)
    rng = np.random.default_rng(3)
    for _ in range(400):
        est.update(rng.normal(0, 0.05, (2, 2)), np.zeros((2, 2)), np.array([True, True]))
    e = est.estimate()
    assert np.isnan(e.lag_s).all() and (e.samples == 0).all()


def test_the_velocity_blend_sees_the_drift_that_an_ekf_velocity_bias_hides() -> None:
    """PX4 regulates its estimated velocity: with a 0.3 m/s estimate bias the vehicle really drifts at 0.3 m/s
    while it reports 0; the blend follows the position's rate (GPS-held) and still passes fast changes."""
    blend = VelocityBlend(1)
    pos = np.zeros((1, 2))
    for _ in range(200):  # 10 s of drift north at 0.3 m/s, reported velocity 0
        pos = pos + [[0.3 * DT_S, 0.0]]
        v = blend.update(pos, np.zeros((1, 2)), DT_S)
    assert v[0, 0] == pytest.approx(0.3, abs=0.01)
    v = blend.update(pos + [[0.3 * DT_S, 0.0]], np.array([[1.0, 0.0]]), DT_S)  # a sudden 1 m/s change shows at once
    assert v[0, 0] > 1.2
    assert np.isfinite(blend.update(np.full((1, 2), np.nan), np.full((1, 2), np.nan), DT_S)).sum() == 0


def _ekf_like_drift(t_s: float) -> np.ndarray:
    """(4, 2) m/s: a slowly varying velocity-estimate error per vehicle, 0.3 m/s with periods of 12-17 s (PX4's
    EKF velocity error in the SITL data: 0.13-0.29 m/s RMS, correlation times 2.4-3.4 s)."""
    phase = np.arange(4)[:, None] * np.array([1.3, 2.1])
    return 0.3 * np.sin(2 * np.pi * t_s / np.array([12.0, 17.0]) + phase)


def test_compensating_the_drift_the_blend_sees_keeps_the_formation_that_an_ekf_velocity_error_moves() -> None:
    t, speed, err_off = fly(VehicleModel(), VehicleModel(), drift=_ekf_like_drift).T
    err_on = fly(VehicleModel(), VehicleModel(), drift=_ekf_like_drift, compensate=True)[:, 2]
    rest, cruise = t > 25.0, (speed > 1.99) & (t > 6.0)
    assert err_off[rest].max() > 0.5  # the drift matters without the compensation (0.82 m)
    # with it: 0.56 m at rest, 0.54 m cruising (0.77 m without): PX4's lag limits how much any command can undo
    assert err_on[rest].max() < 0.8 * err_off[rest].max(), (err_on[rest].max(), err_off[rest].max())
    assert err_on[cruise].max() < 0.8 * err_off[cruise].max(), (err_on[cruise].max(), err_off[cruise].max())


def test_the_drift_estimate_follows_px4s_own_velocity_error_on_the_sitl_recording() -> None:
    """PX4 SITL (steps.csv): its EKF position and velocity fed to the blend at the station's tick (the latest
    recorded row every 50 ms) give a drift estimate that follows SIH's true velocity minus the EKF's (filtered in
    the blend's own band, BLEND_RAD_S), over the whole run of steps and sines."""
    d = load("steps.csv")
    cols = [d[k] for k in ("t_s", "n", "e", "vn", "ve", "true_vn", "true_ve")]
    ok = np.isfinite(np.array(cols)).all(axis=0) & (d["t_s"] > 0.0)
    t, n, e, vn, ve, true_vn, true_ve = (c[ok] for c in cols)
    pos, vel, true_vel = np.c_[n, e], np.c_[vn, ve], np.c_[true_vn, true_ve]
    blend, truth_band = VelocityBlend(1), np.zeros(2)
    estimate, truth = [], []
    for k in np.searchsorted(t, np.arange(t[0], t[-1], DT_S), side="right") - 1:
        blend.update(pos[k : k + 1], vel[k : k + 1], DT_S)
        truth_band += BLEND_RAD_S * DT_S * (true_vel[k] - vel[k] - truth_band)
        estimate.append(blend.drift_ne_mps[0].copy())
        truth.append(truth_band.copy())
    estimate, truth = np.array(estimate)[100:], np.array(truth)[100:]  # after the first 5 s
    for axis in range(2):
        rms = np.sqrt(np.mean(truth[:, axis] ** 2))
        assert rms > 0.1  # PX4's error is there to see
        assert np.corrcoef(estimate[:, axis], truth[:, axis])[0, 1] > 0.9
        assert np.sqrt(np.mean((estimate[:, axis] - truth[:, axis]) ** 2)) < 0.4 * rms
