"""The altitude hold against a vehicle that flies its velocity setpoint on a biased velocity estimate (PX4's EKF2:
+0.064 m/s vertical bias in the SITL data), with PX4's vertical velocity loop as a first-order lag."""

from __future__ import annotations

import numpy as np

from groundstation.core.altitude import ALTITUDE_GAIN_PER_S, AltitudeHold

DT_S = 0.05
LAG_S = 0.3  # PX4's vertical velocity loop, closed


def _fly(start_down_m: np.ndarray, target_down_m: float, bias_down_mps: np.ndarray, seconds: float) -> np.ndarray:
    """(steps, N) down positions of vehicles whose true down-velocity lags (command - bias)."""
    hold = AltitudeHold(len(start_down_m))
    down, vel = start_down_m.astype(float).copy(), np.zeros(len(start_down_m))
    track = []
    for _ in range(round(seconds / DT_S)):
        cmd = hold.step(target_down_m - down, DT_S, np.ones(len(down), dtype=bool))
        vel += (cmd - bias_down_mps - vel) * DT_S / LAG_S
        down += vel * DT_S
        track.append(down.copy())
    return np.array(track)


def test_a_biased_velocity_estimate_does_not_leave_the_altitude_off_target() -> None:
    bias = np.array([0.064, -0.15, 0.15])  # PX4's vertical bias, and the slow part of its estimate error (RMS)
    track = _fly(np.full(3, -4.0), -4.0, bias, 30.0)
    p_loop_offset = np.abs(bias) / ALTITUDE_GAIN_PER_S  # where a proportional loop alone would settle
    assert (np.abs(track[-1] + 4.0) < 0.1 * p_loop_offset).all(), track[-1]


def test_a_climb_to_the_mission_altitude_does_not_overshoot() -> None:
    track = _fly(np.array([0.0, -2.0, -3.5]), -4.0, np.full(3, -0.064), 20.0)
    assert (track.min(axis=0) > -4.1).all(), track.min(axis=0)  # no more than 10 cm above
    assert (np.abs(track[-1] + 4.0) < 0.02).all(), track[-1]


def test_an_unknown_altitude_gets_no_vertical_velocity_and_no_integral() -> None:
    hold = AltitudeHold(2)
    for _ in range(100):
        cmd = hold.step(np.array([0.5, np.nan]), DT_S, np.array([True, True]))
    assert cmd[1] == 0.0 and hold.integral_mps[1] == 0.0 and cmd[0] > 0.5
