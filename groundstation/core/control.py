"""The paper's control law: affine-formation consensus + APF + rotational force + separation (eqs. 4, 12-16).

All arrays are in the common horizontal frame (north, east), metres and seconds; ``n`` vehicles, ``m`` obstacles.
``control_accel`` is the law written plainly (dense over all vehicle pairs and vehicle-obstacle pairs): the source
of truth. ``control_step.ControlStep`` computes the same numbers faster for a caller that steps one (formation,
obstacles, params) triple many times (the offline simulator), and is tested against it.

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

``ControlParams`` holds the one set of defaults; the mission schema takes its defaults from it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from groundstation.core.apf import ROTATION_RULES, S_MIN, Obstacles, band_weights
from groundstation.core.formation import Formation
from groundstation.errors import FormationError

#: default vehicle-vehicle influence distance, as a multiple of the separation minimum
SEPARATION_INFLUENCE_PER_MIN = 3.0


@dataclass(frozen=True)
class ControlParams:
    """Gains and limits of the control law. The defaults are the mission file's (``mission.schema`` reads them from
    here): ~5-m quadcopter formations; ``paper()`` is Table 4."""

    kp: float = 0.5  # follower position gain on stress-weighted slot errors (1/s^2)
    kv: float = 2.0  # follower velocity gain on stress-weighted slot velocity errors (1/s)
    mass_kg: float = 1.0  # vehicle mass m_i of eq. (13): accel = F_all / mass_kg
    leader_kp: float = 1.0  # leader position gain toward its slot (1/s^2)
    leader_kv: float = 2.0  # leader velocity gain toward its slot velocity (1/s)
    v_min_mps: float = 0.0  # follower minimum speed (a moving follower is not slowed below it)
    v_max_mps: float = 5.0  # follower maximum speed
    leader_speed_mps: float = 5.0  # leader maximum speed
    a_max_mps2: float = 3.0  # acceleration limit (norm of the horizontal command)
    beta1: float = 30.0  # repulsion gain (m/s^2 per unit mass at mid-band / 1): |F| = beta1 (1/s - 1)^2
    zeta1: float = 0.05  # rotational force gain: |F_rot| = zeta1 |F_rep| (dimensionless; see apf)
    eta1: float = 1.0  # rotational force active within eta1 * influence radius (dimensionless, > 0)
    rotation_rule: str = "clockwise"  # "clockwise", "counterclockwise" or "paper" (see apf)
    # Vehicle-vehicle repulsion safety net. Like the obstacle bands, it only holds when two vehicles closing at
    # full speed can brake within the band: (influence - min) * 0.75 > v_max^2 / (2 a_max).
    separation_enabled: bool = True
    separation_min_m: float = 2.0  # distance at which the separation force becomes unbounded
    # separation force is zero beyond this distance; None: SEPARATION_INFLUENCE_PER_MIN x separation_min_m (set on
    # construction, so the field is always a number afterwards)
    separation_influence_m: float | None = None
    separation_gain: float = 30.0  # separation gain, same shape as beta1 (m/s^2 per unit mass)

    def __post_init__(self) -> None:
        if self.separation_influence_m is None:
            influence = SEPARATION_INFLUENCE_PER_MIN * self.separation_min_m
            object.__setattr__(self, "separation_influence_m", influence)
        positive = (
            "kp",
            "kv",
            "mass_kg",
            "leader_kp",
            "leader_kv",
            "v_max_mps",
            "leader_speed_mps",
            "a_max_mps2",
            "eta1",
            "separation_influence_m",
        )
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
        """The paper's Table 4 (kp, kv, speeds, beta1, zeta1 = 0.05: the defaults' gains) with 250-m-scale limits;
        ``overrides`` replace fields."""
        base = cls(
            v_min_mps=8.0,
            v_max_mps=62.0,
            leader_speed_mps=45.0,
            a_max_mps2=30.0,
            separation_min_m=50.0,
            separation_influence_m=150.0,
        )
        return dataclasses.replace(base, **overrides) if overrides else base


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
    (``slot_positions_ne`` / ``slot_velocities_ne``). Decisions in the module docstring.
    """
    if pos_ne_m.shape[0] != formation.n:
        raise FormationError(f"formation has {formation.n} slots but {pos_ne_m.shape[0]} vehicles were given")
    p = params
    x_hat, v_hat = pos_ne_m - slot_pos_ne_m, vel_ne_mps - slot_vel_ne_mps
    follower = -formation.stress @ (p.kp * x_hat + p.kv * v_hat)  # eq. (16)
    leader = -(p.leader_kp * x_hat + p.leader_kv * v_hat)
    tracking = np.where(formation.leader_mask[:, None], leader, follower) / p.mass_kg
    forces = _obstacle_forces(pos_ne_m, slot_pos_ne_m, obstacles, p) + _separation_forces(pos_ne_m, p)
    # eq. (13), the formation term limited first
    return clamp_norm(clamp_norm(tracking, p.a_max_mps2) + forces / p.mass_kg, p.a_max_mps2)


