"""The emulator's fast NED -> geodetic conversion agrees with pymap3d (what a ground station uses to go back)."""

from __future__ import annotations

import numpy as np
import pymap3d

from sim_stub import PX4_HOME
from sim_stub.geo import local_frame, ned_to_geodetic


def test_matches_pymap3d_to_a_micrometre_within_5_km():
    rng = np.random.default_rng(7)
    points = np.column_stack([rng.uniform(-5000, 5000, 500), rng.uniform(-5000, 5000, 500),
                              rng.uniform(-500, 10, 500)])
    lat, lon, alt = ned_to_geodetic(points, PX4_HOME)
    back = np.column_stack(pymap3d.geodetic2ned(lat, lon, alt, PX4_HOME.lat_deg, PX4_HOME.lon_deg, PX4_HOME.alt_m))
    assert np.abs(back - points).max() < 1e-6


def test_local_frame_round_trip():
    frame = local_frame(np.array([12.0, -30.0, 0.0]), PX4_HOME)
    point = frame.geodetic_of_local(np.array([5.0, 6.0, -7.0]))
    assert np.allclose(frame.to_local_m(point.lat_deg, point.lon_deg, point.alt_m), [5.0, 6.0, -7.0], atol=1e-6)
