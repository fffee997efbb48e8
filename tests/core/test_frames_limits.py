"""Geodetic <-> common NED frame, geofence lookahead, separation checks."""

import numpy as np
import pytest

from groundstation.core import (
    GeodeticOrigin,
    Geofence,
    breach_within,
    geodetic_to_ned,
    inside_geofence,
    min_separation,
    ned_to_geodetic,
    pairwise_distances,
)
from groundstation.core.limits import landing_waves, px4_land_point_ne, separation_m
from groundstation.errors import FormationError

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL default home


def test_geodetic_to_ned_offsets_and_round_trip():
    ned = geodetic_to_ned(
        [47.397742 + 0.001, 47.397742], [8.545594, 8.545594 + 0.001], [488.0, 478.0], ORIGIN
    )
    assert ned.shape == (2, 3)
    assert ned[0, 0] == pytest.approx(111.2, abs=0.5) and abs(ned[0, 1]) < 1e-6  # 0.001 deg north ~ 111 m
    assert ned[1, 1] == pytest.approx(75.3, abs=0.5) and ned[1, 2] == pytest.approx(
        10.0, abs=0.01
    )  # 10 m lower
    lat, lon, alt = ned_to_geodetic(ned, ORIGIN)
    assert np.allclose(lat, [47.398742, 47.397742], atol=1e-9)
    assert np.allclose(lon, [8.545594, 8.546594], atol=1e-9)
    assert np.allclose(alt, [488.0, 478.0], atol=1e-6)


SQUARE = Geofence(
    polygon_ne_m=np.array([[-50, -50], [-50, 50], [50, 50], [50, -50.0]]), min_alt_m=2.0, max_alt_m=30.0
)


def test_polygon_and_altitude_fence():
    pos = np.array([[0, 0, -10.0], [60, 0, -10], [0, -55, -10], [0, 0, -1], [0, 0, -31], [49, 49, -29]])
    assert inside_geofence(pos, SQUARE).tolist() == [True, False, False, False, False, True]


def test_concave_polygon():
    l_shape = Geofence(polygon_ne_m=np.array([[0, 0], [0, 20], [10, 20], [10, 10], [20, 10], [20, 0.0]]))
    pts = np.array([[5, 5, 0], [15, 15, 0], [15, 5, 0], [5, 15, 0.0]])
    assert inside_geofence(pts, l_shape).tolist() == [True, False, True, True]


def test_breach_within_lookahead():
    pos = np.array([[40, 0, -10.0], [40, 0, -10], [0, 0, -10], [0, 0, -10]])
    vel = np.array([[5, 0, 0.0], [-5, 0, 0], [0, 0, 0], [0, 0, 8]])  # last one descends 8 m/s
    assert breach_within(pos, vel, SQUARE, 3.0).tolist() == [True, False, False, True]
    circle = Geofence(radius_m=100.0)
    assert breach_within(pos, vel * 20, circle, 1.0).tolist() == [True, False, False, False]


def test_bad_geofence_is_refused():
    with pytest.raises(FormationError, match="exactly one"):
        Geofence()
    with pytest.raises(FormationError, match="at least 3"):
        Geofence(polygon_ne_m=np.array([[0, 0], [1, 1.0]]))
    with pytest.raises(FormationError, match="min altitude"):
        Geofence(radius_m=5.0, min_alt_m=10.0, max_alt_m=5.0)


def test_pairwise_distances_and_min_separation():
    pos = np.array([[0, 0.0], [3, 4], [0, 10]])
    assert np.allclose(pairwise_distances(pos), [[0, 5, 10], [5, 0, np.hypot(3, 6)], [10, np.hypot(3, 6), 0]])
    assert min_separation(pos) == pytest.approx(5.0)
    assert min_separation(pos[:1]) == float("inf")


def test_separation_is_horizontal_unless_the_altitudes_differ_by_the_vertical_clearance():
    delta = np.array([[3.0, 4.0, 0.5], [1.0, 0.0, 3.9], [1.0, 0.0, -4.0], [6.0, 0.0, 4.0]])
    assert np.allclose(separation_m(delta, 4.0), [5.0, 1.0, 4.0, 6.0])
    assert separation_m(delta[None], 4.0).shape == (1, 4)


def test_landing_waves_keep_every_pair_of_a_wave_the_clearance_apart():
    line = np.array([[0, 0.0], [0, 4], [0, 8], [0, 12]])  # neighbours 4 m apart
    assert landing_waves(line, 3.0) == [[0, 1, 2, 3]]  # all clear: one wave
    assert landing_waves(line, 5.0) == [[0, 2], [1, 3]]  # alternate vehicles
    assert landing_waves(line, 8.5) == [[0, 3], [1], [2]]
    square = np.array([[0, 0.0], [0, 4], [4, 0], [4, 4]])
    for clearance in (3.0, 4.0, 5.0, 6.0):
        waves = landing_waves(square, clearance)
        assert sorted(k for w in waves for k in w) == [0, 1, 2, 3]
        for wave in waves:
            d = pairwise_distances(square[wave])
            assert (d[np.triu_indices(len(wave), 1)] >= clearance).all()
    unknown = np.array([[0, 0.0], [np.nan, np.nan], [0, 20]])
    assert landing_waves(unknown, 5.0) == [[0, 2], [1]]  # an unknown position lands on its own
    assert landing_waves(unknown, 5.0, 4.5) == [[0, 2], [1]]


def test_no_vehicle_waits_between_two_landing_ones():
    line = np.array([[0, 0.0], [0, 4], [0, 8], [0, 12]])
    assert landing_waves(line, 5.0) == [[0, 2], [1, 3]]  # 1 would wait 4 m from both 0 and 2
    assert landing_waves(line, 5.0, 4.5) == [[0, 3], [1], [2]]  # each waiting vehicle near one landing one
    rng = np.random.default_rng(3)
    for _ in range(50):
        pos = rng.uniform(0, 15, (6, 2))
        waves = landing_waves(pos, 5.5, 4.5)
        assert sorted(k for w in waves for k in w) == list(range(6))
        for wave in waves:
            d = pairwise_distances(pos)
            assert (d[np.ix_(wave, wave)][np.triu_indices(len(wave), 1)] >= 5.5).all()
            outside = [k for k in range(6) if k not in wave]
            assert ((d[np.ix_(outside, wave)] < 4.5).sum(axis=1) <= 1).all()


def test_px4s_land_point_is_the_position_moved_on_by_its_braking_distance():
    assert np.allclose(px4_land_point_ne(np.array([1.0, 2.0, -5.0]), np.zeros(3)), [1.0, 2.0])
    ahead = px4_land_point_ne(np.array([0.0, 0.0, -5.0]), np.array([0.0, -2.0, 0.0]))  # 2 m/s west
    assert np.allclose(ahead, [0.0, -2.0 * (2.0 / 6.0 + 0.6)])  # v (v / (2 MPC_ACC_HOR) + 0.6 s)
    assert np.isnan(px4_land_point_ne(None, None)).all()
