"""Artificial potential field around vertical cylinders, rotational force, vehicle separation (eqs. 5-10).

Repulsion (decided against the printed eqs. 7-8): eq. (8) is the gradient, not the negative gradient, of eq. (7),
so eq. (7) as printed pulls toward the obstacle, and with beta1 = 30 and distances in metres eq. (8) is ~1e-5 at
100-m scales. We keep eq. (8)'s shape but measure distance across the influence band: with
``s = (d - r_c) / (R - r_c)`` in (0, 1] (d distance to the axis, r_c collision radius, R influence radius),

    U(d) = beta1 (R - r_c) (1/s + 2 ln s - s)          for r_c < d <= R, 0 beyond R
    F    = -grad U = beta1 (1/s - 1)^2 * (unit vector away from the axis)

``U`` is eq. (7) with the sign fixed and distances normalised; ``F`` is zero (with zero slope) at ``d = R``, grows
without bound as ``d -> r_c`` and does not depend on the length scale, so the paper's beta1 gives real avoidance for
250-m and for 5-m formations alike. ``s`` is clipped at ``S_MIN`` so a vehicle inside the collision radius gets a
huge but finite push outward.

Rotational force (eq. 10): magnitude ``zeta1 |F_m|`` per obstacle, perpendicular to its repulsion (tangent to the
cylinder), active within ``eta1 R``. Rules (``rotation_rule``):
- ``"clockwise"`` (default) / ``"counterclockwise"``: every obstacle turns the vehicle the same way. Around a
  cluster of obstacles the turns add up, so the vehicle slides along the cluster and out of the trap: this escapes
  the single-obstacle saddle (target straight behind, Fig. 4a) and two overlapping obstacles (Fig. 4c). The side
  the vehicle passes on is still chosen mostly by its own tracking force, so the fixed sense rarely costs a detour.
- ``"paper"``: turn toward the side of each obstacle the target is on. Between two overlapping obstacles the two
  turns point in opposite directions and cancel, and the vehicle stays in the trap (kept for comparison).
A target-side rule for the whole cluster was tried and rejected: in the concave dent between two obstacles the
side flips whenever the vehicle crosses the axis, which holds it in the dent.
Traps whose gap is closed only by the influence bands (collision discs apart) are deeper: with a 2-m collision and
10-m influence radius, obstacles 5-6 m apart need zeta1 >= 0.2 and 8 m apart zeta1 >= 0.5 (the paper's 0.05 only
escapes overlapping collision discs).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.spatial.distance

from groundstation.errors import FormationError

ROTATION_RULES = ("clockwise", "counterclockwise", "paper")
S_MIN = 1e-3  # smallest normalised band distance used (inside the collision radius)


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Vertical cylinders in the common frame: ``centers_ne_m`` (m, 2), radii (m,) in metres.

    Derived on construction: ``band_m`` (m,) = influence - collision, ``centers_c`` (m,) complex centres,
    ``min_gap_m`` (m,) = S_MIN * band_m, and the pair screen ``screen`` (3, m) / ``screen_offset`` (m,):
    ``[north, east, north^2 + east^2] @ screen < screen_offset`` for positions within (1 + 5e-7) influence radii.
    """

    centers_ne_m: np.ndarray
    collision_radius_m: np.ndarray
    influence_radius_m: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.centers_ne_m, dtype=float).reshape(-1, 2)
        rc = np.asarray(self.collision_radius_m, dtype=float).reshape(-1)
        ri = np.asarray(self.influence_radius_m, dtype=float).reshape(-1)
        if not (c.shape[0] == rc.size == ri.size):
            raise FormationError("obstacle arrays must have the same length")
        if np.any(~np.isfinite(c)) or np.any(rc < 0) or np.any(ri <= rc):
            raise FormationError(
                "every obstacle needs finite centre, collision radius >= 0 and influence > collision"
            )
        for name, value in (
            ("centers_ne_m", c),
            ("collision_radius_m", rc),
            ("influence_radius_m", ri),
            ("band_m", ri - rc),  # (m,) influence - collision radius
            ("centers_c", as_complex(c)),  # (m,) centres as north + 1j * east
            ("min_gap_m", S_MIN * (ri - rc)),
            ("screen", np.vstack([-2.0 * c.T, np.ones((1, c.shape[0]))])),  # (3, m)
            ("screen_offset", ri * ri * (1.0 + 1e-6) - np.einsum("mk,mk->m", c, c)),  # (m,) m^2
        ):  # (m,) smallest distance beyond the collision radius
            object.__setattr__(self, name, value)

    @classmethod
    def empty(cls) -> Obstacles:
        """No obstacles."""
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    @classmethod
    def from_cylinders(cls, cylinders: list | tuple) -> Obstacles:
        """From objects with ``north_m, east_m, collision_radius_m, influence_radius_m`` (e.g. state.Obstacle)."""
        if not cylinders:
            return cls.empty()
        return cls(
            np.array([[o.north_m, o.east_m] for o in cylinders], dtype=float),
            np.array([o.collision_radius_m for o in cylinders], dtype=float),
            np.array([o.influence_radius_m for o in cylinders], dtype=float),
        )

    def __len__(self) -> int:
        return int(self.centers_ne_m.shape[0])


