"""Each vehicle's actual velocity response, estimated online and compared with the mission's vehicle model.

Fed every control tick with the measured velocities and the commands sent (common NE frame, m/s); the estimate
(first-order lag and gain, ``core.response_estimate``) goes to the flight log and the TUI, and a vehicle whose
response differs from the model enough to matter for the gains and the safety filter's predictions, for long
enough (``PERSIST_SAMPLES``: not the fit's first excursions while it converges), gets one warning (repeated only
after it came back well within range: a hysteresis band, so an estimate hovering at a threshold does not repeat
it every few ticks).
"""

from __future__ import annotations

import numpy as np

from groundstation.core.response_estimate import ResponseEstimator, model_reference
from groundstation.core.vehicle_model import VehicleModel

LAG_RATIO_WARN = 1.5  # estimated lag more than 1.5x (or less than 1/1.5 of) the model's: warn
GAIN_DIFF_WARN = 0.3  # steady-state gain off by more than this: warn
REARM_FRACTION = 0.6  # a warned vehicle is warned again only after lag ratio and gain came back within 60 % of
# those bands (lag ratio within 1.3x, gain within 0.18)
# an excursion (from leaving the bands until back within 60 % of them) warns once it has lasted this many of the
# vehicle's informative ticks (5 s at 20 Hz): while the fit converges it strays for ~40 (stock vehicles from a row
# 3 m apart, whose first seconds are sharp separation manoeuvres: 7 of 10 demos warned, lag 2-3.5 s, gain 0.9-2)
PERSIST_SAMPLES = 100


class ResponseMonitor:
    """Estimator + the model's own reference fit + warning hysteresis, for the vehicles in fleet order."""

    def __init__(self, ids: list[int], model: VehicleModel, dt_s: float) -> None:
        self._ids = ids
        self._estimator = ResponseEstimator(len(ids), dt_s)
        self.model_lag_s, self.model_gain = model_reference(model, dt_s)
        self._warned = np.zeros(len(ids), dtype=bool)
        self._excursion_from = np.full(len(ids), -1)  # informative ticks when the excursion began (-1: none)
        self.latest = self._estimator.estimate()  # as of the last update (read by every tick's frame)
        self._judged = -1  # the estimator's update count the warnings were last judged on

    def update(self, vel_ne_mps: np.ndarray, cmd_ne_mps: np.ndarray, valid: np.ndarray) -> list[tuple[int, str]]:
        """One tick; returns (system id, text) of new warnings."""
        self._estimator.update(vel_ne_mps, cmd_ne_mps, valid)
        if self._estimator.updates == self._judged:  # same estimate, same verdict (the hysteresis is idempotent)
            return []
        self._judged = self._estimator.updates
        est = self.latest = self._estimator.estimate()
        ratio = est.lag_s / self.model_lag_s
        off = self._outside(ratio, est.gain, 1.0) & np.isfinite(ratio)
        back = ~self._outside(ratio, est.gain, REARM_FRACTION) & np.isfinite(ratio)
        began = self._excursion_from
        began = np.where(back | ~np.isfinite(ratio), -1, np.where((began < 0) & off, est.samples, began))
        self._excursion_from = began
        off &= (began >= 0) & (est.samples - began >= PERSIST_SAMPLES)  # outside now, after a lasting excursion
        warnings = []
        for k in np.flatnonzero(off & ~self._warned):
            warnings.append((self._ids[k], (
                f"vehicle {self._ids[k]} responds unlike the vehicle model: lag {est.lag_s[k]:.2f} s, gain "
                f"{est.gain[k]:.2f} (model {self.model_lag_s:.2f} s, {self.model_gain:.2f}); check its "
                "MPC_XY_VEL_* parameters against the mission's vehicle: section")))  # fmt: skip
        self._warned = (self._warned | off) & ~back
        return warnings

    def _outside(self, lag_ratio: np.ndarray, gain: np.ndarray, fraction: float) -> np.ndarray:
        """Lag ratio or gain outside ``fraction`` of the warning bands."""
        log_band = fraction * np.log(LAG_RATIO_WARN)
        return (np.abs(np.log(lag_ratio)) > log_band) | (np.abs(gain - self.model_gain) > fraction * GAIN_DIFF_WARN)
