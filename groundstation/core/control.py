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
limits and the obstacle gain ``beta1 (1 + 1j zeta1)`` (repulsion and fixed-sense rotation in one multiply), and per
(formation, obstacles, params) a ``ControlStep`` with preallocated work arrays (small problems: all pairs and the
formation term in one array, ~25 numpy calls per step including the integration). It uses
``Omega = c (I - W W^T)`` for large complete graphs (O(n) instead of O(n^2)) and evaluates only the vehicle-obstacle
and vehicle-vehicle pairs inside their influence distance when there are many.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from groundstation.core.apf import (
    ROTATION_RULES,
    S_MIN,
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
    # term costs O(n) instead of a dense (n, 2n) product: (W, states to kp x_hat + kv v_hat, row gains, pair sums,
    # follower c / mass (n, 2)); see ``_low_rank``.
    low_rank: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None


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
    # on the (n, 8) states [pos, vel, slot_pos, slot_vel]: (8, 2) to kp x_hat + kv v_hat; (n, 8) row gains and
    # (8, 2) pair sums to g_p x_hat + g_v v_hat
    eye = np.eye(2)
    to_u = np.vstack([params.kp * eye, params.kv * eye, -params.kp * eye, -params.kv * eye])
    row_gains = np.column_stack([g_p, g_p, g_v, g_v, -g_p, -g_p, -g_v, -g_v])
    follower_c = np.repeat(np.where(lead, 0.0, c / params.mass_kg)[:, None], 2, axis=1)  # (n, 2)
    return w, to_u, row_gains, np.vstack([eye] * 4), follower_c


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


def _dense_gains(formation: Formation, params: ControlParams) -> np.ndarray:
    """(n, 2n) -[Gp Gv] / mass: tracking accel = gains @ [x_hat; v_hat] (rows: leader PD or stress)."""
    lead = formation.leader_mask[:, None]
    eye = np.eye(formation.n)
    g_p = np.where(lead, params.leader_kp * eye, params.kp * formation.stress)
    g_v = np.where(lead, params.leader_kv * eye, params.kv * formation.stress)
    return np.hstack([g_p, g_v]) / -params.mass_kg


@lru_cache(maxsize=64)
def _build_plan(formation: Formation, params: ControlParams) -> _Plan:
    v_min, v_max = _speed_limits(formation.leader_mask, params)
    sense = {"clockwise": 1j, "counterclockwise": -1j}.get(params.rotation_rule)
    fixed = sense is not None and params.eta1 >= 1.0
    gain = params.beta1 * (1.0 + sense * params.zeta1) / params.mass_kg if fixed else None
    low_rank = _low_rank(formation, params)
    gains = None if low_rank is not None else _dense_gains(formation, params)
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


# numpy >= 2: sign(z) = z / |z| for complex z, sign(0) = 0 (numpy 1 took the sign of the real part)
_SIGN_IS_UNIT = bool(np.sign(np.complex128(3.0 + 4.0j)) == 0.6 + 0.8j)
# the fused step evaluates all n (n + m + 1) pairs: only for small problems
_FUSED_MAX_CELLS = 2048
# below this many (rows x columns), one matmul gives all offsets and the formation term
_ONE_MATMUL_MAX = 4096


_abs, _add, _concatenate, _divide, _matmul = np.abs, np.add, np.concatenate, np.divide, np.matmul
_maximum, _minimum, _multiply, _sign, _subtract = np.maximum, np.minimum, np.multiply, np.sign, np.subtract


class ControlStep:
    """The control step of one (formation, obstacles, params) triple, prepared once and called per time step.

    Calling it (or ``step``) with (pos, vel, slots, slot_vel) is ``control_accel`` (same arrays, units, result);
    ``integrate(pos, vel, accel, dt_s)`` is ``integrate`` with the formation's limits; ``advance(pos, vel, slots,
    slot_vel, dt_s)`` is both in one call, returning (pos (n, 2), vel (n, 2)); ``run`` fills whole (T, n, 2)
    trajectories. Returned arrays are new (never views of the work buffers).

    Small problems (fixed-sense rotation, n (n + m + 1) <= 2048, e.g. 16 vehicles among 30 obstacles) take a
    fused path: the offsets of every vehicle from every point (points = the vehicles, for separation, then the obstacle centres) and the
    formation term share one (n + m + 1, n) complex work array (north + 1j east), so the band arithmetic, the first
    acceleration limit and the sum of all forces are a dozen numpy calls whatever n and m are (numpy's per-call
    overhead dominates at small n). Larger problems, the ``paper`` rotation rule and ``eta1 < 1`` use the
    pair-sparse path (``_accel_sparse``).

    The work buffers are reused between calls: one instance must not be called from several threads at once
    (``control_accel`` keeps one instance per thread).
    """

    def __init__(self, formation: Formation, obstacles: Obstacles, params: ControlParams) -> None:
        self.formation, self.obstacles, self.params = formation, obstacles, params
        self.n = formation.n
        self._plan = plan = _plan(formation, params)
        self._dt = None
        m = len(obstacles)
        separation = params.separation_enabled and self.n >= 2
        k = (self.n if separation else 0) + m
        self._fused = (
            _SIGN_IS_UNIT
            and (m == 0 or plan.obstacle_gain is not None)
            and self.n * (k + 1) <= _FUSED_MAX_CELLS
        )
        if self._fused:
            self._build_fused(separation, k)

    def _build_fused(self, separation: bool, k: int) -> None:
        n, params, plan, obs = self.n, self.params, self._plan, self.obstacles
        m = len(obs)
        # states (4n + m, 2) rows: slots, slot velocities, velocities, positions, obstacle centres (constant), so
        # that the positions followed by the centres are the k points every vehicle is compared with
        x = np.empty((4 * n + m, 2))
        x[4 * n :] = obs.centers_ne_m
        xc = x.view(np.complex128)[:, 0]
        g = (
            plan.gains if plan.gains is not None else _dense_gains(self.formation, params)
        )  # (n, 2n) on [x_hat; v_hat]
        self._gains = np.hstack([-g[:, :n], -g[:, n:], g[:, n:], g[:, :n]])  # on [slots; slot_vel; vel; pos]
        first = 3 * n if separation else 4 * n  # row of x of the first point
        # small problems: one (n (k + 1), 4n + m) matrix maps x to all offsets and the formation term at once
        self._one_matmul = n * (k + 1) * (4 * n + m) <= _ONE_MATMUL_MAX
        if self._one_matmul:
            h = np.zeros((k + 1, n, 4 * n + m))
            h[:k, np.arange(n), 3 * n + np.arange(n)] = 1.0  # + position of vehicle i
            h[np.arange(k), :, first + np.arange(k)] -= 1.0  # - point j
            h[k, :, : 4 * n] = self._gains
            self._h = h.reshape(n * (k + 1), 4 * n + m)
        # work (k + 1, n) complex: row j < k the offsets of the vehicles from point j, row k the formation term
        c = np.zeros((k + 1, n), dtype=np.complex128)
        sep_band = params.separation_influence_m - params.separation_min_m
        n_sep = n if separation else 0

        def per_point(sep_value: float, obstacle_values: np.ndarray, last: float) -> np.ndarray:
            column = np.concatenate([np.full(n_sep, sep_value), obstacle_values, [last]])
            return np.repeat(
                column[:, None], n, axis=1
            )  # (k + 1, n): the work's shape (broadcasting is slower)

        # per pair: q = max(band / max(d - rc, S_MIN band) - 1, 0) = max(1/s - 1, 0); the last row (formation
        # term, d = |a0|) gets rc = 0, floor = band = a_max and no "- 1": q = a_max / max(|a0|, a_max), its limit
        self._rc = per_point(params.separation_min_m, obs.collision_radius_m, 0.0)
        self._gap = per_point(S_MIN * sep_band, obs.min_gap_m, params.a_max_mps2)
        self._band = per_point(sep_band, obs.band_m, params.a_max_mps2)
        self._one = per_point(1.0, np.ones(m), 0.0)
        self._zero = np.zeros((k + 1, n))
        # force gain per point (per unit mass): separation, repulsion + fixed-sense rotation; 1 for the formation row
        obstacle_gain = plan.obstacle_gain if plan.obstacle_gain is not None else 0.0
        self._point_gain = np.concatenate(
            [np.full(n_sep, params.separation_gain * plan.inv_mass), np.full(m, obstacle_gain), [1.0]]
        ).astype(np.complex128)
        self._a_max = np.full(n, params.a_max_mps2)
        self._v_min = None if plan.v_min_mps is None else np.asarray(plan.v_min_mps, dtype=float) * np.ones(n)
        self._v_max = np.asarray(plan.v_max_mps, dtype=float) * np.ones(n)
        self._tiny = np.full(n, 1e-300)
        r = np.empty((k + 1, n))
        t = np.empty((k + 1, n))
        acc = np.empty(n, dtype=np.complex128)
        self._c, self._r, self._t, self._acc, self._s, self._q = c, r, t, acc, np.empty(n), np.empty(n)
        self._x = x
        self._c_rows = c.view(np.float64).reshape(n * (k + 1), 2)
        self._views = (
            x[: 4 * n],  # the four state blocks
            c[k].view(np.float64).reshape(n, 2),  # the formation term row as (n, 2)
            xc[None, 3 * n : 4 * n],  # (1, n) complex positions
            (xc[3 * n :] if separation else xc[4 * n :])[:, None],  # (k, 1) complex points
            c[:k],  # (k, n) offsets
            t[:k],  # (k, n) band factors
        )
        # (n, 2) velocities, overwritten by the new velocities in advance()
        self._vel_block = x[2 * n : 3 * n]
        self._vel_block_c = xc[2 * n : 3 * n]
        self._vel_pos = x[2 * n : 4 * n].reshape(2, 2 * n)  # [vel; pos] rows, for p' = p + v' dt
        self._v_raw = np.empty(n, dtype=np.complex128)
        self._acc_ne, self._s_col = acc.view(np.float64).reshape(n, 2), self._s[:, None]
        self._v_int = np.empty((n, 2))
        self._v_int_c = self._v_int.view(np.complex128)[:, 0]
        self._q_col = self._q[:, None]
        self._zero_ne = np.zeros((n, 2))
        self._fk = (
            *self._views,
            self._h if self._one_matmul else None,
            x,
            self._c_rows,
            c,
            r,
            t,
            self._rc,
            self._gap,
            self._band,
            self._one,
            self._zero,
            self._point_gain,
            acc,
        )

    def _fused_accel(self, pos, vel, slots, slot_vel) -> np.ndarray:
        """(n,) complex total acceleration before the final limit, in ``self._acc``."""
        x4, a0, zrow, pts, offsets, factors, h, x, c_rows, c, r, t, rc, gap, band, one, zero, gain, acc = (
            self._fk
        )
        _concatenate((slots, slot_vel, vel, pos), out=x4)
        if h is not None:
            _matmul(h, x, c_rows)  # offsets and formation term
        else:
            _matmul(self._gains, x4, a0)  # formation term (n, 2), before its limit
            _subtract(zrow, pts, offsets)
        _abs(c, r)
        _subtract(r, rc, t)
        _maximum(t, gap, out=t)
        _divide(band, t, t)
        _subtract(t, one, t)
        _maximum(t, zero, out=t)  # q of each pair (zero beyond the band); the formation term's limit factor
        _multiply(factors, factors, factors)  # q^2
        _sign(offsets, offsets)  # unit vectors away from each point; a self pair (offset 0) gives 0
        _multiply(c, t, c)  # [unit q^2 ; formation term limited]
        return _matmul(gain, c, acc)

    def __call__(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        slot_pos_ne_m: np.ndarray,
        slot_vel_ne_mps: np.ndarray,
    ) -> np.ndarray:
        """(n, 2) acceleration command (m/s^2), as ``control_accel``."""
        if pos_ne_m.shape[0] != self.n:
            raise FormationError(f"formation has {self.n} slots but {pos_ne_m.shape[0]} vehicles were given")
        if not self._fused:
            return _accel_sparse(
                pos_ne_m,
                vel_ne_mps,
                slot_pos_ne_m,
                slot_vel_ne_mps,
                self.formation,
                self.obstacles,
                self.params,
            )
        acc = self._fused_accel(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
        s, a_max = self._s, self._a_max
        _abs(acc, s)
        _maximum(s, a_max, out=s)
        _divide(a_max, s, s)
        return _multiply(self._acc_ne, self._s_col)

    step = __call__

    def advance(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        slot_pos_ne_m: np.ndarray,
        slot_vel_ne_mps: np.ndarray,
        dt_s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pos (n, 2), vel (n, 2)) one step later: ``integrate(pos, vel, step(...), dt_s, params, formation)``."""
        if not self._fused:
            accel = self(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
            return _integrate_plain(pos_ne_m, vel_ne_mps, accel, dt_s, self.params, self.formation)
        if pos_ne_m.shape[0] != self.n:
            raise FormationError(f"formation has {self.n} slots but {pos_ne_m.shape[0]} vehicles were given")
        if dt_s != self._dt:
            self._set_dt(dt_s)
        acc = self._fused_accel(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
        s, v_raw, v_new, a_max, a_max_dt, v_min, v_max = self._fa
        _abs(acc, s)
        _maximum(s, a_max, out=s)
        _divide(a_max_dt, s, s)  # dt * limit factor
        _multiply(acc, s, v_raw)
        _add(v_raw, v_new, v_raw)  # v + a dt (the velocity block still holds the current velocities)
        _abs(v_raw, s)  # speeds
        if v_min is not None:
            _maximum(s, v_min, out=s)
        _minimum(s, v_max, out=s)
        _sign(v_raw, v_raw)  # direction; a zero velocity stays zero
        _multiply(v_raw, s, v_new)
        return _matmul(self._dt_row, self._vel_pos).reshape(self.n, 2), self._vel_block.copy()

    def run(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        slot_pos_ne_m: np.ndarray,
        slot_vel_ne_mps: np.ndarray,
        dt_s: float,
    ) -> None:
        """Fill ``pos_ne_m``/``vel_ne_mps`` (T, n, 2) from their first rows by T - 1 ``advance`` steps along the
        slots (T - 1 or more, n, 2) (the offline simulator's loop, without per-step allocations)."""
        steps = pos_ne_m.shape[0] - 1
        if not (self._fused and self._one_matmul):
            for k in range(steps):
                pos_ne_m[k + 1], vel_ne_mps[k + 1] = self.advance(
                    pos_ne_m[k], vel_ne_mps[k], slot_pos_ne_m[k], slot_vel_ne_mps[k], dt_s
                )
            return
        if dt_s != self._dt:
            self._set_dt(dt_s)
        n, m = self.n, len(self.obstacles)
        rows = (
            2 * n + m
        )  # per time step: velocities, positions, obstacle centres (the states minus the reference)
        y = np.empty((steps + 1, rows, 2))
        y[:, 2 * n :] = self.obstacles.centers_ne_m
        y[0, :n], y[0, n : 2 * n] = vel_ne_mps[0], pos_ne_m[0]
        yc = y.view(np.complex128)[..., 0]  # (T, rows)
        # the formation term's reference part (slots and slot velocities) for every step at once
        ref = np.matmul(
            self._gains[:, : 2 * n],
            np.concatenate((slot_pos_ne_m[:steps], slot_vel_ne_mps[:steps]), axis=1),
        )  # (T - 1, n, 2)
        h = np.ascontiguousarray(self._h[:, 2 * n :])  # on [vel; pos; centres]
        # [p_k; v_{k+1}] (T - 1, 2, n) complex, for p_{k+1} = p_k + dt v_{k+1} as one product
        item = yc.itemsize
        pv = np.lib.stride_tricks.as_strided(
            yc.reshape(-1)[n:],
            shape=(steps, 2, n),
            strides=(rows * item, (rows - n) * item, item),
            writeable=False,
        )
        v_next, p_next, v_now = yc[1:, :n], yc[1:, n : 2 * n], yc[:-1, :n]
        one_dt = np.array([1.0, dt_s], dtype=np.complex128)
        a0, c_rows = self._views[1], self._c_rows
        s, v_raw, a_max, a_max_dt = self._s, self._v_raw, self._a_max, self._a_max_dt
        v_min, v_max = self._v_min, self._v_max
        c, r, t, acc, gain = self._c, self._r, self._t, self._acc, self._point_gain
        rc, gap, band, one, zero = self._rc, self._gap, self._band, self._one, self._zero
        offsets, factors = self._views[4], self._views[5]
        absolute, subtract, maximum, minimum, divide, multiply, add, sign, matmul = (
            np.abs,
            np.subtract,
            np.maximum,
            np.minimum,
            np.divide,
            np.multiply,
            np.add,
            np.sign,
            np.matmul,
        )
        for y_k, ref_k, v_k, v_k1, p_k1, pv_k in zip(y, ref, v_now, v_next, p_next, pv, strict=False):
            # as _fused_accel and advance, inlined (the offline simulator's hot loop)
            matmul(h, y_k, c_rows)  # offsets and the formation term's state part
            add(a0, ref_k, a0)
            absolute(c, r)
            subtract(r, rc, t)
            maximum(t, gap, out=t)
            divide(band, t, t)
            subtract(t, one, t)
            maximum(t, zero, out=t)
            multiply(factors, factors, factors)
            sign(offsets, offsets)
            multiply(c, t, c)
            matmul(gain, c, acc)
            absolute(acc, s)
            maximum(s, a_max, out=s)
            divide(a_max_dt, s, s)  # dt * limit factor
            multiply(acc, s, v_raw)
            add(v_raw, v_k, v_raw)  # v + a dt
            absolute(v_raw, s)
            if v_min is not None:
                maximum(s, v_min, out=s)
            minimum(s, v_max, out=s)
            sign(v_raw, v_raw)
            multiply(v_raw, s, v_k1)
            matmul(one_dt, pv_k, p_k1)
        vel_ne_mps[1:] = y[1:, :n]
        pos_ne_m[1:] = y[1:, n : 2 * n]

    def integrate(
        self, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray, accel_ne_mps2: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pos (n, 2), vel (n, 2)) as ``integrate(pos, vel, accel, dt_s, params, formation)``."""
        if not self._fused or accel_ne_mps2.shape != (self.n, 2):
            return _integrate_plain(pos_ne_m, vel_ne_mps, accel_ne_mps2, dt_s, self.params, self.formation)
        if dt_s != self._dt:
            self._set_dt(dt_s)
        v, s, q = self._v_int, self._s, self._q
        dt_ne, v_min, v_max = self._dt_ne, self._v_min, self._v_max
        _multiply(accel_ne_mps2, dt_ne, v)
        _add(v, vel_ne_mps, v)  # v + a dt
        _abs(self._v_int_c, s)  # speeds
        _maximum(s, self._tiny, out=s)
        if v_min is None:
            _minimum(s, v_max, out=q)
        else:
            _maximum(s, v_min, out=q)
            _minimum(q, v_max, out=q)
        _divide(q, s, q)
        vel = _multiply(v, self._q_col)
        return _add(pos_ne_m, _multiply(vel, dt_ne, v)), vel

    def velocity_command(self, vel_ne_mps: np.ndarray, accel_ne_mps2: np.ndarray, dt_s: float) -> np.ndarray:
        """(n, 2) velocity setpoint as ``velocity_command(vel, accel, dt_s, params, formation)``."""
        if not self._fused or accel_ne_mps2.shape != (self.n, 2):
            v_min, v_max = self._plan.v_min_mps, self._plan.v_max_mps
            return as_ne(_clamp_speed_c(as_complex(vel_ne_mps + accel_ne_mps2 * dt_s), v_min, v_max))
        return self.integrate(self._zero_ne, vel_ne_mps, accel_ne_mps2, dt_s)[1]

    def _set_dt(self, dt_s: float) -> None:
        self._dt = dt_s
        self._a_max_dt = np.full(self.n, self.params.a_max_mps2 * dt_s)
        self._dt_row = np.array([dt_s, 1.0])
        self._dt_ne = np.full((self.n, 2), dt_s)
        self._fa = (
            self._s,
            self._v_raw,
            self._vel_block_c,
            self._a_max,
            self._a_max_dt,
            self._v_min,
            self._v_max,
        )


def _accel_sparse(
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    slot_pos_ne_m: np.ndarray,
    slot_vel_ne_mps: np.ndarray,
    formation: Formation,
    obstacles: Obstacles,
    params: ControlParams,
) -> np.ndarray:
    """``control_accel`` evaluating only the vehicle-obstacle and vehicle-vehicle pairs that need it."""
    plan = _plan(formation, params)
    a_max = params.a_max_mps2
    if plan.low_rank is None:
        n2 = 2 * formation.n
        states = np.concatenate((pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps))
        accel = as_complex(plan.gains @ (states[:n2] - states[n2:]))  # (n,) complex formation term
    else:
        w, to_u, row_gains, sum_pairs, follower_c = plan.low_rank
        states = np.concatenate((pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps), axis=1)  # (n, 8)
        u = states @ to_u  # kp x_hat + kv v_hat (n, 2)
        own = np.multiply(states, row_gains) @ sum_pairs  # g_p x_hat + g_v v_hat (n, 2)
        accel = as_complex(np.multiply(w @ (w.T @ u), follower_c) - own)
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


_local = threading.local()  # per thread: {(id(formation), id(obstacles), id(params)): (them, ControlStep)}


def control_step(formation: Formation, obstacles: Obstacles, params: ControlParams) -> ControlStep:
    """The ``ControlStep`` of (formation, obstacles, params), cached per thread (the latest one without hashing)."""
    last = getattr(_local, "last", None)
    if last is not None and last[0] is formation and last[1] is obstacles and last[2] is params:
        return last[3]
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (id(formation), id(obstacles), id(params))
    entry = cache.get(key)
    if entry is None or entry[0] is not formation or entry[1] is not obstacles or entry[2] is not params:
        if len(cache) >= 64:
            cache.clear()
        entry = cache[key] = (formation, obstacles, params, ControlStep(formation, obstacles, params))
    _local.last = entry
    return entry[3]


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
    (``slot_positions_ne`` / ``slot_velocities_ne``). Thin wrapper over the cached ``control_step(formation,
    obstacles, params)``; a caller stepping the same triple many times can hold that ``ControlStep`` itself.
    """
    return control_step(formation, obstacles, params)(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)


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
    step = _last_step(leader_mask, params)
    if step is not None:  # the formation control_accel just ran (or its leader mask)
        return step.velocity_command(vel_ne_mps, accel_ne_mps2, dt_s)
    v_min, v_max = _limits_for(leader_mask, params)
    return as_ne(_clamp_speed_c(as_complex(vel_ne_mps + accel_ne_mps2 * dt_s), v_min, v_max))


def _last_step(leader_mask: np.ndarray | Formation | None, params: ControlParams) -> ControlStep | None:
    """This thread's latest ``ControlStep`` when it has these speed limits (same params, and ``leader_mask`` its
    formation or that formation's ``leader_mask`` array) and the fused path; else None."""
    last = getattr(_local, "last", None)
    if last is None or last[2] is not params or not last[3]._fused:
        return None
    formation = last[0]
    if leader_mask is formation or leader_mask is formation.__dict__.get("leader_mask"):
        return last[3]
    return None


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
    step = _last_step(leader_mask, params)
    if step is not None:  # the formation control_accel just ran (or its leader mask)
        return step.integrate(pos_ne_m, vel_ne_mps, accel_ne_mps2, dt_s)
    return _integrate_plain(pos_ne_m, vel_ne_mps, accel_ne_mps2, dt_s, params, leader_mask)


def _integrate_plain(
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    accel_ne_mps2: np.ndarray,
    dt_s: float,
    params: ControlParams,
    leader_mask: np.ndarray | Formation | None,
) -> tuple[np.ndarray, np.ndarray]:
    v_min, v_max = _limits_for(leader_mask, params)
    vel = as_ne(_clamp_speed_c(as_complex(vel_ne_mps + accel_ne_mps2 * dt_s), v_min, v_max))
    return pos_ne_m + vel * dt_s, vel
