"""``ControlStep``: ``control.control_accel`` + ``control.integrate`` prepared once for a (formation, obstacles,
params) triple and called per time step, for callers that step it many times (the offline simulator).

Same frame, units and results as the plain law (tested against it on every path). Speed: numpy's per-call overhead
dominates for a few vehicles, so the step works on complex numbers (north + 1j east: one call per norm, turn or
difference) and preallocated work arrays. Two paths, chosen on construction:

- fused (fixed-sense rotation active wherever the repulsion is, i.e. ``eta1 >= 1``, and n (n + m + 1) <= 2048,
  e.g. 16 vehicles among 30 obstacles): the offsets of every vehicle from every point (the vehicles, for
  separation, then the obstacle centres) and the formation term share one (n + m + 1, n) complex work array, so
  the band arithmetic, the first acceleration limit and the sum of all forces are a dozen numpy calls whatever n
  and m are; the obstacle gain ``beta1 (1 + 1j zeta1)`` gives repulsion and rotation in one multiply.
- pair-sparse (larger problems, the ``paper`` rotation rule, ``eta1 < 1``): only the vehicle-obstacle and
  vehicle-vehicle pairs inside their influence distance are evaluated, and ``Omega = c (I - W W^T)`` for large
  complete graphs makes the formation term O(n) instead of O(n^2).
"""

from __future__ import annotations

import numpy as np

from groundstation.core.apf import (
    S_MIN,
    Obstacles,
    as_complex,
    as_ne,
    obstacle_sum_c,
    obstacle_weights_c,
    rotation_c,
    separation_force_c,
)
from groundstation.core.control import ControlParams, integrate, speed_limits
from groundstation.core.formation import Formation
from groundstation.errors import FormationError

# numpy >= 2: sign(z) = z / |z| for complex z, sign(0) = 0 (numpy 1 took the sign of the real part)
_SIGN_IS_UNIT = bool(np.sign(np.complex128(3.0 + 4.0j)) == 0.6 + 0.8j)
# the fused path evaluates all n (n + m + 1) pairs: only for small problems
_FUSED_MAX_CELLS = 2048
# below this many (rows x columns), one matmul gives all offsets and the formation term
_ONE_MATMUL_MAX = 4096

_abs, _add, _concatenate, _divide, _matmul = np.abs, np.add, np.concatenate, np.divide, np.matmul
_maximum, _minimum, _multiply, _sign, _subtract = np.maximum, np.minimum, np.multiply, np.sign, np.subtract


def _dense_gains(formation: Formation, params: ControlParams) -> np.ndarray:
    """(n, 2n) -[Gp Gv] / mass: tracking accel = gains @ [x_hat; v_hat] (rows: leader PD or stress)."""
    lead = formation.leader_mask[:, None]
    eye = np.eye(formation.n)
    g_p = np.where(lead, params.leader_kp * eye, params.kp * formation.stress)
    g_v = np.where(lead, params.leader_kv * eye, params.kv * formation.stress)
    return np.hstack([g_p, g_v]) / -params.mass_kg


def _low_rank(formation: Formation, params: ControlParams) -> tuple | None:
    """Factors of the formation term when the stress is c (I - W W^T) with W (n, 3) an orthonormal basis of
    [r 1] (large complete graphs): (W, states to kp x_hat + kv v_hat, row gains, pair sums, follower c / mass
    (n, 2)), or None (other graphs, or n small)."""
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


