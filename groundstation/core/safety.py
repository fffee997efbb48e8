"""Predictive safety filter for the commanded horizontal velocities: minimally invasive, with a guarantee.

Frame and units: common NED, horizontal (north, east); metres, seconds, m/s. Arrays (n, 2) in fleet order.

Formulation: control-barrier-function certificates for multi-robot systems (Wang, Ames & Egerstedt, IEEE T-RO 2017:
pairwise constraints shared by the two vehicles, solved as one least-squares QP), extended to this lagged,
velocity-controlled vehicle by a backup trajectory (a braking plan):

- Backup: the active brake of ``DiscreteModel.brake_gain`` (u = -K z: when it acts, PX4's acceleration command is
  ``-brake_gain_per_s * v``; it cancels PX4's integrator, so there is no 5-10 s creep; ~0.9 m per m/s of speed at
  a 0.3 s round trip, peak acceleration command ``brake_gain_per_s * speed``).
- Plan: the command u sent now (held one tick), then the brake; predicted with the linear model
  (``vehicle_model``), latency and PX4 dead time included. Positions are affine in u: ``P_k = P_k^ref + q_k
  (u - u_brake)`` at samples k over the horizon (the tick grid up to ``horizon_s``, plus the rest point).
- Barrier of a pair / of a vehicle and a body: ``h`` = the smallest margin (distance minus required distance) of
  its braking plan, now and at every sample. Each tick enforces the discrete-time CBF condition
  ``h(next plan) >= (1 - gamma) h(current plan)``, ``gamma = 1 - exp(-barrier_rate_per_s dt)``, per pair (shared
  by the two vehicles), per vehicle-obstacle, vehicle-body and vehicle-fence-edge. Distances are linearised at
  the reference plan (the brake from now), along the direction between the two predicted positions: since
  ``|x| >= n.x`` for a unit n, the linear constraints are conservative for pairs, obstacles and bodies, exact for
  convex fence edges.
- Minimally invasive: u = argmin |u - u_des|^2 over all vehicles subject to those linear constraints, solved
  exactly by Lawson & Hanson's least-distance programming (one NNLS, ``scipy.optimize.nnls``) over a working
  set of the most violated samples, grown until no sample is violated (a few rounds). Nothing near: u == u_des
  bit for bit. The constraints carry a slack priced at ``slack_weight`` so the problem is always solvable;
  ``feasible`` tells whether any slack was needed.

Guarantee (by induction: the brake continued from the next tick is the plan certified now, so it is always
feasible, and h never becomes negative): each pair stays >= ``min_separation_m`` apart, each vehicle stays
outside every obstacle's collision radius (and other bodies' uncertainty radius + min separation) and inside the
fence, in continuous time, provided that

1. the vehicle follows ``VehicleModel`` (linear: the acceleration clamp does not act along the plan, reported as
   ``max_accel_cmd_mps2``; PX4's acceleration command stays under the clamp when the speed is at most
   ``max_accel_mps2 / brake_gain_per_s`` (7 m/s) and desired commands do not jump by more than ~4 m/s a tick);
2. the model's ``latency_s`` is the round trip of the link (command uplink + telemetry downlink) and is about the
   same for all vehicles (a difference dL between two vehicles costs up to speed * dL of separation);
3. the state estimate is within ``margin_m`` (position and braking-plan error; velocity noise of 0.2 m/s RMS
   moves a brake's end point by ~0.1-0.2 m) and vehicles measured this tick; unmeasured vehicles are
   dead-reckoned with the filter's own commands and their margin grows by ``stale_growth_mps`` per second of age;
4. every vehicle obeys the filter's output (the station sends it; ``record_sent`` if it sent something else);
5. other bodies move within ``radius_m + a t^2 / 2`` (a: the body's ``accel_mps2``, else ``other_accel_mps2``) of
   their constant-velocity extrapolation over the horizon (the caller grows ``radius_m`` with telemetry age);
6. the plan was feasible at the first call (vehicles start apart and inside the fence with room to brake).
   Otherwise the filter steers back toward safety (h recovers at rate gamma) and reports ``feasible=False``.

Speed: a command the filter changes never comes out faster than ``design_speed_mps`` (or the desired command):
a solution that is faster is scaled down to it along its own direction, and where that leaves a barrier unmet
``feasible`` is False. Uncapped, two nearly opposite constraints (a vehicle between two landing bodies) were met
by a 9 m/s escape sideways.

Recovery: a barrier that is already negative (estimate noise, a body that grew, vehicles that started too close)
asks every sample to recover by ``gamma |h|``, divided by that sample's sensitivity ``q`` -- about 0.001-0.005 m per
m/s in the first samples after PX4's dead time -- so a few centimetres of deficit would ask for tens of m/s. So
each vehicle gives at most ``recovery_mps`` (default 2 m/s) beyond its brake: a row of one vehicle against an
obstacle, the fence or a body PX4 holds still (landing, ``accel_mps2`` 0) asks at most that; a pair's row (their
relative velocity) and a row against a body that may manoeuvre (held, lost: it can close like the other vehicle of
a pair) twice that. That is faster than a
stale body's radius grows (1 m/s) and a landing body's (0.5 m/s), and a pair that starts inside its barrier (a row
3 m apart) separates as at the former cap (the design speed, 4 m/s, for every row); but a vehicle waiting next to
a landing one is no longer thrown at 4 m/s toward the fence by a 5 cm deficit (the corridor mission: 4 seeds in
8 ended by the geofence failsafe, 0 of 16 now).

Between samples the distance can dip below the sampled one by at most ``(2 v)^2 s^2 / (8 d) + a s^2 / 4`` (s the
sample spacing, v ``design_speed_mps``, a the clamp): that is added to every required distance.

Fence: a convex polygon is exact (one half-plane per edge); a non-convex polygon is replaced, per vehicle and
tick, by the convex region bounded by the lines through each edge's closest point to the vehicle (inside the
polygon, conservative; the induction argument then holds only approximately); a circle is linearised along the
radius at the reference plan (second-order error q^2 |u - u_brake|^2 / (2 R), a few mm for R >= 10 m).

State estimate: a steady-state Kalman observer per vehicle and axis on [p, v, I, a] (PX4's integrator and lagged
acceleration are not measured): each call propagates the model with the command the filter output last tick,
then corrects toward the measured position and velocity (NaN: no correction). The commands still in flight are
known exactly. First measurement: steady cruise at the measured velocity.

Unknown vehicles (never measured): command zero, excluded from the constraints and flagged ``unknown``.
NaN desired commands: replaced by the brake (flagged in ``brake_only``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from groundstation.core import safety_rows
from groundstation.core.apf import Obstacles
from groundstation.core.arrays import nan_to_num
from groundstation.core.limits import Geofence
from groundstation.core.vehicle_model import ACC, INT, POS, VEL, DiscreteModel, VehicleModel
from groundstation.errors import FormationError

__all__ = [
    "MovingBodies",
    "SafetyFilter",
    "SafetyResult",
    "predicted_closest_approach",
]


@dataclass(frozen=True, eq=False)
class MovingBodies:
    """Bodies the filter must avoid but cannot command (vehicles out of the formation: held, lost, landing):
    positions (k, 2) m, velocities (k, 2) m/s (NaN = unknown: treated as at rest), uncertainty radii (k,) m that
    the caller grows with telemetry age, and optionally each body's bound on its acceleration away from that
    constant-velocity extrapolation (k,) m/s^2 (None: the filter's ``other_accel_mps2`` for all; 0 for a body
    whose radius already bounds where it can go, e.g. a vehicle PX4 holds in place). Rows with a NaN position
    are ignored."""

    pos_ne_m: np.ndarray
    vel_ne_mps: np.ndarray
    radius_m: np.ndarray
    accel_mps2: np.ndarray | None = None

    @classmethod
    def empty(cls) -> MovingBodies:
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


@dataclass(frozen=True, eq=False)
class SafetyResult:
    """One tick's output (fleet order)."""

    u_ne_mps: np.ndarray  # (n, 2) safe commands to send
    modified: np.ndarray  # (n,) bool: command differs from the desired one
    brake_ne_mps: np.ndarray  # (n, 2) the backup (brake) commands of this tick
    min_pair_distance_m: float  # predicted smallest pair distance, now and over the braking plan (inf: < 2)
    closest_pair: tuple[int, int] | None
    min_clearance_m: float  # predicted smallest clearance to obstacles (beyond the collision radius), the fence
    # (inside), other bodies (beyond radius + min separation): inf when there is none
    feasible: bool  # every constraint met without slack (the guarantee holds)
    max_accel_cmd_mps2: float  # predicted peak PX4 acceleration command along the plan (linear model valid if <
    # the clamp)
    unknown: np.ndarray  # (n,) bool: no state (never measured): command zero, not protected
    dead_reckoned: np.ndarray  # (n,) bool: not measured this tick
    brake_only: np.ndarray  # (n,) bool: desired command was NaN: the brake was sent
    active_constraints: int  # rows in the final working set
    iterations: int


