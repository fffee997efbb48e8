"""The station's linear model of a PX4 quadcopter's horizontal velocity response to offboard velocity setpoints.

Structure (PX4's velocity controller on an airframe with linear drag; ``tests/data/px4_sitl/fit.json``,
``model_suggestion``), per horizontal axis, same for north and east:

    r(t)   = u(t - latency_s - dead_time_s)           setpoint seen by the controller (u: the station's command)
    e      = r - v
    a_cmd  = Kp e + I - Kd dv/dt                      Kp, Ki, Kd = vel_p_acc, vel_i_acc, vel_d_acc
    dI/dt  = Ki e                                     (frozen while the acceleration is clamped: anti-windup)
    da/dt  = (a_cmd - a) / attitude_lag_s             attitude loop
    dv/dt  = a - drag_per_s v,   dp/dt = v

``|a_cmd|`` (norm over north/east) is clamped to ``max_accel_mps2`` (tilt limit). The linear model ignores the
clamp; ``step_px4`` simulates it. Units: metres, seconds, m/s, m/s^2; frame: common NED, horizontal (north, east).

``latency_s`` is the link's round trip as the station sees it: command uplink plus telemetry downlink. Lumping
the downlink on the input side is exact for a linear system: a measurement that arrives ``L_down`` late is the
state of a model whose input is delayed by ``L_down`` more, so the station predicts "the vehicle as it will be
reported" and all delays add into one input delay ``delay_s = latency_s + dead_time_s``.

Discrete form for a tick ``dt`` (commands held for a tick, ZOH): with ``delay_s = m dt + f`` (0 <= f < dt), per
axis the state is ``z = [p, v, I, a, u[j-1], ..., u[j-m-1]]`` (``4 + m + 1`` entries: the commands still in
flight), and ``z[j+1] = A z[j] + B u[j]`` exactly between ticks. Batches are arrays ``(nx, n, 2)``: state index
first, then vehicle, then axis (north, east); one model for the whole batch (per-vehicle parameters would need one
matrix per vehicle). ``Z[POS]`` and ``Z[VEL]`` are then plain (n, 2) arrays.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from groundstation.errors import FormationError

__all__ = [
    "ACC",
    "INT",
    "POS",
    "VEL",
    "DiscreteModel",
    "PX4State",
    "VehicleModel",
    "step_px4",
]

POS, VEL, INT, ACC = 0, 1, 2, 3  # state rows; the command buffer follows (BUF0 = 4: the last command sent)
BUF0 = 4


@dataclass(frozen=True)
class VehicleModel:
    """PX4 velocity-loop parameters; defaults: PX4 SIH quadx with stock gains (``fit.json``, pid_drag fit)."""

    vel_p_acc: float = 1.8  # MPC_XY_VEL_P_ACC, (m/s^2) per (m/s)
    vel_i_acc: float = 0.4  # MPC_XY_VEL_I_ACC, (m/s^2) per m (integral of the velocity error)
    vel_d_acc: float = 0.2  # MPC_XY_VEL_D_ACC, (m/s^2) per (m/s^2), i.e. seconds
    dead_time_s: float = 0.045  # PX4's own setpoint-to-controller delay
    attitude_lag_s: float = 0.2028  # first-order lag from commanded to achieved acceleration
    drag_per_s: float = 0.9291  # linear drag, 1/s (SIH_KDV / SIH_MASS = 1.0; fitted 0.93)
    max_accel_mps2: float = 9.325  # horizontal acceleration clamp (tilt limit MPC_TILTMAX_AIR 45 deg)
    latency_s: float = 0.0  # link round trip (command uplink + telemetry downlink) seen by the station

    def __post_init__(self) -> None:
        for name in ("vel_p_acc", "attitude_lag_s", "drag_per_s", "max_accel_mps2"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise FormationError(f"vehicle model {name} must be a positive number, got {getattr(self, name)}")
        for name in ("vel_i_acc", "vel_d_acc", "dead_time_s", "latency_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise FormationError(f"vehicle model {name} must be a number >= 0, got {getattr(self, name)}")

    @property
    def delay_s(self) -> float:
        """Total input delay: link round trip + PX4 dead time (s)."""
        return self.latency_s + self.dead_time_s

    def replace(self, **changes: float) -> VehicleModel:
        """A copy with ``changes`` (e.g. ``latency_s=0.3``)."""
        return dataclasses.replace(self, **changes)

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """(A (4, 4), B (4,)) of one axis without the delay: states [p, v, I, a], input the setpoint r."""
        kp, ki, kd = self.vel_p_acc, self.vel_i_acc, self.vel_d_acc
        tau, c = self.attitude_lag_s, self.drag_per_s
        a = np.array(
            [
                [0.0, 1.0, 0.0, 0.0],
                [0.0, -c, 0.0, 1.0],
                [0.0, -ki, 0.0, 0.0],
                [0.0, (-kp + kd * c) / tau, 1.0 / tau, -(1.0 + kd) / tau],
            ]
        )
        b = np.array([0.0, 0.0, ki, kp / tau])
        return a, b

    def discrete(self, dt_s: float) -> DiscreteModel:
        """The exact discrete-time form for a tick ``dt_s`` (cached per model and tick)."""
        return _discrete(self, float(dt_s))

    def frequency_response(self, w_rad_s: np.ndarray | float, output: str = "velocity") -> np.ndarray:
        """Complex G(jw) from the station's velocity command to the velocity (``output="velocity"``, m/s per m/s)
        or position (``"position"``, m per m/s), linear model, delay ``delay_s`` included:

            G_v(s) = e^(-s delay) (Kp s + Ki) / (s (tau s + 1)(s + c) + Kd s^2 + Kp s + Ki),   G_p = G_v / s
        """
        s = 1j * np.asarray(w_rad_s, dtype=float)
        kp, ki, kd = self.vel_p_acc, self.vel_i_acc, self.vel_d_acc
        tau, c = self.attitude_lag_s, self.drag_per_s
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.exp(-s * self.delay_s) * (kp * s + ki) / (s * (tau * s + 1) * (s + c) + kd * s * s + kp * s + ki)
            if output == "velocity":
                return g
            if output == "position":
                return g / s
        raise FormationError(f"unknown output {output!r} (expected 'velocity' or 'position')")

    def position_loop_margins(self, gain_per_s: float) -> tuple[float, float]:
        """(crossover rad/s, phase margin deg) of an outer position loop ``u = gain_per_s * (p_ref - p)`` around
        this vehicle (loop gain ``gain * G_v / s``), found on a dense log grid (0.01-100 rad/s)."""
        w = np.logspace(-2, 2, 4001)
        loop = gain_per_s * self.frequency_response(w, "position")
        k = int(np.argmax(np.abs(loop) < 1.0))
        if np.abs(loop[k]) >= 1.0:
            return float("nan"), float("nan")
        phase = np.unwrap(np.angle(loop))
        return float(w[k]), float(180.0 + np.degrees(phase[k]))

    def step_response(self, t_s: np.ndarray) -> np.ndarray:
        """Velocity (m/s) at times ``t_s`` after a 1 m/s step command from hover (linear, delay included)."""
        a, b = self.continuous()
        t = np.asarray(t_s, dtype=float) - self.delay_s
        out = np.zeros_like(t)
        # x(t) = A^-1 (e^{At} - I) B for the sub-system [v, I, a] (A invertible there)
        a3, b3 = a[1:, 1:], b[1:]
        for k, tk in np.ndenumerate(t):
            if tk > 0:
                out[k] = (np.linalg.solve(a3, (scipy.linalg.expm(a3 * tk) - np.eye(3)) @ b3))[0]
        return out

    def figures(self, dt_s: float = 0.01, brake_gain_per_s: float = 1.3) -> dict[str, float]:
        """Effective figures (linear model): step-from-hover times to 10/50/90 % (s, command time to fraction),
        velocity 1 s and 8 s after a step (fraction), residual velocity 2 s and 10 s after a return to zero from
        a long cruise (fraction of the cruise speed), stopping distance per m/s of cruise speed (delay included)
        with a zero command and with the ``DiscreteModel.brake_gain`` active brake, and the time that brake
        needs to bring a cruise to within 1 % of its final position."""
        t = np.arange(0.0, 30.0, dt_s)
        d = self.discrete(dt_s)
        z = d.state(np.zeros((1, 2)), np.zeros((1, 2)))
        v = np.empty(t.size)
        for k in range(t.size):
            v[k] = z[VEL, 0, 0]
            z = d.step(z, np.array([[1.0, 0.0]]))

        def first(frac: float) -> float:
            hit = np.flatnonzero(v >= frac)
            return float(t[hit[0]]) if hit.size else float("nan")

        out = {
            "t10_s": first(0.1),
            "t50_s": first(0.5),
            "t90_s": first(0.9),
            "step_fraction_1s": float(v[round(1.0 / dt_s)]),
            "step_fraction_8s": float(v[round(8.0 / dt_s)]),
        }
        cruise = d.state(np.zeros((1, 2)), np.array([[1.0, 0.0]]), cruise=True)
        z = cruise
        pos = np.empty(t.size)
        vz = np.empty(t.size)
        for k in range(t.size):
            pos[k], vz[k] = z[POS, 0, 0], z[VEL, 0, 0]
            z = d.step(z, np.zeros((1, 2)))
        k_cmd = round(self.delay_s / dt_s)
        out["residual_2s_after_zero"] = float(vz[min(k_cmd + round(2.0 / dt_s), t.size - 1)])
        out["residual_10s_after_zero"] = float(vz[min(k_cmd + round(10.0 / dt_s), t.size - 1)])
        out["stop_zero_cmd_m_per_mps"] = float(d.rest_row() @ cruise[:, 0, 0])
        brake = d.brake_gain(brake_gain_per_s)
        acl = d.a - np.outer(d.b, brake)
        z = cruise[:, 0, 0]
        final = float(d.rest_row(brake) @ z)
        settle = float("nan")
        for k in range(t.size):
            if abs(z[POS] - final) < 0.01 * max(abs(final), 1e-9) and not np.isfinite(settle):
                settle = float(t[k])
            z = acl @ z
        out["stop_brake_m_per_mps"] = final
        out["brake_settle_1pct_s"] = settle
        return out


@dataclass(frozen=True, eq=False)
class DiscreteModel:
    """Exact discrete form of a ``VehicleModel`` for tick ``dt_s``: ``z[j+1] = a @ z[j] + b * u[j]`` per axis.

    ``nx = 4 + m + 1`` with ``m = floor(delay / dt)``: rows POS, VEL, INT, ACC, then the commands sent at
    ticks j-1 ... j-m-1 (``BUF0`` = 4 is the last one sent). ``frac_s`` = delay - m dt.
    """

    model: VehicleModel
    dt_s: float
    m: int
    frac_s: float
    a: np.ndarray  # (nx, nx)
    b: np.ndarray  # (nx,)
    phys_a: np.ndarray  # (4, 4) transition of [p, v, I, a] over one tick
    to_actuation: np.ndarray  # (4, nx): [p, v, I, a] when the command sent now starts to act

    @property
    def nx(self) -> int:
        return self.a.shape[0]

    def state(
        self,
        pos_ne_m: np.ndarray,
        vel_ne_mps: np.ndarray,
        cmd_ne_mps: np.ndarray | None = None,
        cruise: bool = True,
    ) -> np.ndarray:
        """(nx, n, 2) state of n vehicles at positions / velocities (n, 2). ``cruise``: steady flight at that
        velocity (I = a = drag * v, commands in flight = ``cmd_ne_mps`` or the velocity), else I = a = 0."""
        pos = np.asarray(pos_ne_m, dtype=float).reshape(-1, 2)
        vel = np.asarray(vel_ne_mps, dtype=float).reshape(-1, 2)
        z = np.zeros((self.nx, pos.shape[0], 2))
        z[POS], z[VEL] = pos, vel
        if cruise:
            z[INT] = z[ACC] = self.model.drag_per_s * vel
        z[BUF0:] = vel if cmd_ne_mps is None else np.asarray(cmd_ne_mps, dtype=float).reshape(-1, 2)
        return z

    def step(self, z: np.ndarray, u_ne_mps: np.ndarray) -> np.ndarray:
        """(nx, n, 2) state one tick later, commands ``u_ne_mps`` (n, 2) sent now (linear, no clamp)."""
        nx = self.nx
        flat = self.a @ z.reshape(nx, -1) + self.b[:, None] * np.asarray(u_ne_mps, dtype=float).reshape(1, -1)
        return flat.reshape(z.shape)

    def hold_rows(self, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Affine prediction for a command held for ``steps`` ticks: ``p[k] = Fp[k] @ z + gp[k] u`` and
        ``v[k] = Fv[k] @ z + gv[k] u`` at ticks k = 1..steps (per axis; (steps, nx) and (steps,))."""
        return _hold_rows(self, int(steps), None)

    def brake_rows(self, steps: int, gain_per_s: float = 1.3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Like ``hold_rows`` for ``u`` sent now for one tick, then the active brake (``brake_gain``) from the
        next tick on: the filter's backup plan. Affine in u."""
        return _hold_rows(self, int(steps), float(gain_per_s))

    def predict(self, z: np.ndarray, u_ne_mps: np.ndarray, steps: int, brake_gain_per_s: float | None = None):
        """(positions, velocities), each (steps, n, 2), at ticks 1..steps: command ``u_ne_mps`` (n, 2) held
        (``brake_gain_per_s`` None) or sent for one tick and then the active brake."""
        fp, gp, fv, gv = _hold_rows(self, int(steps), brake_gain_per_s)
        flat = z.reshape(self.nx, -1)
        u = np.asarray(u_ne_mps, dtype=float).reshape(1, -1)
        pos = fp @ flat + gp[:, None] * u
        vel = fv @ flat + gv[:, None] * u
        return pos.reshape((steps,) + z.shape[1:]), vel.reshape((steps,) + z.shape[1:])

    def brake_gain(self, gain_per_s: float = 1.3) -> np.ndarray:
        """(nx,) row K of the active brake ``u = -K @ z``: the command that, when it acts (``delay_s`` later, on
        the state predicted for then), makes PX4's acceleration command ``-gain_per_s * v``. It cancels PX4's
        integrator and D term:

            u = v* + (-gain v* - I* + Kd (a* - c v*)) / Kp       (* = predicted at actuation)

        Velocity then decays with ``tau s^2 + (1 + tau c) s + c + gain`` (no 5-10 s integrator creep: a zero
        command stops the PX4 SIH model in ~1.9 m per m/s, this brake with gain 1.3 in ~0.9 m per m/s at a
        0.3 s latency), and the acceleration command peaks at ``gain * speed`` (1.3 1/s: 6.5 m/s^2 at 5 m/s,
        inside the 9.3 m/s^2 clamp)."""
        return _brake_gain(self, float(gain_per_s))

    def rest_row(self, brake: np.ndarray | None = None) -> np.ndarray:
        """(nx,) row: final position (m) reached from a state with zero commands from now on (``brake`` None) or
        with the brake ``u = -brake @ z``."""
        k = np.zeros(self.nx) if brake is None else brake
        acl = self.a - np.outer(self.b, k)
        return np.linalg.matrix_power(acl, 1 << 15)[POS]

    def acmd_rows(self) -> tuple[np.ndarray, float]:
        """(row (nx,), coefficient of u[j]): PX4's acceleration command at the start of the tick."""
        kp, kd, c = self.model.vel_p_acc, self.model.vel_d_acc, self.model.drag_per_s
        row = np.zeros(self.nx)
        row[VEL], row[INT], row[ACC] = -kp + kd * c, 1.0, -kd
        if self.frac_s > 0 or self.m >= 1:
            row[BUF0 + (self.m if self.frac_s > 0 else self.m - 1)] += kp
            return row, 0.0
        return row, kp


@lru_cache(maxsize=32)
def _discrete(model: VehicleModel, dt: float) -> DiscreteModel:
    if not (np.isfinite(dt) and dt > 0):
        raise FormationError(f"tick must be a positive number of seconds, got {dt}")
    a4, b4 = model.continuous()
    delay = model.delay_s
    m = int(np.floor(delay / dt + 1e-9))
    f = max(delay - m * dt, 0.0)
    if f < 1e-9 * dt:
        f = 0.0

    def integ(t: float) -> tuple[np.ndarray, np.ndarray]:
        big = np.zeros((5, 5))
        big[:4, :4], big[:4, 4] = a4 * t, b4 * t
        e = scipy.linalg.expm(big)
        return e[:4, :4], e[:4, 4]

    phi, _ = integ(dt)
    e0, g0 = integ(dt - f)  # the setpoint u[j-m] acts over the last dt - f of the tick
    ef, gf = integ(f)  # u[j-m-1] over the first f
    nx = BUF0 + m + 1
    a = np.zeros((nx, nx))
    b = np.zeros(nx)
    a[:4, :4] = phi
    a[:4, BUF0 + m] += e0 @ gf
    if m >= 1:
        a[:4, BUF0 + m - 1] += g0
    else:
        b[:4] += g0
    b[BUF0] = 1.0
    for i in range(1, m + 1):
        a[BUF0 + i, BUF0 + i - 1] = 1.0
    # state when u[j] starts to act (t_j + delay): m ticks of inputs already in flight, then f under u[j-1]
    prop = np.linalg.matrix_power(a, m)[:4]
    act = ef @ prop
    act[:, BUF0] += gf
    return DiscreteModel(model, dt, m, f, a, b, phi, act)


@lru_cache(maxsize=32)
def _brake_gain(d: DiscreteModel, gain: float) -> np.ndarray:
    kp, kd, c = d.model.vel_p_acc, d.model.vel_d_acc, d.model.drag_per_s
    x = d.to_actuation
    row = x[VEL] + (-gain * x[VEL] - x[INT] + kd * (x[ACC] - c * x[VEL])) / kp
    return -row


def _hold_rows(d: DiscreteModel, steps: int, brake: float | None):
    nx = d.nx
    k = np.zeros(nx) if brake is None else _brake_gain(d, brake)
    acl = d.a - np.outer(d.b, k)
    fp, gp = np.empty((steps, nx)), np.empty(steps)
    fv, gv = np.empty((steps, nx)), np.empty(steps)
    f_mat = d.a.copy()  # after the first tick: z1 = a z + b u
    g_vec = d.b.copy()
    for i in range(steps):
        fp[i], gp[i] = f_mat[POS], g_vec[POS]
        fv[i], gv[i] = f_mat[VEL], g_vec[VEL]
        if brake is None:
            f_mat, g_vec = d.a @ f_mat, d.a @ g_vec + d.b
        else:
            f_mat, g_vec = acl @ f_mat, acl @ g_vec
    return fp, gp, fv, gv


# -- nonlinear simulation (the clamp and the anti-windup): the "truth" for tests, the emulator's reference --------


@dataclass
class PX4State:
    """Mutable state of n simulated vehicles (n, 2) each: position m, velocity m/s, integrator and lagged
    acceleration m/s^2 (north, east)."""

    pos_ne_m: np.ndarray
    vel_ne_mps: np.ndarray
    integ_ne_mps2: np.ndarray
    acc_ne_mps2: np.ndarray

    @classmethod
    def cruise(cls, model: VehicleModel, pos_ne_m: np.ndarray, vel_ne_mps: np.ndarray) -> PX4State:
        """Steady flight at ``vel_ne_mps`` (integrator and acceleration balance the drag)."""
        v = np.array(vel_ne_mps, dtype=float).reshape(-1, 2)
        return cls(np.array(pos_ne_m, dtype=float).reshape(-1, 2), v, model.drag_per_s * v, model.drag_per_s * v)


def step_px4(model: VehicleModel, s: PX4State, setpoint_ne_mps: np.ndarray, dt_s: float) -> None:
    """Advance ``s`` in place by ``dt_s`` (use <= 5 ms) with ``setpoint_ne_mps`` (n, 2): the setpoint the
    controller uses now (already delayed: link and dead time are the caller's). Vectorised over vehicles.

    PX4-like: ``a_cmd`` norm clamped to ``max_accel_mps2``, integrator frozen while clamped, first-order attitude
    lag (exact over the step), drag, semi-implicit Euler for velocity and position."""
    kp, ki, kd = model.vel_p_acc, model.vel_i_acc, model.vel_d_acc
    c = model.drag_per_s
    e = setpoint_ne_mps - s.vel_ne_mps
    dvdt = s.acc_ne_mps2 - c * s.vel_ne_mps
    a_cmd = kp * e + s.integ_ne_mps2 - kd * dvdt
    norm = np.sqrt(np.einsum("nk,nk->n", a_cmd, a_cmd))
    clamped = norm > model.max_accel_mps2
    scale = np.where(clamped, model.max_accel_mps2 / np.maximum(norm, 1e-12), 1.0)
    a_cmd *= scale[:, None]
    s.integ_ne_mps2 += np.where(clamped[:, None], 0.0, ki * e * dt_s)
    s.acc_ne_mps2 += (a_cmd - s.acc_ne_mps2) * (1.0 - np.exp(-dt_s / model.attitude_lag_s))
    s.vel_ne_mps += (s.acc_ne_mps2 - c * s.vel_ne_mps) * dt_s
    s.pos_ne_m += s.vel_ne_mps * dt_s