class ControlStep:
    """The control law of one (formation, obstacles, params) triple, prepared once and called per time step.

    ``step(pos, vel, slots, slot_vel)`` (or calling it) is ``control_accel`` (same arrays, units, result);
    ``integrate(pos, vel, accel, dt_s)`` is ``integrate`` with the formation's limits; ``advance(pos, vel, slots,
    slot_vel, dt_s)`` is both in one call, returning (pos (n, 2), vel (n, 2)); ``run`` fills whole (T, n, 2)
    trajectories by the same steps as ``advance``. Returned arrays are new (never views of the work buffers).

    The work buffers are reused between calls: one instance must not be called from several threads at once.
    """

    def __init__(self, formation: Formation, obstacles: Obstacles, params: ControlParams) -> None:
        self.formation, self.obstacles, self.params = formation, obstacles, params
        self.n = n = formation.n
        m = len(obstacles)
        self._v_min, self._v_max = speed_limits(formation.leader_mask, params)
        sense = {"clockwise": 1j, "counterclockwise": -1j}.get(params.rotation_rule)
        fixed = sense is not None and params.eta1 >= 1.0
        # beta1 (1 + 1j zeta1) / mass (-1j counterclockwise): the summed offsets * weights to repulsion + rotation
        self._obstacle_gain = params.beta1 * (1.0 + sense * params.zeta1) / params.mass_kg if fixed else None
        separation = params.separation_enabled and n >= 2
        k = (n if separation else 0) + m  # points each vehicle is compared with
        self._fused = _SIGN_IS_UNIT and (m == 0 or fixed) and n * (k + 1) <= _FUSED_MAX_CELLS
        self._low_rank = None if self._fused else _low_rank(formation, params)
        self._gains = _dense_gains(formation, params) if self._low_rank is None else None
        self._dt_s = None
        #: which implementation the step uses: "fused", "sparse" or "sparse-low-rank" (see the module docstring)
        self.path = "fused" if self._fused else "sparse" if self._low_rank is None else "sparse-low-rank"
        if self._fused:
            self._build_fused(separation, k)

    # -- the public interface ------------------------------------------------------------------------------------

    def __call__(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        slot_pos_ne_m: np.ndarray,
        slot_vel_ne_mps: np.ndarray,
    ) -> np.ndarray:
        """(n, 2) acceleration command (m/s^2), as ``control_accel``."""
        self._check(pos_ne_m)
        if not self._fused:
            return self._accel_sparse(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
        y, ref = self._load(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
        acc = self._fused_accel(y, self._yc[0], ref)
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
            return self.integrate(pos_ne_m, vel_ne_mps, accel, dt_s)
        self._check(pos_ne_m)
        y, ref = self._load(pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps)
        if dt_s != self._dt_s:
            self._set_dt(dt_s)
        self._fused_advance(y, *self._step_views, ref)
        n = self.n
        return self._y[1, n : 2 * n].copy(), self._y[1, :n].copy()

    def run(self, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray, slot_pos_ne_m: np.ndarray,
            slot_vel_ne_mps: np.ndarray, dt_s: float) -> None:  # fmt: skip
        """Fill ``pos_ne_m``/``vel_ne_mps`` (T, n, 2) from their first rows by T - 1 ``advance`` steps along the
        slots (T - 1 or more, n, 2) (the offline simulator's loop, without per-step allocations)."""
        steps = pos_ne_m.shape[0] - 1
        if not self._fused:
            for k in range(steps):
                pos_ne_m[k + 1], vel_ne_mps[k + 1] = self.advance(
                    pos_ne_m[k], vel_ne_mps[k], slot_pos_ne_m[k], slot_vel_ne_mps[k], dt_s
                )
            return
        if dt_s != self._dt_s:
            self._set_dt(dt_s)
        n = self.n
        y = np.empty((steps + 1, self._y.shape[1], 2))  # per step: velocities, positions, obstacle centres
        y[:, 2 * n :] = self.obstacles.centers_ne_m
        y[0, :n], y[0, n : 2 * n] = vel_ne_mps[0], pos_ne_m[0]
        yc = y.view(np.complex128)[..., 0]
        # the formation term's reference part (slots and slot velocities) for every step at once
        ref = _matmul(self._gains_ref, _concatenate((slot_pos_ne_m[:steps], slot_vel_ne_mps[:steps]), axis=1))
        advance = self._fused_advance
        for args in zip(
            y, yc, yc[:-1, :n], yc[:-1, n : 2 * n], yc[1:, :n], yc[1:, n : 2 * n], ref, strict=False
        ):
            advance(*args)
        vel_ne_mps[1:] = y[1:, :n]
        pos_ne_m[1:] = y[1:, n : 2 * n]

    def integrate(
        self, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray, accel_ne_mps2: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pos (n, 2), vel (n, 2)) as ``integrate(pos, vel, accel, dt_s, params, formation)``."""
        return integrate(pos_ne_m, vel_ne_mps, accel_ne_mps2, dt_s, self.params, self.formation)

    def _check(self, pos_ne_m: np.ndarray) -> None:
        if pos_ne_m.shape[0] != self.n:
            raise FormationError(f"formation has {self.n} slots but {pos_ne_m.shape[0]} vehicles were given")

    # -- the fused path ------------------------------------------------------------------------------------------

    def _build_fused(self, separation: bool, k: int) -> None:
        n, params, obs = self.n, self.params, self.obstacles
        m = len(obs)
        rows = 2 * n + m
        # states y (2, rows, 2): this step's and the next step's [velocities; positions; obstacle centres], so
        # that the positions followed by the centres are the k points every vehicle is compared with
        self._y = y = np.empty((2, rows, 2))
        y[:, 2 * n :] = obs.centers_ne_m
        self._yc = yc = y.view(np.complex128)[..., 0]
        g = self._gains  # (n, 2n) on [x_hat; v_hat]
        self._gains_ref = np.hstack([-g[:, :n], -g[:, n:]])  # on [slots; slot velocities]
        gains_state = np.hstack([g[:, n:], g[:, :n]])  # on [velocities; positions]
        self._ref_in, self._ref = np.empty((2 * n, 2)), np.empty((n, 2))
        first = n if separation else 2 * n  # row of y of the first point
        # small problems: one (n (k + 1), rows) matrix maps y to all offsets and the formation term at once
        if n * (k + 1) * rows <= _ONE_MATMUL_MAX:
            h = np.zeros((k + 1, n, rows))
            h[:k, np.arange(n), n + np.arange(n)] = 1.0  # + position of vehicle i
            h[np.arange(k), :, first + np.arange(k)] -= 1.0  # - point j
            h[k, :, : 2 * n] = gains_state
            self._h, self._gains_state = h.reshape(n * (k + 1), rows), None
        else:
            self._h, self._gains_state = None, gains_state
        self._first = first
        # work (k + 1, n) complex: row j < k the offsets of the vehicles from point j, row k the formation term
        c = np.zeros((k + 1, n), dtype=np.complex128)
        sep_band = params.separation_influence_m - params.separation_min_m
        n_sep = n if separation else 0

        def per_point(sep_value: float, obstacle_values: np.ndarray, last: float) -> np.ndarray:
            column = np.concatenate([np.full(n_sep, sep_value), obstacle_values, [last]])
            # (k + 1, n): the work's shape (faster than broadcasting)
            return np.repeat(column[:, None], n, axis=1)

        # per pair: q = max(band / max(d - rc, S_MIN band) - 1, 0) = max(1/s - 1, 0); the last row (formation
        # term, d = |a0|) gets rc = 0, floor = band = a_max and no "- 1": q = a_max / max(|a0|, a_max), its limit
        rc = per_point(params.separation_min_m, obs.collision_radius_m, 0.0)
        gap = per_point(S_MIN * sep_band, obs.min_gap_m, params.a_max_mps2)
        band = per_point(sep_band, obs.band_m, params.a_max_mps2)
        one = per_point(1.0, np.ones(m), 0.0)
        # force gain per point (per unit mass): separation, repulsion + fixed-sense rotation; 1 for the formation row
        obstacle_gain = 0.0 if self._obstacle_gain is None else self._obstacle_gain
        point_gain = np.concatenate(
            [np.full(n_sep, params.separation_gain / params.mass_kg), np.full(m, obstacle_gain), [1.0]]
        ).astype(np.complex128)
        t = np.empty((k + 1, n))
        acc = np.empty(n, dtype=np.complex128)
        self._work = (
            self._h,
            c.view(np.float64).reshape(n * (k + 1), 2),  # the work as real rows
            c[k].view(np.float64).reshape(n, 2),  # the formation term row as (n, 2)
            c,
            np.empty((k + 1, n)),
            t,
            rc,
            gap,
            band,
            one,
            np.zeros((k + 1, n)),
            c[:k],  # (k, n) offsets
            t[:k],  # (k, n) band factors
            point_gain,
            acc,
        )
        self._a_max = np.full(n, params.a_max_mps2)
        self._v_min_fused = (
            self._v_min if np.any(self._v_min) else None
        )  # None: no lower limit, one call less
        self._s, self._v_raw, self._p_step = np.empty(n), np.empty(n, complex), np.empty(n, complex)
        self._acc_ne, self._s_col = acc.view(np.float64).reshape(n, 2), self._s[:, None]
        self._step_views = (yc[0], yc[0, :n], yc[0, n : 2 * n], yc[1, :n], yc[1, n : 2 * n])

    def _load(self, pos, vel, slots, slot_vel) -> tuple[np.ndarray, np.ndarray]:
        """(this step's states y (rows, 2), the formation term's reference part (n, 2)) from the inputs."""
        y = self._y[0]
        _concatenate((vel, pos), out=y[: 2 * self.n])
        _concatenate((slots, slot_vel), out=self._ref_in)
        return y, _matmul(self._gains_ref, self._ref_in, self._ref)

    def _fused_accel(self, y: np.ndarray, yc: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """(n,) complex total acceleration before its final limit (in ``self._acc``), from the states ``y`` (rows,
        2) (``yc`` the same as complex (rows,)) and the reference part ``ref`` (n, 2) of the formation term."""
        h, c_rows, a0, c, r, t, rc, gap, band, one, zero, offsets, factors, gain, acc = self._work
        if h is not None:
            _matmul(h, y, c_rows)  # offsets and the formation term's state part
        else:
            n = self.n
            _matmul(self._gains_state, y[: 2 * n], a0)
            _subtract(yc[None, n : 2 * n], yc[self._first :, None], offsets)
        _add(a0, ref, a0)  # the formation term, before its limit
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

    def _fused_advance(self, y, yc, v_now, p_now, v_next, p_next, ref) -> None:
        """One step: the next velocities and positions (complex (n,) views ``v_next``, ``p_next``) from the states
        ``y``/``yc`` (with the current ``v_now``, ``p_now``) and ``ref`` (``_fused_accel``); eqs. (13)-(15)."""
        acc = self._fused_accel(y, yc, ref)
        s, v_raw = self._s, self._v_raw
        _abs(acc, s)
        _maximum(s, self._a_max, out=s)
        _divide(self._a_max_dt, s, s)  # dt * limit factor
        _multiply(acc, s, v_raw)
        _add(v_raw, v_now, v_raw)  # v + a dt
        _abs(v_raw, s)  # speeds
        if self._v_min_fused is not None:
            _maximum(s, self._v_min_fused, out=s)
        _minimum(s, self._v_max, out=s)
        _sign(v_raw, v_raw)  # direction; a zero velocity stays zero
        _multiply(v_raw, s, v_next)
        _multiply(v_next, self._dt_s, self._p_step)
        _add(p_now, self._p_step, p_next)

    def _set_dt(self, dt_s: float) -> None:
        self._dt_s = dt_s
        self._a_max_dt = np.full(self.n, self.params.a_max_mps2 * dt_s)

    # -- the pair-sparse path ------------------------------------------------------------------------------------

    def _accel_sparse(self, pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps) -> np.ndarray:
        """(n, 2) acceleration evaluating only the vehicle-obstacle and vehicle-vehicle pairs that need it."""
        params, obstacles = self.params, self.obstacles
        a_max, inv_mass = params.a_max_mps2, 1.0 / params.mass_kg
        if self._low_rank is None:
            n2 = 2 * self.n
            states = np.concatenate((pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps))
            accel = as_complex(self._gains @ (states[:n2] - states[n2:]))  # (n,) complex formation term
        else:
            w, to_u, row_gains, sum_pairs, follower_c = self._low_rank
            states = np.concatenate((pos_ne_m, vel_ne_mps, slot_pos_ne_m, slot_vel_ne_mps), axis=1)  # (n, 8)
            u = states @ to_u  # kp x_hat + kv v_hat (n, 2)
            own = np.multiply(states, row_gains) @ sum_pairs  # g_p x_hat + g_v v_hat (n, 2)
            accel = as_complex(np.multiply(w @ (w.T @ u), follower_c) - own)
        accel = accel * (
            a_max / np.maximum(np.abs(accel), a_max)
        )  # limited before the safety terms are added
        z = as_complex(pos_ne_m)
        extra = None
        if len(obstacles):
            if self._obstacle_gain is not None:  # fixed-sense rotation, active wherever the repulsion is
                extra = obstacle_sum_c(z, obstacles)
                if extra is not None:
                    extra = extra * self._obstacle_gain  # repulsion and rotation in one multiply
            else:
                d, dist, w = obstacle_weights_c(z, obstacles)
                forces = params.beta1 * d * w
                rot_forces = forces * (dist <= params.eta1 * obstacles.influence_radius_m)
                rotation = rotation_c(
                    rot_forces, as_complex(slot_pos_ne_m) - z, params.zeta1, params.rotation_rule
                )
                extra = (np.add.reduce(forces, axis=1) + rotation) * inv_mass
        if params.separation_enabled:
            sep = separation_force_c(
                z, pos_ne_m, params.separation_min_m, params.separation_influence_m, params.separation_gain
            )
            if sep is not None:
                extra = sep * inv_mass if extra is None else extra + sep * inv_mass
        if extra is not None:
            accel = accel + extra
            accel = accel * (a_max / np.maximum(np.abs(accel), a_max))
        return as_ne(accel)
