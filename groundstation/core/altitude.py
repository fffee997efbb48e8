"""Altitude hold: NED down-velocity setpoints (m/s) toward each vehicle's mission altitude, a PI loop on the altitude
the vehicle reports (down, metres, common frame).

Why an integral: PX4 tracks a velocity setpoint on its *estimated* velocity, and EKF2's vertical velocity is off the
truth by a slowly varying ~0.15 m/s RMS plus a +0.064 m/s bias (``../shared/px4-sitl`` README: with zero vertical
velocity commanded the vehicle really climbs 5-13 m in 3 minutes). A P-loop of gain k holds the reported altitude
off its target by that error / k: reported heights 3.79-4.25 m for 4 m over a 3 s hold at k = 1/s (lockstep on the
PX4 profile). The integral takes out the slowly varying part. It integrates only within ``INTEGRATE_WITHIN_M`` of the
target, so a climb (the take-off hand-over, an altitude change) stays a P-loop without wind-up or overshoot, and its
share of the command is bounded by ``INTEGRAL_MAX_MPS``.

Gains: k_p = 1/s (PX4's own MPC_Z_P), k_i = 0.3/s^2. With PX4's vertical velocity loop taken as instantaneous (its
closed-loop time constant is a few tenths of a second), the error obeys s^2 + k_p s + k_i = 0: poles
-0.5 +- 0.22j, damping 0.91. What no loop here removes is the reported altitude's own error (truth = reported minus
the estimate error), which a ground station does not see.
"""

from __future__ import annotations

import numpy as np

ALTITUDE_GAIN_PER_S = 1.0  # k_p: down-velocity per metre of altitude error
ALTITUDE_INTEGRAL_GAIN_PER_S2 = 0.3  # k_i
INTEGRATE_WITHIN_M = 1.0
INTEGRAL_MAX_MPS = 0.5
MAX_CLIMB_MPS = 1.5


class AltitudeHold:
    """The PI loop's state for N vehicles (fleet order): the integral's share of each down-velocity (m/s)."""

    def __init__(self, count: int) -> None:
        self.integral_mps = np.zeros(count)

    def reset(self) -> None:
        self.integral_mps[:] = 0.0

    def step(self, error_down_m: np.ndarray, dt_s: float, integrate: np.ndarray) -> np.ndarray:
        """(N,) down-velocity setpoints (m/s) for (N,) errors target-down minus down (m; NaN: unknown, 0 m/s);
        ``integrate`` (N,) bool: whose integral runs this step (the others' is kept)."""
        known = np.isfinite(error_down_m)
        err = np.where(known, error_down_m, 0.0)
        near = integrate & known & (np.abs(err) < INTEGRATE_WITHIN_M)
        grown = self.integral_mps + ALTITUDE_INTEGRAL_GAIN_PER_S2 * err * dt_s
        self.integral_mps = np.where(near, np.clip(grown, -INTEGRAL_MAX_MPS, INTEGRAL_MAX_MPS), self.integral_mps)
        command = np.clip(ALTITUDE_GAIN_PER_S * err + self.integral_mps, -MAX_CLIMB_MPS, MAX_CLIMB_MPS)
        return np.where(known, command, 0.0)
