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

Speed: numpy's per-call overhead dominates for a few vehicles, so the step works on complex numbers
(north + 1j east: one call per norm, turn or difference), caches per (formation, params) the gain matrix, speed
limits and the obstacle gain ``beta1 (1 + 1j zeta1)`` (repulsion and fixed-sense rotation in one multiply), uses
``Omega = c (I - W W^T)`` for large complete graphs (O(n) instead of O(n^2)) and evaluates only the vehicle-obstacle
and vehicle-vehicle pairs inside their influence distance when there are many.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from groundstation.core.apf import (
    ROTATION_RULES,
    Obstacles,
    as_complex,
    as_ne,
    obstacle_sum_c,
    obstacle_weights_c,
    rotation_c,
    separation_force_c,
)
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
    zeta1: float = (
        0.5  # rotational force gain: |F_rot| = zeta1 |F_rep| (dimensionless); paper: 0.05 (see apf)
    )
    eta1: float = 1.0  # rotational force active within eta1 * influence radius (dimensionless, > 0)
    rotation_rule: str = "clockwise"  # "clockwise", "counterclockwise" or "paper" (see apf)
    # Vehicle-vehicle repulsion safety net. Like the obstacle bands, it only holds when two vehicles closing at
    # full speed can brake within the band: (influence - min) * 0.75 > v_max^2 / (2 a_max).
    separation_enabled: bool = True
    separation_min_m: float = 1.5  # distance at which the separation force becomes unbounded
    separation_influence_m: float = 4.0  # separation force is zero beyond this distance
    separation_gain: float = 30.0  # separation gain, same shape as beta1 (m/s^2 per unit mass)

    def __post_init__(self) -> None:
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
        """The paper's Table 4 (kp, kv, speeds, beta1, zeta1 = 0.05) with 250-m-scale limits; ``overrides`` replace
        fields."""
        base = cls(
            zeta1=0.05,
            v_min_mps=8.0,
            v_max_mps=62.0,
            leader_speed_mps=45.0,
            a_max_mps2=30.0,
            separation_min_m=50.0,
            separation_influence_m=150.0,
        )
        return dataclasses.replace(base, **overrides) if overrides else base


@dataclass(frozen=True, eq=False)
class _Plan:
    """What one (formation, params) pair needs per step, computed once."""

    gains: (
        np.ndarray | None
    )  # (n, 2n) -[Gp Gv] / mass: tracking accel = gains @ [x_hat; v_hat] (None: low_rank)
    v_min_mps: np.ndarray | None  # (n,) speed limits (leaders: 0 .. leader_speed_mps); None: no lower limit
    v_max_mps: np.ndarray  # (n,)
    inv_mass: float
    # beta1 (1 + 1j zeta1) / mass for clockwise (-1j for counterclockwise) when the rotation is active wherever the
    # repulsion is (eta1 >= 1): turns the summed offsets * weights into repulsion + rotation; None otherwise
    obstacle_gain: complex | None
    # Large complete graphs: Omega = c (I - W W^T) with W (n, 3) an orthonormal basis of [r 1], so the formation
    # term costs O(n) instead of a dense (n, 2n) product: (W, row gains on x_hat, on v_hat, follower c / mass).
    low_rank: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None


def _low_rank(formation: Formation, params: ControlParams) -> tuple | None:
    """The low-rank factors of ``_Plan.low_rank``, or None when the stress is not c (I - W W^T) (or n is small)."""
    n = formation.n
    if n <= 32 or len(formation.edges) != n * (n - 1) // 2:
        return None
    w = np.linalg.qr(np.hstack([formation.nominal, np.ones((n, 1))]))[0]
    c = np.trace(formation.stress) / (n - 3)
    if not np.allclose(formation.stress, c * (np.eye(n) - w @ w.T), atol=1e-12):
        return None
    lead = formation.leader_mask
    g_p = np.where(lead, params.leader_kp, params.kp * c) / params.mass_kg
    g_v = np.where(lead, params.leader_kv, params.kv * c) / params.mass_kg
    return w, g_p, g_v, np.where(lead, 0.0, c / params.mass_kg)


_last_plan: tuple = (
    None,
    None,
    None,
)  # (formation, params, plan) of the latest call: identity check, no hashing


def _plan(formation: Formation, params: ControlParams) -> _Plan:
    """The cached ``_Plan`` of a (formation, params) pair (the last one is found without hashing)."""
    global _last_plan
    last = _last_plan  # one read: safe if several threads step different formations
    if last[0] is formation and last[1] is params:
        return last[2]
    plan = _build_plan(formation, params)
    _last_plan = (formation, params, plan)
    return plan


@lru_cache(maxsize=64)
def _build_plan(formation: Formation, params: ControlParams) -> _Plan:
    lead = formation.leader_mask[:, None]
    eye = np.eye(formation.n)
    g_p = np.where(
        lead, params.leader_kp * eye, params.kp * formation.stress
    )  # (n, n) rows: leader PD or stress
    g_v = np.where(lead, params.leader_kv * eye, params.kv * formation.stress)
    v_min, v_max = _speed_limits(formation.leader_mask, params)
    sense = {"clockwise": 1j, "counterclockwise": -1j}.get(params.rotation_rule)
    fixed = sense is not None and params.eta1 >= 1.0
    gain = params.beta1 * (1.0 + sense * params.zeta1) / params.mass_kg if fixed else None
    low_rank = _low_rank(formation, params)
    gains = None if low_rank is not None else np.hstack([g_p, g_v]) / -params.mass_kg
    return _Plan(gains, v_min, v_max, 1.0 / params.mass_kg, gain, low_rank)