class SafetyFilter:
    """Prepared once per fleet size, model, tick and limits; call every tick (see the module docstring).

    ``SafetyFilter(n, model, dt_s, *, min_separation_m=1.5, obstacles=None, fence=None, margin_m=0.5, ...)``
    then ``result = f(pos_ne_m, vel_ne_mps, u_des_ne_mps, others=None)`` every ``dt_s``.
    """

    def __init__(
        self,
        n: int,
        model: VehicleModel,
        dt_s: float,
        *,
        min_separation_m: float = 1.5,
        obstacles: Obstacles | None = None,
        fence: Geofence | None = None,
        margin_m: float = 0.5,
        barrier_rate_per_s: float = 3.0,
        brake_gain_per_s: float = 1.3,
        design_speed_mps: float = 5.0,
        horizon_s: float | None = None,
        pos_noise_m: float = 0.1,
        vel_noise_mps: float = 0.2,
        accel_noise_mps2: float = 0.3,
        stale_growth_mps: float = 1.0,
        other_accel_mps2: float = 1.0,
        recovery_mps: float = 2.0,
        slack_weight: float = 1e8,
        max_iterations: int = 12,
    ) -> None:
        if n < 1:
            raise FormationError("a safety filter needs at least one vehicle")
        for name, value in (("dt_s", dt_s), ("barrier_rate_per_s", barrier_rate_per_s),
                            ("brake_gain_per_s", brake_gain_per_s), ("design_speed_mps", design_speed_mps),
                            ("recovery_mps", recovery_mps), ("slack_weight", slack_weight)):
            if not (np.isfinite(value) and value > 0):
                raise FormationError(f"safety filter {name} must be a positive number, got {value}")
        for name, value in (("min_separation_m", min_separation_m), ("margin_m", margin_m),
                            ("stale_growth_mps", stale_growth_mps), ("other_accel_mps2", other_accel_mps2)):
            if not (np.isfinite(value) and value >= 0):
                raise FormationError(f"safety filter {name} must be a number >= 0, got {value}")
        self.n = n
        self.model = model
        self.dt_s = float(dt_s)
        self.min_separation_m = float(min_separation_m)
        self.margin_m = float(margin_m)
        self.gamma = float(1.0 - np.exp(-barrier_rate_per_s * dt_s))
        self.brake_gain_per_s = float(brake_gain_per_s)
        self.stale_growth_mps = float(stale_growth_mps)
        self.other_accel_mps2 = float(other_accel_mps2)
        self.slack_w = float(1.0 / np.sqrt(slack_weight))
        self.recovery_mps = float(recovery_mps)  # most a violated row asks of |u - u_brake| (m/s)
        self.speed_cap_mps = float(design_speed_mps)  # no command it changes comes out faster (m/s)
        self.max_iterations = int(max_iterations)
        self.max_rows = 2 * n + 32  # working-set cap (NNLS cost grows with the cube of the rows); beyond: infeasible
        d = model.discrete(self.dt_s)
        self.disc: DiscreteModel = d
        nx = d.nx
        self._k = d.brake_gain(self.brake_gain_per_s)
        self._acl = d.a - np.outer(d.b, self._k)

        # sample grid: every `stride` ticks (spacing ~0.05 s) from the next tick to the horizon, plus the rest
        stride = max(1, round(0.05 / self.dt_s))
        self.sample_spacing_s = stride * self.dt_s
        rest = d.rest_row(self._k)
        if horizon_s is None:
            horizon_s = self._auto_horizon(rest, design_speed_mps)
        self.horizon_s = float(horizon_s)
        ticks = np.arange(0, int(np.ceil(self.horizon_s / self.dt_s)) + 1, stride)
        rows, a_rows = [], []
        acmd_row, _ = d.acmd_rows()
        power = np.eye(nx)
        for k in range(int(ticks[-1]) + 1):
            if k in set(ticks.tolist()):
                rows.append(power[POS].copy())
                a_rows.append(acmd_row @ power)
            power = self._acl @ power
        rows.append(rest)
        self._cs = np.array(rows)  # (S, nx) position rows on the next-tick state
        self._ca = np.array(a_rows)  # acceleration-command rows (no rest sample)
        self._q = self._cs @ d.b  # (S,) sensitivity of each sample to (u - u_brake), m per m/s
        self._qa = self._ca @ d.b
        self._t = np.append((ticks + 1) * self.dt_s, (ticks[-1] + 1) * self.dt_s)  # sample times from now
        ok = self._q > 1e-6 * max(float(np.max(np.abs(self._q))), 1e-12)
        self._inv_q = np.where(ok, 1.0 / np.where(ok, self._q, 1.0), 0.0)  # 0: not controllable
        self._q_ok = ok
        self.q_max = float(np.max(self._q))
        s = self.sample_spacing_s
        self.intersample_m = float(
            (2.0 * design_speed_mps) ** 2 * s * s / (8.0 * max(min_separation_m, 0.5)) + model.max_accel_mps2 * s * s / 4
        )

        self._observer_gain(pos_noise_m, vel_noise_mps, accel_noise_mps2)
        self._triu = np.triu(np.ones((n, n), dtype=bool), 1)
        self._pairs_all = np.nonzero(self._triu)  # (i, j) of every pair
        self.set_limits(obstacles, fence)
        self.reset()

    # -- set-up ----------------------------------------------------------------------------------------------

    def _auto_horizon(self, rest: np.ndarray, speed: float) -> float:
        """Time for the brake from a cruise at ``speed`` to come within 5 cm of its rest point (+ 0.25 s); the
        rest point itself is the last sample (the remaining creep is slow and straight)."""
        d = self.disc
        z = d.state(np.zeros((1, 2)), np.array([[speed, 0.0]]))[:, 0, 0]
        final = rest @ z
        t = 0.0
        for _ in range(int(30.0 / self.dt_s)):
            z = self._acl @ z
            t += self.dt_s
            if abs(z[POS] - final) < 0.05 and abs(z[VEL]) < 0.05:
                break
        return t + 0.25

    def _observer_gain(self, pos_noise: float, vel_noise: float, acc_noise: float) -> None:
        d = self.disc
        phi = d.phys_a
        c = np.zeros((2, 4))
        c[0, POS], c[1, VEL] = 1.0, 1.0
        q = np.diag([1e-6, acc_noise**2 * self.dt_s, (0.2 * acc_noise) ** 2 * self.dt_s, 1e-6])
        r = np.diag([max(pos_noise, 1e-3) ** 2, max(vel_noise, 1e-3) ** 2])
        p = scipy.linalg.solve_discrete_are(phi.T, c.T, q, r)
        gain = p @ c.T @ np.linalg.inv(c @ p @ c.T + r)  # (4, 2)
        self._lp = gain[:, 0:1].copy()
        self._lv = gain[:, 1:2].copy()
        post = (np.eye(4) - gain @ c) @ p
        self.estimate_sigma = {"pos_m": float(np.sqrt(post[POS, POS])), "vel_mps": float(np.sqrt(post[VEL, VEL]))}

    def set_limits(self, obstacles: Obstacles | None = None, fence: Geofence | None = None) -> None:
        """Replace the static obstacles and the fence (the observer state is kept)."""
        obstacles = Obstacles.empty() if obstacles is None else obstacles
        self.obstacles = obstacles
        self.fence = fence
        extra = self.margin_m + self.intersample_m
        centres = [obstacles.centers_c]
        raw = [np.asarray(obstacles.collision_radius_m, dtype=float)]
        sign = [np.ones(len(obstacles))]
        self._halfplanes = None
        self._convex = True
        if fence is not None and fence.radius_m is not None:
            centres.append(np.array([complex(fence.center_ne_m[0], fence.center_ne_m[1])]))
            raw.append(np.array([float(fence.radius_m)]))
            sign.append(np.array([-1.0]))
        elif fence is not None:
            poly = np.asarray(fence.polygon_ne_m, dtype=float)
            z = poly[:, 0] + 1j * poly[:, 1]
            edge = np.roll(z, -1) - z
            area2 = float(np.sum((np.conj(z) * np.roll(z, -1)).imag))  # > 0: counter-clockwise in (north, east)
            turn = (np.conj(edge) * np.roll(edge, -1)).imag
            self._convex = bool(np.all(turn * np.sign(area2) >= -1e-12))
            inward = (1j if area2 > 0 else -1j) * edge / np.abs(edge)
            self._halfplanes = (z, edge, inward, np.ascontiguousarray((np.conj(inward) * z).real))
        self._body_c = np.concatenate(centres) if centres else np.zeros(0, complex)
        self._body_raw = np.concatenate(raw)
        self._body_sign = np.concatenate(sign)
        # required distance: obstacles r_c + margin; fence circle R - margin
        self._body_req = self._body_raw + self._body_sign * extra
        samples = (self._cs.shape[0], self._body_c.size)  # the same at every sample
        self._body_c_s = np.ascontiguousarray(np.broadcast_to(self._body_c, samples))  # (S, m) for the kernels
        self._body_req_s = np.ascontiguousarray(np.broadcast_to(self._body_req, samples))

    def reset(self) -> None:
        """Forget the state estimates (e.g. after a landing)."""
        nx, n = self.disc.nx, self.n
        self._z = np.zeros((nx, 2 * n))
        self._init = np.zeros(n, dtype=bool)
        self._age = np.zeros(n)
        self._sent: np.ndarray | None = None

    def record_sent(self, u_ne_mps: np.ndarray) -> None:
        """The commands actually sent this tick, when the station sent something else than the filter's output
        (failsafe, manual hold): the observer propagates with them."""
        self._sent = np.nan_to_num(np.asarray(u_ne_mps, dtype=float).reshape(-1)).copy()

    @property
    def state(self) -> np.ndarray:
        """(nx, n, 2) the observer's model state (see ``vehicle_model``)."""
        return self._z.reshape(self.disc.nx, self.n, 2).copy()

    # -- the tick ----------------------------------------------------------------------------------------------

    def __call__(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        u_des_ne_mps: np.ndarray,
        others: MovingBodies | None = None,
        apart: np.ndarray | None = None,
    ) -> SafetyResult:
        """Safe commands for this tick from the measured positions (n, 2) m, velocities (n, 2) m/s (NaN rows:
        unknown) and the desired commands (n, 2) m/s; ``others``: bodies to avoid; ``apart`` (n, n) bool: pairs
        kept apart otherwise (by altitude), constrained as any but left out of ``min_pair_distance_m``."""
        n, d = self.n, self.disc
        pos = np.asarray(pos_ne_m, dtype=float).reshape(n, 2)
        vel = np.asarray(vel_ne_mps, dtype=float).reshape(n, 2)
        u_des = np.array(u_des_ne_mps, dtype=float).reshape(n, 2)
        z = self._z
        if self._sent is not None:
            z = d.a @ z + d.b[:, None] * self._sent
        # -- observer ------------------------------------------------------------------------------------------
        ok_p = np.isfinite(pos).all(axis=1)
        ok_v = np.isfinite(vel).all(axis=1)
        new = ok_p & ~self._init
        if new.any():
            cols = np.flatnonzero(np.repeat(new, 2))
            v0 = np.where(ok_v[:, None], vel, 0.0)[new]
            z[:, cols] = d.state(pos[new], v0).reshape(d.nx, -1)
            self._init = self._init | new
        meas_p = ok_p & self._init & ~new
        meas_v = ok_v & self._init & ~new
        if meas_p.any() or meas_v.any():
            meas_p2 = np.repeat(meas_p, 2)
            ip = np.where(meas_p2, pos.reshape(-1) - z[POS], 0.0)
            iv = np.where(np.repeat(meas_v, 2), nan_to_num(vel.reshape(-1)) - z[VEL], 0.0)
            z[:4] += self._lp * nan_to_num(ip) + self._lv * iv
            # the position is measured (GPS-held): the plan starts from it, whatever the model expected (a
            # vehicle that is not yet obeying, in HOLD before OFFBOARD, or one that lost setpoints); its error is
            # what margin_m covers
            z[POS] = np.where(meas_p2, pos.reshape(-1), z[POS])
        self._z = z
        self._age = np.where(ok_p, 0.0, self._age + self.dt_s)
        known = self._init.copy()
        ext = self.stale_growth_mps * self._age  # (n,) extra margin of dead-reckoned vehicles

        # -- brake and reference plan --------------------------------------------------------------------------
        ub = -(self._k @ z)  # (2n,)
        zr = self._acl @ z
        p_ref = self._cs @ zr  # (S, 2n)
        ac_ref = self._ca @ zr
        ub_c = ub.view(np.complex128)
        bad_des = ~np.isfinite(u_des).all(axis=1)
        u_des_c = u_des.reshape(-1).view(np.complex128).copy()
        u_des_c[bad_des] = ub_c[bad_des]
        u_des_c[~known] = 0.0
        pc = p_ref.view(np.complex128)  # (S, n)
        now = np.ascontiguousarray(z[POS]).view(np.complex128)  # (n,)
        dev_des = np.abs(u_des_c - ub_c)
        dev_des[~known] = 0.0

        groups = _Groups(self, pc, now, ub_c, ext, known, others)
        u_c, info = self._solve(groups, u_des_c, ub_c, dev_des)
        u_c[~known] = 0.0
        u = u_c.view(np.float64).reshape(n, 2).copy()
        self._sent = u.reshape(-1).copy()

        # -- predicted figures of the plan sent --------------------------------------------------------------
        delta = u_c - ub_c
        min_pair, pair = groups.min_pair(delta, apart)
        clearance = groups.min_clearance(delta)
        acc = ac_ref + self._qa[:, None] * (u.reshape(-1) - ub)
        acc_c = np.abs(acc.view(np.complex128)[:, known]) if known.any() else np.zeros(1)
        modified = np.abs(u_c - nan_to_num(u_des.reshape(-1)).view(np.complex128)) > 1e-12
        return SafetyResult(
            u_ne_mps=u,
            modified=modified | bad_des,
            brake_ne_mps=np.where(known[:, None], ub.reshape(n, 2), 0.0),
            min_pair_distance_m=min_pair,
            closest_pair=pair,
            min_clearance_m=clearance,
            feasible=info["feasible"],
            max_accel_cmd_mps2=float(np.max(acc_c)) if acc_c.size else 0.0,
            unknown=~known,
            dead_reckoned=known & ~ok_p,
            brake_only=bad_des & known,
            active_constraints=info["rows"],
            iterations=info["iterations"],
        )

    def predicted_closest_approach(self) -> tuple[float, tuple[int, int] | None]:
        """Smallest pair distance (m) over the braking plan from the current estimate (brake from now on) and the
        pair, without running the filter: for a separation failsafe that acts before a breach."""
        n = self.n
        if n < 2 or self._init.sum() < 2:
            return float("inf"), None
        zr = self._acl @ self._z
        pc = np.vstack([np.ascontiguousarray(self._z[POS]), self._cs @ zr]).view(np.complex128)
        return _closest(pc, self._init)

    # -- solver -------------------------------------------------------------------------------------------------

    def _solve(self, g: _Groups, u_des: np.ndarray, ub: np.ndarray, dev_des: np.ndarray):
        """Least-squares projection of ``u_des`` onto the linearised constraints (working set + LDP/NNLS)."""
        n = self.n
        rows_i, rows_j, rows_n, rows_b = [], [], [], []
        u_ext = np.zeros(n + 1, complex)
        u_ext[:n] = u_des
        feasible = True
        iterations = 0
        dev = dev_des
        for _ in range(3):  # grow the candidate set if the solution moved more than the screening assumed
            fresh = g.activate(dev)
            if fresh is None and iterations:
                break
            if fresh is None and not g.any_on():  # nothing can be reached from u_des: it stands as it is
                break
            nrm, bh, gi, gj = g.arrays()
            in_w = np.zeros(bh.shape, dtype=bool)
            while iterations < self.max_iterations and bh.shape[1]:
                w = u_ext[gi] - u_ext[gj]
                viol = bh - (nrm.real * w.real + nrm.imag * w.imag)
                viol[in_w] = -np.inf  # rows already held (met up to their slack)
                k = np.argmax(viol, axis=0)
                cols = np.arange(bh.shape[1])
                worst = viol[k, cols]
                add = np.flatnonzero(worst > 1e-9)
                held = sum(r.size for r in rows_b)
                if add.size == 0 or held >= self.max_rows:
                    break
                if held + add.size > self.max_rows:  # the most violated first
                    add = add[np.argsort(-worst[add])[: self.max_rows - held]]
                kk = k[add]
                in_w[kk, add] = True
                rows_i.append(gi[add])
                rows_j.append(gj[add])
                rows_n.append(nrm[kk, add])
                rows_b.append(bh[kk, add])
                iterations += 1
                u_ext[:n], ok = self._ldp(
                    u_des, np.concatenate(rows_i), np.concatenate(rows_j), np.concatenate(rows_n),
                    np.concatenate(rows_b), ub,
                )
                feasible = ok
            dev = np.abs(u_ext[:n] - ub)
            if not g.screen_violated(dev):
                break
        # never faster than the design speed or the wish: the direction stands, the barriers' verdict follows
        speed = np.abs(u_ext[:n])
        cap = np.maximum(self.speed_cap_mps, np.abs(u_des))
        u_ext[:n] *= np.where(speed > cap, cap / np.maximum(speed, 1e-12), 1.0)
        if rows_b:
            nrm, bh, gi, gj = g.arrays()
            w = u_ext[gi] - u_ext[gj]
            feasible = bool(np.all(nrm.real * w.real + nrm.imag * w.imag >= bh - 1e-5))
            count = int(sum(r.size for r in rows_b))
        else:
            count = 0
        return u_ext[:n].copy(), {"feasible": feasible, "rows": count, "iterations": iterations}

    def _ldp(self, u_des, ri, rj, rn, rb, ub):
        """min |u - u_des|^2 + slack_weight |s|^2 s.t. Re(conj(n) (u_i - u_j)) + s >= b (Lawson & Hanson LDP)."""
        n = self.n
        veh = np.unique(np.concatenate([ri, rj[rj < n]]))
        col = np.full(n + 1, -1)
        col[veh] = np.arange(veh.size)
        c = rb.size
        p = 2 * veh.size
        e = np.zeros((p + c + 1, c))
        ar = np.arange(c)
        ci = col[ri]
        e[2 * ci, ar] = rn.real
        e[2 * ci + 1, ar] = rn.imag
        pair = rj < n
        cj = col[rj[pair]]
        e[2 * cj, ar[pair]] = -rn.real[pair]
        e[2 * cj + 1, ar[pair]] = -rn.imag[pair]
        e[p + ar, ar] = self.slack_w
        u_ext = np.zeros(n + 1, complex)
        u_ext[:n] = u_des
        w_des = u_ext[ri] - u_ext[rj]
        e[p + c] = rb - (rn.real * w_des.real + rn.imag * w_des.imag)
        f = np.zeros(p + c + 1)
        f[-1] = 1.0
        try:
            sol, _ = scipy.optimize.nnls(e, f, maxiter=50 * max(c, 10))
        except RuntimeError:
            out = u_des.copy()
            out[veh] = ub[veh]
            return out, False
        res = e @ sol - f
        if abs(res[-1]) < 1e-12:
            out = u_des.copy()
            out[veh] = ub[veh]
            return out, False
        x = -res[:p] / res[-1]
        out = u_des.copy()
        out[veh] += x[0::2] + 1j * x[1::2]
        return out, True


