"""Pure safety checks for the live loop: geofence lookahead, pairwise separation, speed clamp.

Positions are common-frame NED (metres, down positive): altitude = -down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.control import clamp_speed
from groundstation.errors import FormationError

__all__ = [
    "Geofence",
    "breach_within",
    "clamp_speed",
    "inside_geofence",
    "landing_waves",
    "min_separation",
    "pairwise_distances",
    "px4_land_point_ne",
]

PX4_MPC_ACC_HOR_MPS2 = 3.0  # PX4's default auto-mode horizontal acceleration (its land point's braking distance)
PX4_BRAKE_DELAY_S = 0.6  # the delay term of PX4's braking distance (TrajMath: accel_delay_max / jerk = 0.6 s)


@dataclass(frozen=True, eq=False)
class Geofence:
    """A horizontal polygon ``polygon_ne_m`` (k, 2) or a circle (``radius_m`` around ``center_ne_m``), plus altitudes.

    Exactly one of ``polygon_ne_m`` / ``radius_m`` is given. Altitudes in metres above the common origin.
    """

    polygon_ne_m: np.ndarray | None = None
    radius_m: float | None = None
    center_ne_m: tuple[float, float] = (0.0, 0.0)
    min_alt_m: float = -np.inf
    max_alt_m: float = np.inf

    def __post_init__(self) -> None:
        if (self.polygon_ne_m is None) == (self.radius_m is None):
            raise FormationError("a geofence is either a polygon or a circle radius (exactly one of them)")
        if self.polygon_ne_m is not None:
            poly = np.asarray(self.polygon_ne_m, dtype=float)
            if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
                raise FormationError(
                    f"a geofence polygon needs at least 3 (north, east) vertices, got {poly.shape}"
                )
            object.__setattr__(self, "polygon_ne_m", poly)
        elif not self.radius_m > 0:
            raise FormationError(f"a geofence radius must be positive, got {self.radius_m}")
        if not self.min_alt_m < self.max_alt_m:
            raise FormationError(f"geofence min altitude {self.min_alt_m} must be below max {self.max_alt_m}")


def inside_geofence(pos_ned_m: np.ndarray, fence: Geofence) -> np.ndarray:
    """(...,) bool: points ``pos_ned_m`` (..., 3) inside the fence (horizontal area and altitude band)."""
    pos = np.asarray(pos_ned_m, dtype=float)
    alt = -pos[..., 2]
    ok_alt = (alt >= fence.min_alt_m) & (alt <= fence.max_alt_m)
    ne = pos[..., :2]
    if fence.polygon_ne_m is None:
        d = ne - np.asarray(fence.center_ne_m, dtype=float)
        return ok_alt & (np.einsum("...k,...k->...", d, d) <= fence.radius_m**2)
    a = fence.polygon_ne_m
    b = np.roll(a, -1, axis=0)
    x, y = (
        ne[..., None, 0],
        ne[..., None, 1],
    )  # ray toward +east from each point, crossing count (even-odd rule)
    crosses = (a[:, 0] > x) != (b[:, 0] > x)
    with np.errstate(divide="ignore", invalid="ignore"):
        y_cross = a[:, 1] + (x - a[:, 0]) * (b[:, 1] - a[:, 1]) / (b[:, 0] - a[:, 0])
    inside = (np.count_nonzero(crosses & (y < y_cross), axis=-1) % 2) == 1
    return ok_alt & inside


def breach_within(
    pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, fence: Geofence, lookahead_s: float, samples: int = 5
) -> np.ndarray:
    """(n,) bool: vehicles outside the fence now or at any of ``samples`` points of straight flight up to
    ``lookahead_s`` seconds ahead at their current velocity (n, 3)."""
    t = np.linspace(0.0, lookahead_s, samples + 1)
    path = pos_ned_m[:, None, :] + vel_ned_mps[:, None, :] * t[None, :, None]  # (n, samples + 1, 3)
    return ~inside_geofence(path, fence).all(axis=1)


def pairwise_distances(pos_m: np.ndarray) -> np.ndarray:
    """(n, n) Euclidean distances between the rows of ``pos_m`` (n, k), metres."""
    diff = pos_m[:, None, :] - pos_m[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def separation_m(delta_ned_m: np.ndarray, vertical_m: float) -> np.ndarray:
    """Separation (m) of pairs from their position differences (..., 3) NED metres: the horizontal distance, or,
    for pairs whose altitudes differ by at least ``vertical_m``, the larger of that and the altitude difference
    (a cylinder: a pair is closer than d only if it is within d horizontally and within ``vertical_m``, d <=
    ``vertical_m``, vertically)."""
    horizontal = np.hypot(delta_ned_m[..., 0], delta_ned_m[..., 1])
    vertical = np.abs(delta_ned_m[..., 2])
    return np.where(vertical >= vertical_m, np.maximum(horizontal, vertical), horizontal)


def min_separation(pos_m: np.ndarray) -> float:
    """Smallest distance between two rows of ``pos_m`` (n, k); ``inf`` for fewer than two vehicles."""
    if pos_m.shape[0] < 2:
        return float("inf")
    d = pairwise_distances(pos_m)
    return float(d[np.triu_indices(pos_m.shape[0], 1)].min())


def px4_land_point_ne(pos_ned_m: np.ndarray | None, vel_ned_mps: np.ndarray | None) -> np.ndarray:
    """(2,) where PX4's AUTO.LAND will hold a vehicle (north/east in the frame of ``pos_ned_m``, metres): its
    position moved on along its velocity by the braking distance ``v (v / (2 MPC_ACC_HOR) + 0.6 s)``
    (``Land::on_activation`` -> ``Navigator::preproject_stop_point``, PX4's default MPC_ACC_HOR). NaN when the
    position is unknown; no velocity: the position itself."""
    if pos_ned_m is None:
        return np.full(2, np.nan)
    vel = np.zeros(2) if vel_ned_mps is None else np.nan_to_num(np.asarray(vel_ned_mps, dtype=float)[:2])
    speed = float(np.hypot(vel[0], vel[1]))
    return np.asarray(pos_ned_m, dtype=float)[:2] + vel * (speed / (2.0 * PX4_MPC_ACC_HOR_MPS2) + PX4_BRAKE_DELAY_S)


def landing_waves(pos_ne_m: np.ndarray, clearance_m: float, zone_m: float = 0.0) -> list[list[int]]:
    """Rows of ``pos_ne_m`` (n, 2) in landing waves: within a wave every two vehicles are at least
    ``clearance_m`` apart; a wave lands once the one before is on the ground, so two closer vehicles never
    descend together. And no vehicle outside a wave is closer than ``zone_m`` to two of its vehicles: a vehicle
    waiting in the air gives way to each landing one's zone (the safety filter keeps it out), which it cannot do
    for two at once from between them (it was pushed out sideways at up to 9 m/s, into its neighbour). Greedy in
    row order (each vehicle joins the first wave it fits); one wave when all are clear."""
    dist = pairwise_distances(np.asarray(pos_ne_m, dtype=float))
    near = dist < zone_m  # NaN (unknown position): never near, never clear
    rows = np.arange(dist.shape[0])

    def fits(k: int, wave: list[int]) -> bool:
        members = [*wave, k]
        outside = np.setdiff1d(rows, members)
        return all(dist[k, j] >= clearance_m for j in wave) and bool(
            (near[np.ix_(outside, members)].sum(axis=1) <= 1).all())

    waves: list[list[int]] = []
    for k in rows.tolist():
        wave = next((w for w in waves if fits(k, w)), None)
        if wave is None:
            waves.append([k])
        else:
            wave.append(k)
    return waves