def _speed_limits(
    leader_mask: np.ndarray | None, params: ControlParams
) -> tuple[np.ndarray | None, np.ndarray]:
    """(v_min (n,) or None when there is no lower limit, v_max (n,)) for the leaders in ``leader_mask``."""
    if leader_mask is None:
        return (params.v_min_mps or None), np.float64(params.v_max_mps)
    lead = np.asarray(leader_mask, dtype=bool)
    v_max = np.where(lead, params.leader_speed_mps, params.v_max_mps)
    if params.v_min_mps == 0 or lead.all():
        return None, v_max
    return np.where(lead, 0.0, params.v_min_mps), v_max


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
    plan = _plan(formation, params)
    a_max = params.a_max_mps2
    if plan.low_rank is None:
        n2 = 2 * formation.n
        states = np.concatenate((pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps))
        accel = as_complex(plan.gains @ (states[:n2] - states[n2:]))  # (n,) complex formation term
    else:
        w, g_p, g_v, follower_c = plan.low_rank
        e_p = as_complex(pos_ne_m) - as_complex(slot_pos_ne_m)
        e_v = as_complex(vel_ne_mps) - as_complex(slot_vel_ne_mps)
        accel = follower_c * (w @ (w.T @ (params.kp * e_p + params.kv * e_v))) - (g_p * e_p + g_v * e_v)
    accel = accel * (a_max / np.maximum(np.abs(accel), a_max))  # limited before the safety terms are added
    z = as_complex(pos_ne_m)
    extra = None
    if len(obstacles):
        if plan.obstacle_gain is not None:  # fixed-sense rotation, active wherever the repulsion is
            extra = obstacle_sum_c(z, obstacles)
            if extra is not None:
                extra = extra * plan.obstacle_gain  # repulsion and rotation in one multiply
        else:
            d, dist, w = obstacle_weights_c(z, obstacles)
            forces = params.beta1 * d * w
            rot_forces = forces * (dist <= params.eta1 * obstacles.influence_radius_m)
            rotation = rotation_c(
                rot_forces, as_complex(slot_pos_ne_m) - z, params.zeta1, params.rotation_rule
            )
            extra = (np.add.reduce(forces, axis=1) + rotation) * plan.inv_mass
    if params.separation_enabled:
        sep = separation_force_c(
            z, pos_ne_m, params.separation_min_m, params.separation_influence_m, params.separation_gain
        )
        if sep is not None:
            extra = sep * plan.inv_mass if extra is None else extra + sep * plan.inv_mass
    if extra is not None:
        accel = accel + extra
        accel = accel * (a_max / np.maximum(np.abs(accel), a_max))
    return as_ne(accel)


def clamp_norm(vectors: np.ndarray, max_norm: float | np.ndarray) -> np.ndarray:
    """(n, k) vectors scaled down (direction kept) so that no row is longer than ``max_norm``."""
    norm = np.sqrt(np.einsum("nk,nk->n", vectors, vectors))
    return vectors * (max_norm / np.maximum(norm, max_norm))[:, None]


def clamp_speed(
    vel_ne_mps: np.ndarray, v_min_mps: float | np.ndarray, v_max_mps: float | np.ndarray
) -> np.ndarray:
    """(n, 2) velocities with speeds clamped to [v_min, v_max] (scalars or (n,)); a zero velocity stays zero."""
    return as_ne(_clamp_speed_c(as_complex(vel_ne_mps), v_min_mps, v_max_mps))


def _clamp_speed_c(v: np.ndarray, v_min: float | np.ndarray | None, v_max: float | np.ndarray) -> np.ndarray:
    """Complex velocities (n,) with speeds clamped to [v_min, v_max]; ``v_min`` None means no lower limit."""
    speed = np.abs(v)
    if v_min is None:
        return v * (v_max / np.maximum(speed, v_max))
    return v * (np.minimum(np.maximum(speed, v_min), v_max) / np.maximum(speed, 1e-300))


def _limits_for(
    leader_mask: np.ndarray | Formation | None, params: ControlParams
) -> tuple[np.ndarray | None, np.ndarray]:
    """Speed limits for a leader mask, a Formation (cached) or None (follower limits for all)."""
    if isinstance(leader_mask, Formation):
        plan = _plan(leader_mask, params)
        return plan.v_min_mps, plan.v_max_mps
    return _speed_limits(leader_mask, params)


def velocity_command(
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | Formation | None = None,
) -> np.ndarray:
    """(n, 2) velocity setpoint ``clamp(v + a dt)`` (eq. 14). ``leader_mask`` (n,) bool, or the Formation (faster:
    its limits are cached), selects the leader limits; None applies the follower limits to all."""
    v_min, v_max = _limits_for(leader_mask, params)
    return as_ne(_clamp_speed_c(as_complex(vel_ne_mps + accel_ne_mps2 * dt_s), v_min, v_max))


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
    v_min, v_max = _limits_for(leader_mask, params)
    vel = as_ne(_clamp_speed_c(as_complex(vel_ne_mps + accel_ne_mps2 * dt_s), v_min, v_max))
    return pos_ne_m + vel * dt_s, vel
