"""The station's PX4 velocity-response model: discrete form, predictions, frequency response, and a replay of the
PX4 SITL steps (tests/data/px4_sitl/steps.csv)."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.vehicle_model import POS, VEL, PX4State, VehicleModel, step_px4
from tests.sitl_data import load


def _replay(model: VehicleModel, data: dict[str, np.ndarray], dt: float = 0.005) -> tuple[np.ndarray, ...]:
    """Simulate the nonlinear PX4-like model with the recorded setpoints; measured and simulated (vn, ve) at the
    rows where a setpoint was streamed."""
    t = data["t_s"]
    live = np.flatnonzero(np.isfinite(data["cmd_vn"]) & (t >= 0.0))
    t_rows = t[live]
    cmd = np.stack([data["cmd_vn"][live], data["cmd_ve"][live]], axis=1)
    meas = np.stack([data["vn"][live], data["ve"][live]], axis=1)
    s = PX4State(np.zeros((1, 2)), meas[:1].copy(), np.zeros((1, 2)), np.zeros((1, 2)))
    sim = np.empty_like(meas)
    time = t_rows[0]
    for k, tk in enumerate(t_rows):
        while time < tk - 1e-12:
            h = min(dt, tk - time)
            j = max(int(np.searchsorted(t_rows, time - model.delay_s, side="right")) - 1, 0)
            step_px4(model, s, cmd[j : j + 1], h)
            time += h
        sim[k] = s.vel_ne_mps[0]
    return meas, sim


def test_replay_of_px4_sitl_steps_within_0_15_mps_rms() -> None:
    meas, sim = _replay(VehicleModel(), load("steps.csv"))
    rms = np.sqrt(np.nanmean((meas - sim) ** 2, axis=0))
    assert rms[0] < 0.15 and rms[1] < 0.15, rms
    # and it is the model that does it: a plain first-order lag of 1.1 s (best plain fit) is far worse
    assert rms.max() < 0.1


def test_replay_detects_a_wrong_model() -> None:
    """The replay can fail: a model without the integrator and drag fit misses the two time scales."""
    meas, sim = _replay(VehicleModel(vel_i_acc=0.0, drag_per_s=2.5), load("steps.csv"))
    assert np.sqrt(np.nanmean((meas - sim) ** 2)) > 0.15


@pytest.mark.parametrize("latency", [0.0, 0.02, 0.123, 0.3])
@pytest.mark.parametrize("dt", [0.02, 0.05])
def test_discrete_form_is_exact_for_held_commands(latency: float, dt: float) -> None:
    m = VehicleModel(latency_s=latency)
    d = m.discrete(dt)
    assert d.nx == 4 + int(np.floor(m.delay_s / dt + 1e-9)) + 1
    z = d.state(np.zeros((1, 2)), np.zeros((1, 2)), cruise=False)
    v = []
    for _ in range(80):
        v.append(z[VEL, 0, 0])
        z = d.step(z, np.array([[1.0, -2.0]]))
    t = np.arange(80) * dt
    np.testing.assert_allclose(v, m.step_response(t), atol=1e-9)
    np.testing.assert_allclose(z[VEL, 0, 1], -2.0 * z[VEL, 0, 0])  # axes are independent and linear


def test_linear_batch_step_matches_nonlinear_sim_below_the_clamp() -> None:
    rng = np.random.default_rng(3)
    m = VehicleModel(latency_s=0.1)
    d = m.discrete(0.05)
    n = 6
    vel0 = rng.uniform(-2, 2, (n, 2))
    z = d.state(np.zeros((n, 2)), vel0)
    s = PX4State.cruise(m, np.zeros((n, 2)), vel0)
    cmds = [vel0] * (d.m + 1)  # in flight
    hist_t = [-(d.m + 1 - i) * 0.05 for i in range(d.m + 1)]
    t = 0.0
    for k in range(60):
        u = vel0 + rng.uniform(-1.0, 1.0, (n, 2))
        cmds.append(u)
        hist_t.append(k * 0.05)
        z = d.step(z, u)
        for _ in range(50):
            j = int(np.searchsorted(hist_t, t - m.delay_s + 1e-12, side="right")) - 1
            step_px4(m, s, cmds[j], 0.001)
            t += 0.001
    np.testing.assert_allclose(z[VEL], s.vel_ne_mps, atol=0.02)
    np.testing.assert_allclose(z[POS], s.pos_ne_m, atol=0.05)


def test_predictions_are_affine_in_the_command_and_match_stepping() -> None:
    m = VehicleModel(latency_s=0.2)
    d = m.discrete(0.05)
    rng = np.random.default_rng(0)
    z = d.state(rng.normal(size=(3, 2)), rng.normal(size=(3, 2)))
    u = rng.normal(size=(3, 2))
    pos, vel = d.predict(z, u, 30)
    zz = z
    for k in range(30):
        zz = d.step(zz, u)
        np.testing.assert_allclose(pos[k], zz[POS], atol=1e-12)
        np.testing.assert_allclose(vel[k], zz[VEL], atol=1e-12)
    # braking prediction: u for one tick then the brake u = -K z
    pos_b, _ = d.predict(z, u, 30, brake_gain_per_s=1.3)
    k_row = d.brake_gain(1.3)
    zz = d.step(z, u)
    for k in range(30):
        np.testing.assert_allclose(pos_b[k], zz[POS], atol=1e-12)
        zz = d.step(zz, -np.einsum("x,xnk->nk", k_row, zz))
    p1, _ = d.predict(z, u, 30, 1.3)
    p2, _ = d.predict(z, 2 * u, 30, 1.3)
    p0, _ = d.predict(z, 0 * u, 30, 1.3)
    np.testing.assert_allclose(p2 - p1, p1 - p0, atol=1e-12)


def test_frequency_response_matches_the_px4_sines() -> None:
    """fit.json's measured sine gains/phases (PX4 time frequencies) within 0.07 / 25 deg (the model's own
    validation there: 0.72/-28, 0.61/-50, 0.41/-98, 0.17/-149)."""
    m = VehicleModel()
    for f, gain, phase in ((0.1017, 0.70, -27.0), (0.2589, 0.61, -52.2), (0.5111, 0.466, -93.5), (1.022, 0.226, -160.8)):
        g = m.frequency_response(2 * np.pi * f)
        assert abs(abs(g) - gain) < 0.07
        assert abs(np.degrees(np.angle(g)) - phase) < 25.0
    w = np.array([0.3, 3.0])
    np.testing.assert_allclose(m.frequency_response(w, "position"), m.frequency_response(w) / (1j * w))
    cross, pm = m.replace(latency_s=0.2).position_loop_margins(1.0)
    _cross0, pm0 = m.position_loop_margins(1.0)
    assert 0.3 < cross < 2.0 and pm < pm0  # latency costs phase margin


def test_effective_figures() -> None:
    f = VehicleModel().figures()
    assert 0.15 < f["t10_s"] < 0.35 and 0.5 < f["t50_s"] < 0.8  # measured t10 ~0.25, t50 0.55-0.75
    assert f["t90_s"] > 4.0  # the slow integrator tail
    assert 0.6 < f["step_fraction_1s"] < 0.85
    assert 0.1 < f["residual_2s_after_zero"] < 0.35
    assert f["stop_brake_m_per_mps"] < 0.5 * f["stop_zero_cmd_m_per_mps"]
    slow = VehicleModel(latency_s=0.3).figures(dt_s=0.05)
    assert slow["stop_brake_m_per_mps"] > f["stop_brake_m_per_mps"] + 0.25  # 0.3 s more at 1 m/s


def test_nonlinear_sim_clamps_the_acceleration() -> None:
    m = VehicleModel()
    s = PX4State.cruise(m, np.zeros((1, 2)), np.array([[5.0, 0.0]]))
    acc = []
    for _ in range(400):
        v0 = s.vel_ne_mps.copy()
        step_px4(m, s, np.array([[-5.0, 0.0]]), 0.005)
        acc.append(np.linalg.norm(s.vel_ne_mps - v0) / 0.005)
    assert max(acc) <= m.max_accel_mps2 + 1e-6
    assert max(acc) > 0.8 * m.max_accel_mps2