class _Groups:
    """Constraint groups of one tick: pairs (screened), vehicle-body (obstacles, fence circle, others) and
    vehicle-fence-edge; each with rows over the samples: ``Re(conj(nrm_k) w) >= bh_k`` with w = u_i - u_j (pairs)
    or u_i."""

    def __init__(self, f: SafetyFilter, pc, now, ub, ext, known, others: MovingBodies | None):
        self.f = f
        self.pc, self.now, self.ub, self.ext, self.known = pc, now, ub, ext, known
        n = f.n
        self.n = n
        gamma = f.gamma
        inv_q = f._inv_q
        self.pair_req = f.min_separation_m + f.margin_m + f.intersample_m
        # pair screening: bounding circles of the plans (now + samples)
        self.pair_lb = None
        self.pair_on = np.zeros(0, dtype=bool)
        if n >= 2 and known.sum() >= 2:
            both = np.vstack([pc, now[None, :]])
            lo = both.real.min(axis=0) + 1j * both.imag.min(axis=0)
            hi = both.real.max(axis=0) + 1j * both.imag.max(axis=0)
            centre = 0.5 * (lo + hi)
            rad = 0.5 * np.abs(hi - lo)
            lb = np.abs(centre[:, None] - centre[None, :]) - rad[:, None] - rad[None, :]
            lb -= self.pair_req + ext[:, None] + ext[None, :]
            self.pi, self.pj = f._pairs_all if known.all() else np.nonzero(f._triu & known[:, None] & known[None, :])
            self.pair_lb = lb[self.pi, self.pj]  # lower bound of each pair's barrier
            self.pair_on = np.zeros(self.pi.size, dtype=bool)
        # vehicle-body groups (all of them: few bodies)
        bc, breq, bsign, braw = f._body_c, f._body_req, f._body_sign, f._body_raw
        s_count = pc.shape[0]
        centres, req = f._body_c_s, f._body_req_s
        rec = np.full(bc.size, f.recovery_mps)  # per body: what a violated row asks at most (m/s)
        if others is not None and len(others.radius_m):
            op = np.asarray(others.pos_ne_m, dtype=float).reshape(-1, 2)
            ov = nan_to_num(np.asarray(others.vel_ne_mps, dtype=float).reshape(-1, 2))
            orad = np.asarray(others.radius_m, dtype=float).reshape(-1)
            oacc = (np.full(orad.size, f.other_accel_mps2) if others.accel_mps2 is None
                    else np.asarray(others.accel_mps2, dtype=float).reshape(-1))  # fmt: skip
            keep = np.isfinite(op).all(axis=1) & np.isfinite(orad)
            op, ov, orad, oacc = op[keep], ov[keep], orad[keep], oacc[keep]
            oc = (op[:, 0] + 1j * op[:, 1])[None, :] + (ov[:, 0] + 1j * ov[:, 1])[None, :] * f._t[:, None]
            oreq = (orad[None, :] + f.min_separation_m + f.margin_m + f.intersample_m
                    + 0.5 * oacc[None, :] * f._t[:, None] ** 2)
            centres = np.hstack([centres, oc])
            req = np.hstack([req, oreq])
            bsign = np.concatenate([bsign, np.ones(orad.size)])
            braw = np.concatenate([braw, orad + f.min_separation_m])
            # a body that may manoeuvre (held, lost) can close like a vehicle of a pair: the pair's share; one
            # PX4 holds still (landing, accel 0) is recovered from gently, like an obstacle
            rec = np.concatenate([rec, np.where(oacc > 0.0, 2.0 * f.recovery_mps, f.recovery_mps)])
            now_c = np.concatenate([bc, oc[0] - (ov[:, 0] + 1j * ov[:, 1]) * f._t[0]])
            now_req = np.concatenate([breq, orad + f.min_separation_m + f.margin_m + f.intersample_m])
        else:
            now_c, now_req = bc, breq
        self.body_raw, self.body_sign = braw, bsign
        self.body_centres = centres
        self.body_now = now_c
        self.body_req = req
        kv = self.kv = np.flatnonzero(known)
        m = centres.shape[1]
        parts = []  # (nrm, bh, gi, gj, h_now)
        if m and kv.size:
            nrm, bh, h_now = safety_rows.body_rows(pc, now, ub, ext, kv, centres, req, bsign, now_c, now_req, gamma,
                                                   inv_q, f._q_ok, rec)  # fmt: skip
            gi = np.repeat(kv, m)
            parts.append((nrm, bh, gi, np.full(gi.size, n), h_now))
        if f._halfplanes is not None and kv.size:
            z, edge, inward, offset = f._halfplanes
            margin = f.margin_m + f.intersample_m
            nrm, bh, h_now, proj, off, nrm_e, self.fence_clear = safety_rows.fence_rows(
                pc, now, ub, ext, kv, z, edge, inward, offset, f._convex, margin, gamma, inv_q, f._q_ok,
                f.recovery_mps)
            gi = np.repeat(kv, z.size)
            parts.append((nrm, bh, gi, np.full(gi.size, n), h_now))
            self.fence_h = (proj, off, nrm_e, kv)
        else:
            self.fence_h = None
        if len(parts) == 1:
            nrm, bh, gi, gj, h_now = parts[0]
        elif parts:
            nrm = np.hstack([p[0] for p in parts])
            bh = np.hstack([p[1] for p in parts])
            gi = np.concatenate([p[2] for p in parts])
            gj = np.concatenate([p[3] for p in parts])
            h_now = np.concatenate([p[4] for p in parts])
        else:
            nrm = np.zeros((s_count, 0), complex)
            bh = np.zeros((s_count, 0))
            gi = gj = np.zeros(0, dtype=int)
            h_now = np.zeros(0)
        self.single = (nrm, bh, gi, gj, h_now)
        self.single_on = np.zeros(gi.size, dtype=bool)
        self.pair_parts: list = []
        self._arrays = None

    def _screen(self, lb: np.ndarray, dev_i: np.ndarray, dev_j: np.ndarray) -> np.ndarray:
        """Groups whose barrier could be pushed below (1 - gamma) h by commands this far from the brake."""
        return self.f.gamma * lb <= self.f.q_max * (dev_i + dev_j) * 1.25 + 1e-9

    def activate(self, dev: np.ndarray):
        """Switch on the groups the deviations ``dev`` (n,) from the brake can reach; None if none new."""
        added = False
        if self.pair_lb is not None and self.pair_lb.size:
            want = self._screen(self.pair_lb, dev[self.pi], dev[self.pj]) & ~self.pair_on
            if want.any():
                self._add_pairs(np.flatnonzero(want))
                added = True
        _nrm, _bh, gi, _gj, h_now = self.single
        if gi.size:
            want = self._screen(h_now, dev[gi], 0.0) & ~self.single_on
            if want.any():
                self.single_on |= want
                added = True
        if added:
            self._arrays = None
            return True
        return None

    def any_on(self) -> bool:
        """Whether any group is switched on."""
        return bool(self.pair_parts) or bool(self.single_on.any())

    def screen_violated(self, dev: np.ndarray) -> bool:
        if (
            self.pair_lb is not None
            and self.pair_lb.size
            and (self._screen(self.pair_lb, dev[self.pi], dev[self.pj]) & ~self.pair_on).any()
        ):
            return True
        gi, h_now = self.single[2], self.single[4]
        return bool(gi.size and (self._screen(h_now, dev[gi], 0.0) & ~self.single_on).any())

    def _add_pairs(self, idx: np.ndarray) -> None:
        f = self.f
        self.pair_on[idx] = True
        ii, jj = self.pi[idx], self.pj[idx]
        # a pair's row bounds the two vehicles' relative velocity: each gives at most recovery_mps
        nrm, bh, delta = safety_rows.pair_rows(self.pc, self.now, self.ub, self.ext, ii, jj, self.pair_req, f.gamma,
                                               f._inv_q, f._q_ok, f.recovery_mps)  # fmt: skip
        self.pair_parts.append((nrm, bh, ii, jj, delta))

    def arrays(self):
        if self._arrays is None:
            nrm, bh, gi, gj, _ = self.single
            on = self.single_on
            parts_n = [nrm[:, on]] + [p[0] for p in self.pair_parts]
            parts_b = [bh[:, on]] + [p[1] for p in self.pair_parts]
            parts_i = [gi[on]] + [p[2] for p in self.pair_parts]
            parts_j = [gj[on]] + [p[3] for p in self.pair_parts]
            self._arrays = (np.hstack(parts_n), np.hstack(parts_b), np.concatenate(parts_i), np.concatenate(parts_j))
        return self._arrays

    # -- figures of the plan sent --

    def min_pair(self, delta_u: np.ndarray, apart: np.ndarray | None) -> tuple[float, tuple[int, int] | None]:
        if self.pair_lb is None or not self.pair_lb.size:
            return float("inf"), None
        q = self.f._q
        best, pair = np.inf, None
        for _nrm, _bh, ii, jj, delta in self.pair_parts:
            dist = np.abs(delta + q[:, None] * (delta_u[ii] - delta_u[jj]))
            dnow = np.abs(self.now[ii] - self.now[jj])
            both = np.minimum(dist.min(axis=0), dnow)
            if apart is not None:
                both = np.where(apart[ii, jj], np.inf, both)
            k = int(np.argmin(both))
            if both[k] < best:
                best, pair = float(both[k]), (int(ii[k]), int(jj[k]))
        off = ~self.pair_on
        if off.any():  # screened-out pairs: their lower bound (the plan is at least this far apart)
            lb = self.pair_lb[off] + self.pair_req + self.ext[self.pi[off]] + self.ext[self.pj[off]]
            if apart is not None:
                lb = np.where(apart[self.pi[off], self.pj[off]], np.inf, lb)
            k = int(np.argmin(lb))
            if lb[k] < best:
                best, pair = float(lb[k]), (int(self.pi[off][k]), int(self.pj[off][k]))
        return best, pair

    def min_clearance(self, delta_u: np.ndarray) -> float:
        q = self.f._q
        kv = self.kv
        best = np.inf
        if self.body_centres.shape[1] and kv.size:
            best = safety_rows.body_clearance(self.pc, self.now, q, delta_u, kv, self.body_centres, self.body_raw,
                                              self.body_sign, self.body_now)  # fmt: skip
        if self.fence_h is not None:
            proj, off, nrm_e, kv2 = self.fence_h
            best = min(best, safety_rows.fence_clearance(proj, off, nrm_e, kv2, self.now, q, delta_u))
        return best


