"""The control step: affine-formation consensus + APF + rotational force + separation (eqs. 4, 12-16).

All arrays are in the common horizontal frame (north, east), metres and seconds; ``n`` vehicles, ``m`` obstacles.

Decisions where the paper is inconsistent or silent:
- Followers use eq. (16) on slot errors ``x_hat = p - p*``, ``v_hat = v - v*``:
  ``-Omega [kp x_hat + kv v_hat]`` (rows of followers); for affine slots ``Omega p* = 0`` so this equals eq. (4).
  No goal attraction for followers (Section 3.1).
- The paper gives no leader law (it assumes ``p_l = p_l*``); leaders track their slots with a PD on the slot error
  plus velocity feed-forward: ``-leader_kp x_hat - leader_kv v_hat``.
- Every vehicle gets the repulsion, rotational force (see ``apf``) and the vehicle-vehicle separation safety net.
  The formation term is limited to ``a_max_mps2`` *before* they are added, so a far slot cannot out-pull an
  obstacle: once the repulsion exceeds the limit the vehicle brakes at full (the influence band must be longer than
  the braking distance ``v^2 / (2 a_max)``).
- Eq. (13) ``a = F_all / m``; the acceleration is limited to ``a_max_mps2`` (keeping its direction), then eqs. (14)
  (semi-implicit Euler) with the speed clamp: followers to [v_min, v_max] (the paper's Table 4), leaders to
  [0, leader_speed_mps]. A zero velocity stays zero (no direction to clamp along).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from groundstation.core.apf import ROTATION_RULES, Obstacles, repulsion_magnitudes, separation_force, _band, _rotation
from groundstation.core.formation import Formation
from groundstation.errors import FormationError


@dataclass(frozen=True)
class ControlParams:
    """Gains and limits of the control step. Defaults suit ~5-m quadcopter formations; ``paper()`` is Table 4."""

    kp: float = 0.5  # follower position gain on stress-weighted slot errors (1/s^2)
    kv: float = 2.0  # follower velocity gain on stress-weighted slot velocity errors (1/s)
    mass_kg: float = 1.0  # vehicle mass m_i of eq. (13): accel = F_all / mass_kg
    leader_kp: float = 1.0  # leader position gain toward its slot (1/s^2)
    leader_kv: float = 2.0  # leader velocity gain toward its slot velocity (1/s)
    v_min_mps: float = 0.0  # follower minimum speed (a moving follower is not slowed below it)
    v_max_mps: float = 3.0  # follower maximum speed
    leader_speed_mps: float = 3.0  # leader maximum speed
    a_max_mps2: float = 3.0  # acceleration limit (norm of the horizontal command)
    beta1: float = 30.0  # repulsion gain (m/s^2 per unit mass at mid-band / 1): |F| = beta1 (1/s - 1)^2
    zeta1: float = 0.5  # rotational force gain: |F_rot| = zeta1 |F_rep| (dimensionless); paper: 0.05 (see apf)
    eta1: float = 1.0  # rotational force active within eta1 * influence radius (dimensionless, > 0)
    rotation_rule: str = "clockwise"  # "clockwise", "counterclockwise" or "paper" (see apf)
    # Vehicle-vehicle repulsion safety net. Like the obstacle bands, it only holds when two vehicles closing at
    # full speed can brake within the band: (influence - min) * 0.75 > v_max^2 / (2 a_max).
    separation_enabled: bool = True
    separation_min_m: float = 1.5  # distance at which the separation force becomes unbounded
    separation_influence_m: float = 4.0  # separation force is zero beyond this distance
    separation_gain: float = 30.0  # separation gain, same shape as beta1 (m/s^2 per unit mass)

    def __post_init__(self) -> None:
        positive = ("kp", "kv", "mass_kg", "leader_kp", "leader_kv", "v_max_mps", "leader_speed_mps", "a_max_mps2",
                    "eta1", "separation_influence_m")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise FormationError(f"control parameter {name} must be a positive number, got {value}")
        for name in ("v_min_mps", "beta1", "zeta1", "separation_min_m", "separation_gain"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise FormationError(f"control parameter {name} must be a number >= 0, got {value}")
        if self.v_min_mps > self.v_max_mps:
            raise FormationError(f"v_min_mps ({self.v_min_mps}) must not exceed v_max_mps ({self.v_max_mps})")
        if self.separation_min_m >= self.separation_influence_m:
            raise FormationError(
                f"separation_min_m ({self.separation_min_m}) must be below separation_influence_m "
                f"({self.separation_influence_m})"
            )
        if self.rotation_rule not in ROTATION_RULES:
            raise FormationError(
                f"unknown rotation rule {self.rotation_rule!r} (expected one of {', '.join(ROTATION_RULES)})"
            )

    @classmethod
    def paper(cls, **overrides: float | str | bool) -> ControlParams:
        """The paper's Table 4 (kp, kv, speeds, beta1, zeta1 = 0.05) with 250-m-scale limits; ``overrides`` replace
        fields."""
        base = cls(zeta1=0.05, v_min_mps=8.0, v_max_mps=62.0, leader_speed_mps=45.0, a_max_mps2=30.0,
                   separation_min_m=50.0, separation_influence_m=150.0)
        return dataclasses.replace(base, **overrides) if overrides else base


@lru_cache(maxsize=64)
def _gains(formation: Formation, params: ControlParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Gp (n, n), Gv (n, n), v_min (n,), v_max (n,)): accel = -(Gp x_hat + Gv v_hat) / mass, speed limits."""
    lead = formation.leader_mask
    eye = np.eye(formation.n)
    g_p = np.where(lead[:, None], params.leader_kp * eye, params.kp * formation.stress) / params.mass_kg
    g_v = np.where(lead[:, None], params.leader_kv * eye, params.kv * formation.stress) / params.mass_kg
    return g_p, g_v, *_speed_limits(lead, params)


