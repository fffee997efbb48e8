"""The live formation law for velocity-controlled, lagged vehicles (PX4 in offboard velocity mode).

The paper's law (``control.py``, eqs. 13-16) commands accelerations of double integrators. A PX4 multicopter in
offboard takes *velocity* setpoints and follows them through its own velocity PID with a lag and a slow tail
(``vehicle_model``), so the live law works at the velocity level, keeping the paper's structure. All arrays are in
the common horizontal frame (north, east), metres and seconds; ``n`` vehicles.

Per vehicle i, with slot p*_i (the affine image of the nominal), slot velocity v*_i and acceleration a*_i:

- **Feed-forward (model inversion).** With PX4's velocity loop (gains Kp, Ki, Kd, drag c) the vehicle's velocity
  is ``V = G(s) U``, ``G = (Kp s + Ki) / ((1 + Kd) s^2 + (c + Kp) s + Ki)`` (attitude lag and dead time aside), so
  the command that makes it fly v* exactly is ``U = V* + H(s) A*``, ``H = ((1 + Kd) s + c) / (Kp s + Ki)``:
  ``u_ff = v* + (t_a + L) a* + z``, ``t_a = (1 + Kd)/Kp``, L the dead time + link latency (a first-order
  preview), and z a first-order filter of a* (``z' = -(Ki/Kp) z + (c - t_a Ki)/Kp a*``): the drag compensation
  that PX4's slow integrator has not built up yet (the "slow tail"). It is zero at rest and in steady flight.
- **Feedback on positions** (measured, common frame), PI: leaders on their own slot error, ``e_i = p*_i - p_i``
  (Zhao's single-integrator affine maneuver law, IEEE TAC 2018, with the leaders on the planned path); followers
  on the stress-weighted consensus of slot errors, ``e_i = -(Omega x_hat)_i / Omega_ii`` with ``x_hat = p - p*``
  (no goal attraction: only relative errors enter, and for affine slots ``Omega p* = 0``, so this is
  ``-(Omega p)_i / Omega_ii``, eq. 4 normalised), each position compared with the slot of the time it was
  measured (telemetry latency). ``u_fb = k (e + T_d e_v + w_i integral(e))`` with ``e_v`` the same combination of
  velocity errors (measured velocity vs slot velocity). The velocity term closes a loop around PX4's velocity loop
  (``G / (1 + k T_d G)``): it speeds up PX4's slow tail by feedback, so the law does not rest on the
  feed-forward's model alone (a vehicle 60 % slower than the model keeps ~50 deg of margin). The integral
  (anti-windup: frozen while the command saturates, clamped to ``integral_limit_mps``) removes the slowly varying
  estimate bias of PX4's velocity (0.1-0.3 m/s) and model errors.
- **Drift compensation.** PX4 flies its *estimated* velocity: the vehicle really moves at ``v_ekf + d``, where
  d, the EKF velocity's error, varies slowly (0.13-0.29 m/s RMS over seconds in the SITL data) and PX4 cannot see
  it. The station can: the EKF position is held to GPS, so its rate shows the true velocity at low frequencies,
  and ``VelocityBlend.drift_ne_mps`` (the blended velocity minus the EKF velocity: a first-order filter at
  ``BLEND_RAD_S`` of EKF position rate minus EKF velocity) estimates d. Replayed through the blend, PX4's SITL
  recording (steps.csv) gives an estimate that correlates 0.95-0.96 with SIH's true ``v - v_ekf``
  (``tests/core/test_velocity_law.py``). The law compensates it like a reference: the EKF velocity PX4 is asked
  to fly is ``v* - d``, so the feed-forward inverts PX4's response for ``v* - d`` and ``a* - d'``, with d' the
  drift's rate filtered at the design crossover (beyond it PX4's lag leaves nothing to compensate, only noise to
  amplify), and d clamped at ``drift_limit_mps`` (0.5 m/s, ~2x the data's largest RMS: an EKF reset or a GPS
  jump is not chased). d does not depend on the commands (PX4's position and velocity estimates respond to them
  alike), so the compensation does not change the loop or its margins. Against the emulator's model of those
  errors (``bench/error_budget.py``, the demo, 8 seeds) it took the settled error p95 by truth from 0.75 to 0.57
  m moving (median) and from 0.70 to 0.52 m hovering, and the station's own hover error from 0.42 to 0.30 m; the
  position-estimate error alone leaves a floor of 0.52 m.
- **Avoidance**: the APF repulsion, rotational force and vehicle separation of ``apf`` (forces per unit mass) enter
  as velocities ``F / (m c_d)`` -- the overdamped limit of eq. (13) with the paper's velocity gain ``kv`` as the
  damping c_d. The hard guarantee is not theirs: the predictive safety filter (``safety``) has the last word.

Gains (``design_gains``): the position loop of one vehicle is ``C(s) G(s) e^{-sT} / s`` with
``C = k (1 + T_d s)(1 + w_i/s)``, T_d = 0.5 s, and T the loop delay (link latency both ways, in G, + half a
tick). ``k`` is chosen for a phase margin (default 55 deg) at the crossover w_c computed from the model's frequency
response, with ``w_i = w_c / 5``; the followers' modes are
the eigenvalues lambda of ``D_f^{-1} Omega_ff`` (positive: Omega_ff is positive definite when the leaders affinely
span the plane), so their gain is ``k / lambda_max`` and every mode keeps at least the design margin (slower modes
have more margin). For PX4 SIH's figures and 50 ms latency each way this gives k ~ 1.8 1/s and a crossover near
2 rad/s; T_d = 0.5 s (not more) keeps the loop around PX4's velocity loop stable for vehicles up to 4x faster than
the model (a fast PX4 with the link delay would ring under a larger ``k T_d``), and vehicles twice as slow track.

Velocity feedback uses ``VelocityBlend``: PX4's EKF velocity carries a slowly varying error of 0.15-0.3 m/s (SITL
data), which PX4 itself regulates away, so the true vehicle drifts by it; the EKF position is held to GPS, so its
rate of change shows the true drift at low frequencies. The blend is a complementary filter: the position's rate
below ``BLEND_RAD_S``, the EKF velocity above.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from groundstation.core.apf import (
    Obstacles,
    as_complex,
    obstacle_weights_c,
    repulsion,
    rotational_force,
    separation_force,
)
from groundstation.core.control import ControlParams, clamp_norm
from groundstation.core.formation import Formation
from groundstation.errors import FormationError

FrequencyResponse = Callable[[np.ndarray], np.ndarray]  # w (rad/s) -> complex velocity response G(jw)


@dataclass(frozen=True)
class VelocityGains:
    """Gains of the velocity-level law (derived from the vehicle model by ``design_gains``)."""

    k_pos_per_s: float  # position error -> velocity, leaders (1/s)
    derivative_s: float  # velocity error weight T_d: u_fb = k (e + T_d e_v + w_i integral(e)) (s)
    w_int_per_s: float  # integral corner: u_fb = k (e + w_i integral(e)) (1/s)
    integral_limit_mps: float  # |k w_i integral(e)| never exceeds this (m/s)
    drift_limit_mps: float  # the EKF velocity drift compensated is clamped to this norm (m/s)
    ff_accel_s: float  # reference acceleration feed-forward t_a + L (s)
    tail_rate_per_s: float  # Ki / Kp: decay rate of the drag-compensation filter z (1/s)
    tail_gain_s: float  # (c - t_a Ki) / Kp: input gain of z (dimensionless per 1/s: z' = ... + gain a*)
    telemetry_delay_s: float  # age of a measured position when it arrives: compared with the slot of that time (s)
    crossover_rad_s: float  # the design crossover (for the docs, logs and tests)
    phase_margin_deg: float  # the design phase margin


def design_gains(
    response: FrequencyResponse,
    *,
    vel_p_acc: float,
    vel_i_acc: float,
    vel_d_acc: float,
    drag_per_s: float,
    preview_s: float,
    loop_delay_s: float,
    telemetry_delay_s: float = 0.0,
    phase_margin_deg: float = 55.0,
    derivative_s: float = 0.5,
    integral_limit_mps: float = 1.0,
    drift_limit_mps: float = 0.5,
) -> VelocityGains:
    """Position-loop gains for a vehicle whose velocity response is ``response`` (see the module docstring).

    ``vel_*_acc``, ``drag_per_s``: the model's PID gains and drag (feed-forward inversion); ``preview_s``: dead
    time + latency added to the acceleration feed-forward; ``loop_delay_s``: the delay inside the position loop
    beyond what ``response`` includes; ``telemetry_delay_s``: how old a position is when it arrives.
    """
    if not 10.0 <= phase_margin_deg <= 80.0:
        raise FormationError(f"phase margin must be within 10..80 degrees, got {phase_margin_deg}")
    w = np.geomspace(0.01, 20.0, 4000)
    ratio = 0.2  # w_i = ratio * w_c
    g = response(w)
    # open loop without k: (1 + w_i / jw)(1 + jw T_d) G e^{-jwT} / jw, with w_i tied to the candidate crossover
    loop = (1.0 + ratio / 1j) * (1.0 + 1j * w * derivative_s) * g * np.exp(-1j * w * loop_delay_s) / (1j * w)
    phase_deg = np.degrees(np.unwrap(np.angle(loop)))
    target = -180.0 + phase_margin_deg
    below = np.flatnonzero(phase_deg <= target)
    if below.size == 0 or below[0] == 0:
        raise FormationError("the vehicle model leaves no crossover with the requested phase margin")
    i = below[0]
    w_c = float(np.interp(target, [phase_deg[i], phase_deg[i - 1]], [w[i], w[i - 1]]))
    mag = float(np.abs(np.interp(w_c, w, np.abs(loop))))
    t_a = (1.0 + vel_d_acc) / vel_p_acc
    return VelocityGains(
        k_pos_per_s=1.0 / mag,
        derivative_s=derivative_s,
        w_int_per_s=ratio * w_c,
        integral_limit_mps=integral_limit_mps,
        drift_limit_mps=drift_limit_mps,
        ff_accel_s=t_a + preview_s,
        tail_rate_per_s=vel_i_acc / vel_p_acc,
        tail_gain_s=(drag_per_s - t_a * vel_i_acc) / vel_p_acc,
        telemetry_delay_s=telemetry_delay_s,
        crossover_rad_s=w_c,
        phase_margin_deg=phase_margin_deg,
    )


def feedback_matrix(formation: Formation) -> tuple[np.ndarray, float]:
    """((n, n) G, lambda_max): the error is ``e = -G x_hat``; leader rows are unit rows, follower rows the stress
    rows divided by their diagonal. lambda_max is the largest eigenvalue of ``D_f^{-1} Omega_ff`` (1 with no
    followers)."""
    n, lead = formation.n, formation.leader_mask
    omega = formation.stress
    g = np.where(lead[:, None], np.eye(n), omega / np.where(lead, 1.0, np.diag(omega))[:, None])
    follow = ~lead
    if not follow.any():
        return g, 1.0
    block = g[np.ix_(follow, follow)]
    lam = float(np.max(np.linalg.eigvals(block).real))
    if not lam > 0:
        raise FormationError("the followers' stress block is not positive definite (leaders do not span)")
    return g, lam


BLEND_RAD_S = 1.0  # crossover of the complementary velocity (position rate below, EKF velocity above), rad/s


class VelocityBlend:
    """Complementary velocity estimate per vehicle from the measured positions and velocities (n, 2), common NE
    frame: ``v <- v + (v_meas - v_meas_prev) + w dt (dp/dt - v)``; NaN rows restart their filter."""

    def __init__(self, n: int, rate_rad_s: float = BLEND_RAD_S) -> None:
        self._rate = rate_rad_s
        self._v = np.full((n, 2), np.nan)
        self._p = np.full((n, 2), np.nan)
        self._vm = np.full((n, 2), np.nan)

    def update(self, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray, dt_s: float) -> np.ndarray:
        """(n, 2) blended velocity (m/s) after this tick's measurements (NaN where unknown)."""
        fresh = ~np.isfinite(self._v).all(axis=1, keepdims=True)
        rate = (pos_ne_m - self._p) / dt_s if dt_s > 0 else np.zeros_like(pos_ne_m)
        blended = self._v + (vel_ne_mps - self._vm) + min(self._rate * dt_s, 1.0) * (rate - self._v)
        self._v = np.where(fresh | ~np.isfinite(blended), vel_ne_mps, blended)
        self._p, self._vm = pos_ne_m.copy(), vel_ne_mps.copy()
        return self._v.copy()

    @property
    def drift_ne_mps(self) -> np.ndarray:
        """(n, 2) the blended velocity minus the last measured (EKF) velocity, m/s: the estimate of how fast the
        vehicle moves beyond what its EKF says (0 where unknown)."""
        drift = self._v - self._vm
        return np.where(np.isfinite(drift), drift, 0.0)


