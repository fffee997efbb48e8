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

import numpy as np

from groundstation.errors import FormationError

ROTATION_RULES = ("clockwise", "counterclockwise", "paper")
S_MIN = 1e-3  # smallest normalised band distance used (inside the collision radius)


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Vertical cylinders in the common frame: ``centers_ne_m`` (m, 2), radii (m,) in metres."""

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
            raise FormationError("every obstacle needs finite centre, collision radius >= 0 and influence > collision")
        object.__setattr__(self, "centers_ne_m", c)
        object.__setattr__(self, "collision_radius_m", rc)
        object.__setattr__(self, "influence_radius_m", ri)
        object.__setattr__(self, "band_m", ri - rc)  # (m,) influence - collision radius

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


def _band(pos_ne_m: np.ndarray, obstacles: Obstacles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit vectors away from the axes (n, m, 2), normalised band distance s (n, m), distance d (n, m))."""
    diff = pos_ne_m[:, None, :] - obstacles.centers_ne_m[None, :, :]
    dist = np.sqrt(np.einsum("nmk,nmk->nm", diff, diff))
    unit = diff / np.maximum(dist, 1e-12)[..., None]
    s = np.clip((dist - obstacles.collision_radius_m) / obstacles.band_m, S_MIN, None)
    return unit, s, dist


def repulsion_potential(pos_ne_m: np.ndarray, obstacles: Obstacles, beta1: float) -> np.ndarray:
    """(n,) total repulsive potential ``sum_m U_m`` (m^2/s^2 per unit mass) at ``pos_ne_m`` (n, 2)."""
    _, s, _ = _band(np.asarray(pos_ne_m, dtype=float), obstacles)
    u = beta1 * obstacles.band_m * (1.0 / s + 2.0 * np.log(s) - s)
    return np.where(s < 1.0, u, 0.0).sum(axis=1)


def repulsion_magnitudes(s: np.ndarray, beta1: float) -> np.ndarray:
    """|F| = beta1 (1/s - 1)^2 for s < 1, else 0; same shape as ``s``."""
    return beta1 * np.square(np.maximum(1.0 / s - 1.0, 0.0))


def repulsion(pos_ne_m: np.ndarray, obstacles: Obstacles, beta1: float) -> np.ndarray:
    """(n, 2) total repulsive force per unit mass (m/s^2), the negative gradient of ``repulsion_potential``."""
    unit, s, _ = _band(np.asarray(pos_ne_m, dtype=float), obstacles)
    return np.einsum("nm,nmk->nk", repulsion_magnitudes(s, beta1), unit)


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
    pos = np.asarray(pos_ne_m, dtype=float)
    unit, s, dist = _band(pos, obstacles)
    mag = repulsion_magnitudes(s, beta1) * (dist <= eta1 * obstacles.influence_radius_m)
    return _rotation(unit, mag, np.asarray(target_ne_m, dtype=float) - pos, zeta1, rule)


def _perp_cw(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 2) (north, east) turned 90 degrees clockwise seen from above: (n, e) -> (-e, n)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def _rotation(unit: np.ndarray, mag: np.ndarray, to_target: np.ndarray, zeta1: float, rule: str) -> np.ndarray:
    """Rotational force from radial units (n, m, 2), active magnitudes (n, m), target directions (n, 2)."""
    tangent = _perp_cw(unit)  # (n, m, 2)
    if rule == "paper":
        side = np.sign(np.einsum("nmk,nk->nm", tangent, to_target))
        side[side == 0] = 1.0
    elif rule == "clockwise":
        side = np.ones_like(mag)
    elif rule == "counterclockwise":
        side = -np.ones_like(mag)
    else:
        raise FormationError(f"unknown rotation rule {rule!r} (expected one of {', '.join(ROTATION_RULES)})")
    return zeta1 * np.einsum("nm,nmk->nk", mag * side, tangent)


def separation_potential(pos_ne_m: np.ndarray, min_m: float, influence_m: float, gain: float) -> float:
    """Total vehicle-vehicle potential (same band shape as the obstacles, each pair counted once)."""
    pos = np.asarray(pos_ne_m, dtype=float)
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    iu = np.triu_indices(pos.shape[0], 1)
    s = np.clip((dist[iu] - min_m) / (influence_m - min_m), S_MIN, None)
    u = gain * (influence_m - min_m) * (1.0 / s + 2.0 * np.log(s) - s)
    return float(np.where(s < 1.0, u, 0.0).sum())


def separation_force(pos_ne_m: np.ndarray, min_m: float, influence_m: float, gain: float) -> np.ndarray:
    """(n, 2) short-range vehicle-vehicle repulsion per unit mass (m/s^2), ``-grad separation_potential``.

    Zero beyond ``influence_m``, unbounded as a pair closes to ``min_m``. Only pairs inside the influence distance
    are evaluated (squared distances by one matrix product), so the cost stays small for large swarms.
    """
    pos = np.asarray(pos_ne_m, dtype=float)
    sq = np.einsum("ik,ik->i", pos, pos)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (pos @ pos.T)
    np.fill_diagonal(d2, np.inf)
    ii, jj = np.nonzero(d2 < influence_m * influence_m)
    out = np.zeros_like(pos)
    if ii.size == 0:
        return out
    diff = pos[ii] - pos[jj]
    dist = np.sqrt(np.einsum("pk,pk->p", diff, diff))
    s = np.clip((dist - min_m) / (influence_m - min_m), S_MIN, None)
    f = repulsion_magnitudes(s, gain) / np.maximum(dist, 1e-9)
    np.add.at(out, ii, diff * f[:, None])
    return out
