"""Geodesy between the emulator's frames: geodetic (WGS-84), the common NED frame around the first home,
and each vehicle's local NED frame (origin at its boot position, as PX4's EKF origin)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np
import pymap3d


@dataclass(frozen=True, slots=True)
class Geodetic:
    """A WGS-84 point: degrees and metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float


_A = 6378137.0  # WGS-84 semi-major axis, m
_F = 1 / 298.257223563
_B = _A * (1 - _F)
_E2 = _F * (2 - _F)  # first eccentricity squared
_EP2 = _E2 / (1 - _E2)  # second eccentricity squared


@functools.lru_cache(maxsize=8)
def _ned_basis(ref: Geodetic) -> tuple[np.ndarray, np.ndarray]:
    """ECEF position (3,) of ref and the (3, 3) matrix whose columns are north, east, down in ECEF."""
    lat, lon = np.radians(ref.lat_deg), np.radians(ref.lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    n = _A / np.sqrt(1 - _E2 * sl * sl)
    origin = np.array([(n + ref.alt_m) * cl * co, (n + ref.alt_m) * cl * so, (n * (1 - _E2) + ref.alt_m) * sl])
    basis = np.array([[-sl * co, -so, -cl * co], [-sl * so, co, -cl * so], [cl, 0.0, -sl]])
    return origin, basis


def ned_to_geodetic(pos_ned_m: np.ndarray, ref: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic (lat_deg, lon_deg, alt_m), each (N,), of (N, 3) NED points around ref.

    Closed form (NED -> ECEF, then Bowring's formula): agrees with pymap3d.ned2geodetic to well under a
    millimetre near the ground, at a fraction of its cost (this runs every physics tick for every vehicle)."""
    origin, basis = _ned_basis(ref)
    return _ned_to_geodetic(np.ascontiguousarray(pos_ned_m, dtype=float), origin, basis)


@numba.njit(cache=True)
def _ned_to_geodetic(pos, origin, basis):
    """ned_to_geodetic's rows, one at a time (compiled by numba)."""
    n = pos.shape[0]
    lat, lon, alt = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        x = origin[0] + basis[0, 0] * pos[i, 0] + basis[0, 1] * pos[i, 1] + basis[0, 2] * pos[i, 2]
        y = origin[1] + basis[1, 0] * pos[i, 0] + basis[1, 1] * pos[i, 1] + basis[1, 2] * pos[i, 2]
        z = origin[2] + basis[2, 0] * pos[i, 0] + basis[2, 1] * pos[i, 1] + basis[2, 2] * pos[i, 2]
        p = math.hypot(x, y)
        theta = math.atan2(z * _A, p * _B)
        phi = math.atan2(z + _EP2 * _B * math.sin(theta) ** 3, p - _E2 * _A * math.cos(theta) ** 3)
        sin_lat = math.sin(phi)
        alt[i] = p * math.cos(phi) + z * sin_lat - _A * math.sqrt(1 - _E2 * sin_lat * sin_lat)
        lat[i], lon[i] = math.degrees(phi), math.degrees(math.atan2(y, x))
    return lat, lon, alt


def geodetic_to_ned(point: Geodetic, ref: Geodetic) -> np.ndarray:
    """(3,) NED position of point around ref, metres."""
    return np.array(pymap3d.geodetic2ned(point.lat_deg, point.lon_deg, point.alt_m,
                                         ref.lat_deg, ref.lon_deg, ref.alt_m), dtype=float)


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """A vehicle's local NED frame: its origin in the common frame and geodetically."""

    origin_common_m: np.ndarray  # (3,)
    origin: Geodetic
    common_ref: Geodetic

    def to_local_m(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(3,) local NED of a geodetic point."""
        return geodetic_to_ned(Geodetic(lat_deg, lon_deg, alt_m), self.common_ref) - self.origin_common_m

    def geodetic_of_local(self, pos_local_m: np.ndarray) -> Geodetic:
        """Geodetic point of a (3,) local NED position."""
        lat, lon, alt = ned_to_geodetic((self.origin_common_m + pos_local_m).reshape(1, 3), self.common_ref)
        return Geodetic(float(lat[0]), float(lon[0]), float(alt[0]))

    def amsl_m(self, down_local_m: float) -> float:
        """Altitude AMSL of a local down coordinate (flat-earth, metres)."""
        return self.origin.alt_m - down_local_m


def local_frame(origin_common_m: np.ndarray, common_ref: Geodetic) -> LocalFrame:
    """The local frame whose origin sits at origin_common_m (3,) of the common frame around common_ref."""
    lat, lon, alt = ned_to_geodetic(origin_common_m.reshape(1, 3), common_ref)
    return LocalFrame(origin_common_m.copy(), Geodetic(float(lat[0]), float(lon[0]), float(alt[0])), common_ref)
