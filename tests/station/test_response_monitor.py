"""The response warning is given once per excursion, and only for one that lasts: an estimate hovering at the
threshold does not flood the operator's event log (seen in the Monte Carlo: the same warning every second or two),
and the fit's first strays while it converges do not warn of a vehicle that is fine."""

import numpy as np

from groundstation.core.response_estimate import ResponseEstimate
from groundstation.core.vehicle_model import VehicleModel
from groundstation.engine.response_monitor import LAG_RATIO_WARN, PERSIST_SAMPLES, ResponseMonitor


class _Scripted:
    """Stands in for the estimator: returns the scripted lag ratios (times the model's lag) one per update, each
    after ``per_update`` more informative ticks."""

    def __init__(self, monitor: ResponseMonitor, ratios: list[float], per_update: int) -> None:
        self._lags = [r * monitor.model_lag_s for r in ratios]
        self._gain = monitor.model_gain
        self._per_update = per_update
        self.updates = 0  # as the estimator's: ticks that changed the fit (here every one)

    def update(self, *_: object) -> None:
        self.updates += 1

    def estimate(self) -> ResponseEstimate:
        lag = self._lags.pop(0)
        return ResponseEstimate(np.array([lag]), np.array([self._gain]), np.array([self.updates * self._per_update]))


def _warnings(ratios: list[float], per_update: int = PERSIST_SAMPLES // 2) -> int:
    monitor = ResponseMonitor([7], VehicleModel(), 0.05)
    monitor._estimator = _Scripted(monitor, ratios, per_update)  # type: ignore[assignment]
    zero = np.zeros((1, 2))
    return sum(len(monitor.update(zero, zero, np.array([True]))) for _ in ratios)


def test_an_estimate_hovering_at_the_threshold_warns_once() -> None:
    w = LAG_RATIO_WARN
    hovering = [1.0, w * 1.02, w * 0.98, w * 1.03, w * 0.97, w * 1.01, 1.0 / (w * 1.02), w * 1.02]
    assert _warnings(hovering) == 1


def test_a_vehicle_that_came_back_and_left_again_is_warned_again() -> None:
    w = LAG_RATIO_WARN
    assert _warnings([1.0, w * 1.05, w * 1.05, w * 1.05, 1.05, w * 1.05, w * 1.05, w * 1.05]) == 2


def test_an_excursion_shorter_than_the_persistence_does_not_warn() -> None:
    """While the fit converges it strays out of the bands for ~40 informative ticks and comes back."""
    w = LAG_RATIO_WARN
    strays = [1.0, w * 2.0, w * 2.0, w * 2.0, w * 2.0, 1.0, 1.0]  # 4 updates of 20 ticks: 80 < PERSIST_SAMPLES
    assert _warnings(strays, per_update=20) == 0
    assert _warnings(strays[:1] + [w * 2.0] * 6, per_update=20) == 1  # the same excursion, lasting: warned