def _speed_limits(leader_mask: np.ndarray | None, params: ControlParams) -> tuple[np.ndarray, np.ndarray]:
    if leader_mask is None:
        return np.float64(params.v_min_mps), np.float64(params.v_max_mps)
    lead = np.asarray(leader_mask, dtype=bool)
    return (np.where(lead, 0.0, params.v_min_mps), np.where(lead, params.leader_speed_mps, params.v_max_mps))


def control_accel(
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    slot_pos_ne_m: np.ndarray,
    slot_vel_ne_mps: np.ndarray,
    formation: Formation,
    obstacles: Obstacles,
    params: ControlParams,
) -> np.ndarray:
    """(n, 2) acceleration command (m/s^2): formation law + APF + rotational force + separation, limited.

    ``pos_ne_m``, ``vel_ne_mps``: vehicle states (n, 2); ``slot_pos_ne_m``, ``slot_vel_ne_mps``: slot targets (n, 2)
    (``slot_positions_ne`` / ``slot_velocities_ne``).
    """
    if pos_ne_m.shape[0] != formation.n:
        raise FormationError(f"formation has {formation.n} slots but {pos_ne_m.shape[0]} vehicles were given")
    g_p, g_v, _, _ = _gains(formation, params)
    force = clamp_norm(-(g_p @ (pos_ne_m - slot_pos_ne_m)) - g_v @ (vel_ne_mps - slot_vel_ne_mps), params.a_max_mps2)
    if len(obstacles):
        unit, s, dist = _band(pos_ne_m, obstacles)
        mag = repulsion_magnitudes(s, params.beta1)
        force += np.einsum("nm,nmk->nk", mag, unit) / params.mass_kg
        if params.zeta1 > 0:
            active = mag * (dist <= params.eta1 * obstacles.influence_radius_m)
            force += _rotation(unit, active, slot_pos_ne_m - pos_ne_m, params.zeta1, params.rotation_rule) / params.mass_kg
    if params.separation_enabled:
        force += separation_force(pos_ne_m, params.separation_min_m, params.separation_influence_m,
                                  params.separation_gain) / params.mass_kg
    return clamp_norm(force, params.a_max_mps2)


def clamp_norm(vectors: np.ndarray, max_norm: float | np.ndarray) -> np.ndarray:
    """(n, k) vectors scaled down (direction kept) so that no row is longer than ``max_norm``."""
    norm = np.sqrt(np.einsum("nk,nk->n", vectors, vectors))
    return vectors * (max_norm / np.maximum(norm, max_norm))[:, None]


def clamp_speed(vel_ne_mps: np.ndarray, v_min_mps: float | np.ndarray, v_max_mps: float | np.ndarray) -> np.ndarray:
    """(n, 2) velocities with speeds clamped to [v_min, v_max] (scalars or (n,)); a zero velocity stays zero."""
    speed = np.sqrt(np.einsum("nk,nk->n", vel_ne_mps, vel_ne_mps))
    safe = np.where(speed > 0, speed, 1.0)
    return vel_ne_mps * (np.clip(speed, v_min_mps, v_max_mps) / safe)[:, None]


def velocity_command(
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | None = None,
) -> np.ndarray:
    """(n, 2) velocity setpoint ``clamp(v + a dt)`` (eq. 14); ``leader_mask`` (n,) bool selects the leader limits."""
    v_min, v_max = _speed_limits(leader_mask, params)
    return clamp_speed(vel_ne_mps + accel_ne_mps2 * dt_s, v_min, v_max)


def integrate(
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(pos (n, 2), vel (n, 2)) after one step of eqs. (14)-(15): ``v' = clamp(v + a dt)``, ``p' = p + v' dt``."""
    vel = velocity_command(vel_ne_mps, accel_ne_mps2, dt_s, params, leader_mask)
    return pos_ne_m + vel * dt_s, vel