# Internally a horizontal vector (north, east) is the complex number north + 1j * east: one numpy call then does
# a norm (abs), a 90-degree clockwise turn (* 1j, seen from above) or a pairwise difference, which keeps the
# number of numpy calls per control step small (their overhead dominates for a few vehicles).


def as_complex(vec_ne: np.ndarray) -> np.ndarray:
    """(n,) complex north + 1j * east of ``vec_ne`` (n, 2); a view of a contiguous float64 array (no copy)."""
    if type(vec_ne) is np.ndarray and vec_ne.dtype == np.float64:
        try:
            return vec_ne.view(np.complex128)[:, 0]
        except (ValueError, IndexError):  # not contiguous in its last axis, or not (n, 2)
            pass
    a = np.asarray(vec_ne, dtype=np.float64)
    return a[..., 0] + 1j * a[..., 1]


def as_ne(z: np.ndarray) -> np.ndarray:
    """(n, 2) float (north, east) of complex ``z`` (n,)."""
    try:
        return z.view(np.float64).reshape(-1, 2)
    except ValueError:
        return np.ascontiguousarray(z).view(np.float64).reshape(-1, 2)


def band_weights(
    dist: np.ndarray,
    collision_m: np.ndarray | float,
    band_m: np.ndarray | float,
    min_gap_m: np.ndarray | float,
) -> np.ndarray:
    """``(1/s - 1)^2 / d`` for distances ``dist`` (any shape): a force is ``gain * offset * weight``.

    ``1/s = band / (d - r_c)`` with ``d - r_c`` floored at ``min_gap_m`` (= S_MIN * band); zero beyond the band.
    ``d`` is floored at 1e-12 m in the last division, so a zero distance (a vehicle on an axis, or on another
    vehicle: offset 0, no direction) gives a finite weight and a zero force instead of 0/0.
    """
    q = np.fmax(band_m / np.maximum(dist - collision_m, min_gap_m) - 1.0, 0.0)  # fmax: NaN -> 0
    return q * q / np.maximum(dist, 1e-12)


def obstacle_forces_c(z: np.ndarray, obstacles: Obstacles, beta1: float) -> tuple[np.ndarray, np.ndarray]:
    """(per-obstacle repulsions (n, m) complex, distances to the axes (n, m)) for positions ``z`` (n,) complex."""
    d, dist, w = obstacle_weights_c(z, obstacles)
    return beta1 * d * w, dist


