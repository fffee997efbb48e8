"""Geodetic (WGS-84) <-> common local NED frame around a shared origin, with pymap3d (pure maths).

Each PX4 has its own local frame; the station puts every vehicle into one NED frame (metres: north, east, down)
around a ``GeodeticOrigin`` from their global positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the common NED frame: latitude/longitude in degrees, altitude in metres (AMSL or ellipsoid, as long
    as vehicle altitudes use the same reference)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


def geodetic_to_ned(
    lat_deg: np.ndarray | float,
    lon_deg: np.ndarray | float,
    alt_m: np.ndarray | float,
    origin: GeodeticOrigin,
) -> np.ndarray:
    """(..., 3) NED position in metres of geodetic points (broadcast shapes ``...``) relative to ``origin``."""
    n, e, d = pymap3d.geodetic2ned(
        np.asarray(lat_deg, dtype=float),
        np.asarray(lon_deg, dtype=float),
        np.asarray(alt_m, dtype=float),
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1)


def ned_to_geodetic(ned_m: np.ndarray, origin: GeodeticOrigin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m), each of shape ``...``, of NED points ``ned_m`` (..., 3) around ``origin``."""
    ned = np.asarray(ned_m, dtype=float)
    lat, lon, alt = pymap3d.ned2geodetic(
        ned[..., 0], ned[..., 1], ned[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)