def _closest(pc: np.ndarray, known: np.ndarray) -> tuple[float, tuple[int, int] | None]:
    idx = np.flatnonzero(known)
    if idx.size < 2:
        return float("inf"), None
    p = pc[:, idx]
    ii, jj = np.triu_indices(idx.size, 1)
    dist = np.abs(p[:, ii] - p[:, jj]).min(axis=0)
    k = int(np.argmin(dist))
    return float(dist[k]), (int(idx[ii[k]]), int(idx[jj[k]]))


def predicted_closest_approach(
    model: VehicleModel,
    dt_s: float,
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    *,
    brake_gain_per_s: float = 1.3,
    horizon_s: float = 3.0,
    cmd_ne_mps: np.ndarray | None = None,
) -> tuple[float, tuple[int, int] | None]:
    """Smallest pair distance (m) and the pair if every vehicle brakes now (the filter's backup), from measured
    positions / velocities (n, 2) alone (steady cruise assumed; ``cmd_ne_mps``: commands in flight, default the
    velocity). NaN rows are skipped. For a separation failsafe that acts before a breach."""
    d = model.discrete(dt_s)
    pos = np.asarray(pos_ne_m, dtype=float).reshape(-1, 2)
    vel = np.asarray(vel_ne_mps, dtype=float).reshape(-1, 2)
    known = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
    if known.sum() < 2:
        return float("inf"), None
    z = d.state(np.nan_to_num(pos), np.nan_to_num(vel), None if cmd_ne_mps is None else np.nan_to_num(cmd_ne_mps))
    steps = int(np.ceil(horizon_s / dt_s))
    k = d.brake_gain(brake_gain_per_s)
    acl = d.a - np.outer(d.b, k)
    flat = z.reshape(d.nx, -1)
    rows = [flat[POS]]
    for _ in range(steps):
        flat = acl @ flat
        rows.append(flat[POS])
    rows.append(d.rest_row(k) @ z.reshape(d.nx, -1))
    pc = np.ascontiguousarray(np.array(rows)).view(np.complex128)
    return _closest(pc, known)


_ = (INT, ACC)  # state rows re-exported for readers of this module's docstring
