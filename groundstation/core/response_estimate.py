"""Online estimate of each vehicle's velocity response (lag and gain) from commanded vs measured velocity.

Per vehicle, a first-order model of the horizontal velocity, both axes pooled (the response is isotropic):
``v[k+1] = a v[k] + b u[k]`` per control tick dt, fitted by recursive least squares with exponential forgetting
(memory ``memory_s``). Then ``lag_s = -dt / ln(a)`` (the equivalent first-order time constant) and
``gain = b / (1 - a)`` (steady-state velocity per commanded velocity). A tick only updates the fit when the vehicle
is being asked to change its velocity (``|u - v|`` above ``min_excitation_mps``): a hovering vehicle carries no
information, and fitting its noise would drift the estimate. PX4's response is not first order (a fast part and a
slow integrator tail): the estimate is meant to be compared with the same fit of the station's model
(``reference_response``), not with the model's parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from groundstation.core.vehicle_model import VEL, VehicleModel

LAG_MAX_S = 10.0  # a fitted lag beyond this, or a gain outside GAIN_RANGE, is no estimate yet
GAIN_RANGE = (0.2, 3.0)


@dataclass(frozen=True)
class ResponseEstimate:
    """Estimated first-order response per vehicle (NaN until enough excitation was seen). Arrays (n,)."""

    lag_s: np.ndarray
    gain: np.ndarray
    samples: np.ndarray  # (n,) informative ticks so far


class ResponseEstimator:
    """Recursive least squares on ``v[k+1] = a v[k] + b u[k]`` for n vehicles at a fixed tick ``dt_s``."""

    def __init__(self, n: int, dt_s: float, *, memory_s: float = 20.0, min_excitation_mps: float = 0.3,
                 min_samples: int = 100) -> None:  # fmt: skip
        self.n, self.dt_s = n, dt_s
        self._forget = float(np.exp(-dt_s / memory_s))
        self._min_excitation = min_excitation_mps
        self._min_samples = min_samples
        self._theta = np.tile([np.exp(-dt_s / 1.0), 1.0 - np.exp(-dt_s / 1.0)], (n, 1))  # (n, 2) [a, b]
        self._p = np.tile(np.eye(2) * 10.0, (n, 1, 1))  # (n, 2, 2) covariance
        self._samples = np.zeros(n, dtype=int)
        self._prev_v: np.ndarray | None = None
        self._prev_u: np.ndarray | None = None
        self.updates = 0  # ticks that changed the fit (the estimate is the same between two of them)

    def update(self, vel_ne_mps: np.ndarray, cmd_ne_mps: np.ndarray, valid: np.ndarray) -> None:
        """One tick: measured velocity now (n, 2), the command sent this tick (n, 2), which rows are valid (n,)."""
        v_prev, u_prev = self._prev_v, self._prev_u
        self._prev_v, self._prev_u = vel_ne_mps.copy(), cmd_ne_mps.copy()
        if v_prev is None or u_prev is None:
            return
        ok = valid & np.isfinite(v_prev).all(axis=1) & np.isfinite(u_prev).all(axis=1)
        ok &= np.isfinite(vel_ne_mps).all(axis=1)
        ok &= np.linalg.norm(u_prev - v_prev, axis=1) >= self._min_excitation
        if not ok.any():  # no informative row: the fit stays as it is
            return
        self.updates += 1
        for axis in range(2):  # both axes are samples of the same model
            x = np.stack([v_prev[:, axis], u_prev[:, axis]], axis=1)  # (n, 2) regressors
            y = vel_ne_mps[:, axis]
            px = np.einsum("nij,nj->ni", self._p, x)
            denom = self._forget + np.einsum("ni,ni->n", x, px)
            k = px / denom[:, None]
            err = y - np.einsum("ni,ni->n", x, self._theta)
            theta = self._theta + k * err[:, None]
            p = (self._p - np.einsum("ni,nj->nij", k, px)) / self._forget
            self._theta = np.where(ok[:, None], theta, self._theta)
            self._p = np.where(ok[:, None, None], p, self._p)
        self._samples += ok

    def estimate(self) -> ResponseEstimate:
        a = np.clip(self._theta[:, 0], 1e-6, 1.0 - 1e-9)
        b = self._theta[:, 1]
        lag = -self.dt_s / np.log(a)
        gain = b / (1.0 - a)
        # a fit that is not yet a plausible first-order response (too few informative ticks, a ~ 1) says nothing
        plausible = (self._samples >= self._min_samples) & (lag > 0.02) & (lag < LAG_MAX_S)
        plausible &= (gain > GAIN_RANGE[0]) & (gain < GAIN_RANGE[1])
        return ResponseEstimate(np.where(plausible, lag, np.nan), np.where(plausible, gain, np.nan),
                                self._samples.copy())  # fmt: skip


def reference_response(step_model: Callable[[np.ndarray], np.ndarray], dt_s: float,
                       duration_s: float = 60.0) -> tuple[float, float]:  # fmt: skip
    """(lag_s, gain) that ``ResponseEstimator`` finds on a vehicle model: ``step_model(u)`` maps a command
    sequence (T,) at ``dt_s`` to the model's velocity (T,). The excitation is a sequence of 1-3 m/s steps of
    4 s, like formation flight."""
    t = np.arange(0.0, duration_s, dt_s)
    levels = np.array([2.0, 0.0, 3.0, 1.0, -2.0, 0.0, 1.5, -1.0])
    u = levels[(t // 4.0).astype(int) % len(levels)]
    v = step_model(u)
    est = ResponseEstimator(1, dt_s)
    for k in range(len(t)):
        est.update(np.array([[v[k], 0.0]]), np.array([[u[k], 0.0]]), np.array([True]))
    e = est.estimate()
    return float(e.lag_s[0]), float(e.gain[0])


def model_reference(model: VehicleModel, dt_s: float) -> tuple[float, float]:
    """``reference_response`` of the station's vehicle model (its linear discrete form, delay included)."""
    d = model.discrete(dt_s)

    def simulate(u: np.ndarray) -> np.ndarray:
        z = d.state(np.zeros((1, 2)), np.zeros((1, 2)), cruise=False)
        out = np.empty(u.size)
        for k, uk in enumerate(u):
            z = d.step(z, np.array([[uk, 0.0]]))
            out[k] = z[VEL, 0, 0]
        return out

    return reference_response(simulate, dt_s)