def _obstacle_forces(
    pos_ne_m: np.ndarray, slot_pos_ne_m: np.ndarray, obstacles: Obstacles, p: ControlParams
) -> np.ndarray:
    """(n, 2) repulsion (eq. 8 in ``apf``'s band form) + rotational force (eq. 10) of all obstacles, N per kg."""
    if not len(obstacles):
        return np.zeros_like(pos_ne_m)
    offset = pos_ne_m[:, None, :] - obstacles.centers_ne_m[None]  # (n, m, 2) away from each axis
    dist = np.linalg.norm(offset, axis=2)
    weight = band_weights(dist, obstacles.collision_radius_m, obstacles.band_m, obstacles.min_gap_m)
    repulsion = p.beta1 * offset * weight[..., None]
    # each repulsion turned 90 degrees clockwise, seen from above
    clockwise = np.stack([-repulsion[..., 1], repulsion[..., 0]], axis=2)
    if p.rotation_rule == "clockwise":
        side = np.ones(dist.shape)
    elif p.rotation_rule == "counterclockwise":
        side = -np.ones(dist.shape)
    else:  # "paper": toward the side of each obstacle the slot is on
        to_slot = slot_pos_ne_m - pos_ne_m
        side = np.where(np.einsum("nmk,nk->nm", clockwise, to_slot) >= 0, 1.0, -1.0)
    active = dist <= p.eta1 * obstacles.influence_radius_m
    rotation = (p.zeta1 * side * active)[..., None] * clockwise
    return (repulsion + rotation).sum(axis=1)


def _separation_forces(pos_ne_m: np.ndarray, p: ControlParams) -> np.ndarray:
    """(n, 2) vehicle-vehicle repulsion (the obstacles' band shape from ``separation_min_m`` to
    ``separation_influence_m``), N per kg; a pair on top of each other has no direction and gives none."""
    if not p.separation_enabled:
        return np.zeros_like(pos_ne_m)
    offset = pos_ne_m[:, None, :] - pos_ne_m[None]  # (n, n, 2), zero on the diagonal
    band = p.separation_influence_m - p.separation_min_m
    weight = band_weights(np.linalg.norm(offset, axis=2), p.separation_min_m, band, S_MIN * band)
    return p.separation_gain * (offset * weight[..., None]).sum(axis=1)


def speed_limits(
    leader_mask: np.ndarray | Formation | None, params: ControlParams
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(v_min, v_max) speed limits, (n,) for a leader mask (n,) bool or a Formation (leaders: 0 ..
    leader_speed_mps), the follower limits (scalars) for None."""
    if leader_mask is None:
        return params.v_min_mps, params.v_max_mps
    lead = leader_mask.leader_mask if isinstance(leader_mask, Formation) else np.asarray(leader_mask, bool)
    return np.where(lead, 0.0, params.v_min_mps), np.where(lead, params.leader_speed_mps, params.v_max_mps)


def velocity_command(
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | Formation | None = None,
) -> np.ndarray:
    """(n, 2) velocity setpoint ``clamp(v + a dt)`` (eq. 14). ``leader_mask`` (n,) bool or the Formation selects
    the leader limits; None applies the follower limits to all."""
    return clamp_speed(vel_ne_mps + accel_ne_mps2 * dt_s, *speed_limits(leader_mask, params))


def integrate(
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | Formation | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(pos (n, 2), vel (n, 2)) after one step of eqs. (14)-(15): ``v' = clamp(v + a dt)``, ``p' = p + v' dt``.

    ``leader_mask`` as in ``velocity_command``."""
    vel = velocity_command(vel_ne_mps, accel_ne_mps2, dt_s, params, leader_mask)
    return pos_ne_m + vel * dt_s, vel


def clamp_norm(vectors: np.ndarray, max_norm: float | np.ndarray) -> np.ndarray:
    """(n, k) vectors scaled down (direction kept) so that no row is longer than ``max_norm``."""
    norm = np.sqrt(np.einsum("nk,nk->n", vectors, vectors))
    return vectors * (max_norm / np.maximum(norm, max_norm))[:, None]


def clamp_speed(
    vel_ne_mps: np.ndarray, v_min_mps: float | np.ndarray, v_max_mps: float | np.ndarray
) -> np.ndarray:
    """(n, 2) velocities with speeds clamped to [v_min, v_max] (scalars or (n,)); a zero velocity stays zero."""
    speed = np.linalg.norm(vel_ne_mps, axis=1)
    return vel_ne_mps * (np.clip(speed, v_min_mps, v_max_mps) / np.maximum(speed, 1e-300))[:, None]