def obstacle_weights_c(z: np.ndarray, obstacles: Obstacles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offsets from the axes (n, m) complex, distances (n, m), band weights (n, m)): repulsion = beta1 d w."""
    d = z[:, None] - obstacles.centers_c
    dist = np.abs(d)
    return d, dist, band_weights(dist, obstacles.collision_radius_m, obstacles.band_m, obstacles.min_gap_m)


def obstacle_sum_c(z: np.ndarray, obstacles: Obstacles) -> np.ndarray | None:
    """(n,) complex ``sum_m d_m w_m`` (the total repulsion divided by beta1) for positions ``z`` (n,) complex, or
    None when no vehicle is inside an influence radius (the common case, two extra numpy calls to find out).

    Large problems evaluate only the vehicle-obstacle pairs inside the influence radius."""
    n, m = z.shape[0], len(obstacles)
    if n * m > 256:
        return _obstacle_sum_sparse(z, obstacles)
    d = z[:, None] - obstacles.centers_c
    dist = np.abs(d)
    if np.minimum.reduce(dist - obstacles.influence_radius_m, axis=None) >= 0.0:
        return None
    w = band_weights(dist, obstacles.collision_radius_m, obstacles.band_m, obstacles.min_gap_m)
    return np.add.reduce(d * w, axis=1)


def _obstacle_sum_sparse(z: np.ndarray, obstacles: Obstacles) -> np.ndarray | None:
    """``obstacle_sum_c`` for many pairs: squared distances minus squared influence radii for all pairs from one
    real (n, 3) @ (3, m) product, then the exact band weights for the pairs inside (slightly enlarged) radii."""
    n = z.shape[0]
    zz = np.empty((n, 3))
    zz[:, :2] = as_ne(z)
    zz[:, 2] = np.abs(z) ** 2
    # flat indices: much faster than a 2-D nonzero
    inside = np.flatnonzero(zz @ obstacles.screen < obstacles.screen_offset)
    if inside.size == 0:
        return None
    ii, jj = np.divmod(inside, obstacles.screen_offset.shape[0])
    d = z[ii] - obstacles.centers_c[jj]
    w = band_weights(
        np.abs(d),
        obstacles.collision_radius_m[jj],
        obstacles.band_m[jj],
        obstacles.min_gap_m[jj],
    )
    f = d * w
    return np.bincount(ii, f.real, n) + 1j * np.bincount(ii, f.imag, n)


def rotation_c(forces: np.ndarray, to_target: np.ndarray, zeta1: float, rule: str) -> np.ndarray:
    """(n,) complex rotational force from per-obstacle repulsions ``forces`` (n, m) (already masked to the eta1
    range) and target directions ``to_target`` (n,) complex."""
    if rule == "clockwise":
        return (1j * zeta1) * np.add.reduce(forces, axis=1)
    if rule == "counterclockwise":
        return (-1j * zeta1) * np.add.reduce(forces, axis=1)
    if rule == "paper":
        tangent = 1j * forces
        side = np.where((tangent * np.conj(to_target)[:, None]).real >= 0, zeta1, -zeta1)
        return np.add.reduce(side * tangent, axis=1)
    raise FormationError(f"unknown rotation rule {rule!r} (expected one of {', '.join(ROTATION_RULES)})")


def repulsion_potential(pos_ne_m: np.ndarray, obstacles: Obstacles, beta1: float) -> np.ndarray:
    """(n,) total repulsive potential ``sum_m U_m`` (m^2/s^2 per unit mass) at ``pos_ne_m`` (n, 2)."""
    dist = np.abs(as_complex(pos_ne_m)[:, None] - obstacles.centers_c)
    s = np.maximum((dist - obstacles.collision_radius_m) / obstacles.band_m, S_MIN)
    u = beta1 * obstacles.band_m * (1.0 / s + 2.0 * np.log(s) - s)
    return np.where(s < 1.0, u, 0.0).sum(axis=1)


def repulsion(pos_ne_m: np.ndarray, obstacles: Obstacles, beta1: float) -> np.ndarray:
    """(n, 2) total repulsive force per unit mass (m/s^2), the negative gradient of ``repulsion_potential``."""
    forces, _ = obstacle_forces_c(as_complex(pos_ne_m), obstacles, beta1)
    return as_ne(np.add.reduce(forces, axis=1))


def rotational_force(
    pos_ne_m: np.ndarray,
    target_ne_m: np.ndarray,
    obstacles: Obstacles,
    beta1: float,
    zeta1: float,
    eta1: float,
    rule: str = "clockwise",
) -> np.ndarray:
    """(n, 2) rotational force per unit mass (m/s^2) perpendicular to the repulsion (see module docstring).

    ``target_ne_m`` (n, 2) decides the turning side for the ``paper`` rule.
    """
    z = as_complex(pos_ne_m)
    forces, dist = obstacle_forces_c(z, obstacles, beta1)
    forces = forces * (dist <= eta1 * obstacles.influence_radius_m)
    return as_ne(rotation_c(forces, as_complex(target_ne_m) - z, zeta1, rule))


def separation_potential(pos_ne_m: np.ndarray, min_m: float, influence_m: float, gain: float) -> float:
    """Total vehicle-vehicle potential (same band shape as the obstacles, each pair counted once)."""
    dist = scipy.spatial.distance.pdist(np.asarray(pos_ne_m, dtype=float))
    s = np.maximum((dist - min_m) / (influence_m - min_m), S_MIN)
    u = gain * (influence_m - min_m) * (1.0 / s + 2.0 * np.log(s) - s)
    return float(np.where(s < 1.0, u, 0.0).sum())


@lru_cache(maxsize=8)
def _diagonal_inf(n: int) -> np.ndarray:
    """(n, n) zeros with +inf on the diagonal (added to pairwise distances to ignore self-pairs)."""
    return np.diag(np.full(n, np.inf))


def separation_force_c(
    z: np.ndarray, pos_ne_m: np.ndarray, min_m: float, influence_m: float, gain: float
) -> np.ndarray | None:
    """(n,) complex vehicle-vehicle repulsion for positions ``z`` (n,) complex / ``pos_ne_m`` (n, 2), or None when
    no pair is closer than ``influence_m`` (the common case). Dense pairs up to 64 vehicles, a sort and sweep
    beyond."""
    n = z.shape[0]
    if n < 2:
        return None
    if n <= 64:
        dist = np.abs(z[:, None] - z) + _diagonal_inf(n)
        if np.minimum.reduce(dist, axis=None) >= influence_m:
            return None
        ii, jj = np.nonzero(dist < influence_m)  # ordered pairs: both (i, j) and (j, i)
        d = z[ii] - z[jj]
        w = band_weights(np.abs(d), min_m, influence_m - min_m, S_MIN * (influence_m - min_m))
        f = gain * d * w
        return np.bincount(ii, f.real, n) + 1j * np.bincount(ii, f.imag, n)
    return _separation_sweep(z, min_m, influence_m, gain)


def _separation_sweep(z: np.ndarray, min_m: float, influence_m: float, gain: float) -> np.ndarray | None:
    """``separation_force_c`` for many vehicles: sort along the axis of larger spread, take as candidates the pairs
    closer than ``influence_m`` along it (one searchsorted), keep those closer than ``influence_m``."""
    n = z.shape[0]
    ne = as_ne(z)
    north, east = ne[:, 0], ne[:, 1]
    north_span = np.maximum.reduce(north) - np.minimum.reduce(north)
    axis = north if north_span >= np.maximum.reduce(east) - np.minimum.reduce(east) else east
    order = np.argsort(axis)
    along = axis[order]
    count = np.searchsorted(along, along + influence_m) - np.arange(1, n + 1)  # candidates after each vehicle
    total = int(np.add.reduce(count))
    if total == 0:
        return None
    ii = np.repeat(np.arange(n), count)
    jj = np.arange(total) + np.repeat(np.arange(1, n + 1) - (np.cumsum(count) - count), count)
    zs = z[order]
    d = zs[ii] - zs[jj]
    dist = np.abs(d)
    keep = np.flatnonzero(dist < influence_m)
    if keep.size == 0:
        return None
    d = d[keep]
    w = band_weights(dist[keep], min_m, influence_m - min_m, S_MIN * (influence_m - min_m))
    f = gain * d * w  # on vehicle ii, and -f on jj
    idx = order[np.concatenate((ii[keep], jj[keep]))]
    f = np.concatenate((f, -f))
    return np.bincount(idx, f.real, n) + 1j * np.bincount(idx, f.imag, n)


def separation_force(pos_ne_m: np.ndarray, min_m: float, influence_m: float, gain: float) -> np.ndarray:
    """(n, 2) short-range vehicle-vehicle repulsion per unit mass (m/s^2), ``-grad separation_potential``.

    Zero beyond ``influence_m``, unbounded as a pair closes to ``min_m``. Only pairs inside the influence distance
    are evaluated, so the cost stays small for large swarms.
    """
    pos = np.ascontiguousarray(pos_ne_m, dtype=float)
    f = separation_force_c(as_complex(pos), pos, min_m, influence_m, gain)
    return np.zeros_like(pos) if f is None else as_ne(f)
