"""Altitudes on uneven ground: homes 1 m and 3 m apart, in lockstep (the real Station and the emulator's PX4,
MAVLink frames on a virtual-time network), judged on the emulator's truth.

PX4 takes off to MIS_TAKEOFF_ALT above each vehicle's own home and keeps correcting its home altitude by ~1 m steps
after take-off (tests/data/px4_sitl/homealt.csv); the emulator does both."""

from __future__ import annotations

import asyncio
import functools

import numpy as np

from groundstation.sim.lockstep import Lockstep
from groundstation.sim.virtual_loop import run_virtual
from sim_stub import vehicle
from tests.flight.harness import mission

# Vehicle 2's home 1 m below the first home (the origin), vehicle 3's 3 m above it, vehicle 4's 3 m below.
GROUND_ALT_M = (0.0, -1.0, 3.0, -3.0)
HOVER_S = 12.0  # formation flight sampled this long (virtual seconds)
SAMPLE_S = 0.5
# True height vs the altitude asked for: PX4 SITL's EKF altitude is biased and wanders (the emulator's: means up to
# ~0.55 m off, +-0.7 m over 20 s), so the mean over the hover is judged against that floor (a take-off judged in the
# shared frame times out for the vehicles below the origin; the formation there puts vehicles 1-3 m off) and each
# sample loosely.
MEAN_TOL_M = 0.8
SAMPLE_TOL_M = 1.5


async def hover(altitude_reference: str, seed: int) -> tuple[np.ndarray, np.ndarray, list[list[float]]]:
    """Take off and fly the formation; (true heights above each vehicle's own ground (samples, N), true altitudes
    above the origin (samples, N), each vehicle's home-altitude correction errors seen meanwhile)."""
    survey = mission("survey-line.yaml").model_copy(update={"altitude_reference": altitude_reference})
    async with Lockstep(survey, seed=seed, ground_alt_m=GROUND_ALT_M) as ls:
        await ls.station.connect()
        await ls.station.arm()
        await ls.station.takeoff(altitude_m=5.0)
        await ls.station.start_formation()
        await asyncio.sleep(8.0)  # climb/descend to the formation altitude
        alts, corrections = [], [[] for _ in GROUND_ALT_M]
        for _ in range(int(HOVER_S / SAMPLE_S)):
            alts.append([t.altitude_m for t in ls.truth()])
            for k, v in enumerate(ls.engine.vehicles):
                corrections[k].append(v.home_alt_error_m)
            await asyncio.sleep(SAMPLE_S)
    alt = np.array(alts)
    return alt - np.array(GROUND_ALT_M), alt, corrections


@functools.cache
def hovered(altitude_reference: str, seed: int) -> tuple[np.ndarray, np.ndarray, list[list[float]]]:
    return run_virtual(hover(altitude_reference, seed))


def assert_near(values: np.ndarray, target_m: float) -> None:
    err = values - target_m
    assert np.abs(err.mean(axis=0)).max() < MEAN_TOL_M, (err.mean(axis=0), err.min(axis=0), err.max(axis=0))
    assert np.abs(err).max() < SAMPLE_TOL_M, (err.min(axis=0), err.max(axis=0))


def test_each_vehicle_takes_off_and_flies_above_its_own_home() -> None:
    survey = mission("survey-line.yaml")
    for seed in (1, 2):
        # the take-off completes for everyone (judged in the shared frame, it timed out for the vehicles below the
        # origin), and the formation holds each vehicle at the altitude above its own home
        height, _, _ = hovered("home", seed)
        assert_near(height, survey.altitude_m)


def test_altitude_hold_does_not_follow_px4s_home_altitude_corrections(monkeypatch) -> None:
    _, alt, corrections = hovered("home", 1)
    assert max(np.ptp(c) for c in corrections) > 1.0  # PX4's HOME_POSITION / relative_alt jumped by metres
    monkeypatch.setattr(vehicle, "HOME_ALT_STEP_SIGMA_M", 0.0)
    _, alt_without, corrections_without = run_virtual(hover("home", 1))
    assert max(np.ptp(c) for c in corrections_without) == 0.0
    assert np.array_equal(alt, alt_without)  # the same flight to the bit: nothing followed the jumps


def test_origin_reference_flies_one_flat_formation_above_the_shared_origin() -> None:
    survey = mission("survey-line.yaml")
    _, alt, _ = hovered("origin", 3)
    assert_near(alt, survey.altitude_m)