class VelocityLaw:
    """The law for one (formation, obstacles, params, gains); holds the integral and feed-forward states.

    ``step`` is called once per control tick. ``reset`` clears the states (formation start)."""

    def __init__(self, formation: Formation, obstacles: Obstacles, params: ControlParams,
                 gains: VelocityGains) -> None:  # fmt: skip
        self.formation, self.obstacles, self.params, self.gains = formation, obstacles, params, gains
        g, lam = feedback_matrix(formation)
        lead = formation.leader_mask
        self._k = np.where(lead, gains.k_pos_per_s, gains.k_pos_per_s / max(lam, 1.0))[:, None]  # (n, 1)
        self._g = g
        self._v_max = np.where(lead, params.leader_speed_mps, params.v_max_mps)
        self._avoid_per_force = 1.0 / (params.mass_kg * params.kv)  # (m/s) per (m/s^2)
        self.n = formation.n
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros((self.n, 2))  # integral of e (m s)
        self._tail = np.zeros((self.n, 2))  # drag-compensation filter z (m/s)
        self._drift = np.zeros((self.n, 2))  # last compensated EKF velocity drift d (m/s)
        self._drift_rate = np.zeros((self.n, 2))  # its rate, filtered at the crossover (m/s^2)

    def carry_from(self, other: VelocityLaw) -> None:
        """Keep the integral, feed-forward and drift states across a change of formation (same vehicles)."""
        if other.n == self.n:
            self._integral, self._tail = other._integral.copy(), other._tail.copy()
            self._drift, self._drift_rate = other._drift.copy(), other._drift_rate.copy()

    def error_m(self, pos_ne_m: np.ndarray, slots_ne_m: np.ndarray) -> np.ndarray:
        """(n, 2) the law's error e (leaders: slot error, followers: stress-weighted consensus), metres."""
        return -(self._g @ (pos_ne_m - slots_ne_m))

    def avoidance_mps(self, pos_ne_m: np.ndarray, slots_ne_m: np.ndarray) -> np.ndarray:
        """(n, 2) velocity from repulsion + rotational force + separation (zero when nothing is near)."""
        p = self.params
        force = np.zeros_like(pos_ne_m)
        if len(self.obstacles) and self._obstacle_near(pos_ne_m):
            force += repulsion(pos_ne_m, self.obstacles, p.beta1)
            force += rotational_force(pos_ne_m, slots_ne_m, self.obstacles, p.beta1, p.zeta1, p.eta1,
                                      p.rotation_rule)  # fmt: skip
        if p.separation_enabled and self.n >= 2:
            force += separation_force(pos_ne_m, p.separation_min_m, p.separation_influence_m, p.separation_gain)
        return force * self._avoid_per_force

    def _obstacle_near(self, pos_ne_m: np.ndarray) -> bool:
        """Whether a repulsion can be nonzero: some vehicle inside an obstacle's influence radius (a nonzero band
        weight) or a non-finite position. Otherwise both obstacle forces are exactly zero."""
        _d, _dist, weights = obstacle_weights_c(as_complex(pos_ne_m), self.obstacles)
        return bool(weights.any()) or not bool(np.isfinite(pos_ne_m).all())

    def step(self, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray, slots_ne_m: np.ndarray,
             slot_vel_ne_mps: np.ndarray, slot_acc_ne_mps2: np.ndarray, dt_s: float,
             drift_ne_mps: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """(n, 2) velocity commands (m/s) from measured positions and velocities (a NaN velocity row: no
        velocity feedback for it), the slots' position/velocity/acceleration and the EKF velocity drift to
        compensate (``VelocityBlend.drift_ne_mps``; None: none) (all (n, 2), common NE frame); advances the
        integral, feed-forward and drift states by ``dt_s``."""
        gains = self.gains
        delay = gains.telemetry_delay_s
        # a measurement is ``telemetry_delay_s`` old: compare it with the slot of that time
        e = self.error_m(pos_ne_m, slots_ne_m - delay * slot_vel_ne_mps)
        slot_vel_then = slot_vel_ne_mps - delay * slot_acc_ne_mps2
        e_v = -(self._g @ (np.where(np.isfinite(vel_ne_mps), vel_ne_mps, slot_vel_then) - slot_vel_then))
        # the EKF velocity PX4 is asked to fly: v* - d, with its rate a* - d' (d' filtered at the crossover)
        drift = (np.zeros_like(self._drift) if drift_ne_mps is None
                 else clamp_norm(drift_ne_mps, gains.drift_limit_mps))  # fmt: skip
        if dt_s > 0:
            blend = min(gains.crossover_rad_s * dt_s, 1.0)
            self._drift_rate += blend * ((drift - self._drift) / dt_s - self._drift_rate)
        self._drift = drift
        vel_ref, acc_ref = slot_vel_ne_mps - drift, slot_acc_ne_mps2 - self._drift_rate
        self._tail += dt_s * (gains.tail_gain_s * acc_ref - gains.tail_rate_per_s * self._tail)
        ff = vel_ref + gains.ff_accel_s * acc_ref + self._tail
        integral_mps = self._k * gains.w_int_per_s * self._integral
        raw = ff + self._k * (e + gains.derivative_s * e_v) + integral_mps + self.avoidance_mps(pos_ne_m, slots_ne_m)
        cmd = clamp_norm(raw, self._v_max)
        # anti-windup: integrate only where the command is not saturated, then clamp the integral's velocity
        free = (np.einsum("nk,nk->n", raw, raw) <= self._v_max**2)[:, None]
        self._integral += np.where(free, e * dt_s, 0.0)
        limit = gains.integral_limit_mps / (self._k * gains.w_int_per_s)  # (n, 1) metres-seconds
        self._integral = clamp_norm(self._integral, limit[:, 0])
        return cmd
