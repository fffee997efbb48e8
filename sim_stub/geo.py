"""Geodesy between the emulator's frames: geodetic (WGS-84), the common NED frame around the first home,
and each vehicle's local NED frame (origin at its boot position, as PX4's EKF origin)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True, slots=True)
class Geodetic:
    """A WGS-84 point: degrees and metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def ned_to_geodetic(pos_ned_m: np.ndarray, ref: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic (lat_deg, lon_deg, alt_m), each (N,), of (N, 3) NED points around ref."""
    return pymap3d.ned2geodetic(pos_ned_m[:, 0], pos_ned_m[:, 1], pos_ned_m[:, 2],
                                ref.lat_deg, ref.lon_deg, ref.alt_m)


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
