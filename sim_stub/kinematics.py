"""Quadcopter kinematics: one pure, vectorised step over N vehicles (no I/O, no clock, no random draws of its own;
the constants of the last (limits, dt) and (estimate model, dt) are kept, as a fixed step asks for them again).

All positions/velocities are in the emulator's common NED frame (metres, m/s); arrays are (N, 3) or (N,).

Two velocity responses, chosen per vehicle (`Limits.px4`):

``"px4"`` -- PX4's multicopter velocity controller flying the SIH quadcopter (airframe 10040_sihsim_quadx).
    Not a black-box fit: the structure is PX4's own (``PositionControl::_velocityControl`` /
    ``_accelerationControl`` in ``mc_pos_control``, the attitude P loop, SIH's physics), and only three numbers
    were fitted, by ``tests/data/px4_sitl/fit.json`` (``model_validation``) to real PX4 SITL runs. Per axis::

        e      = v_sp(t - DEAD_TIME_S) - v_est                      (v_est: the vehicle's *estimated* velocity)
        a_cmd  = Kp e + integral - Kd dv/dt                         (PX4 velocity PID, acceleration units)
        tilt   = min(atan(|a_cmd_xy| / g), MPC_TILTMAX_AIR)         (PX4 limitTilt; attitude from (a_xy, g))
        thrust = (g - a_cmd_z) / cos(tilt), within MPC_THR_MIN..MAX (PX4 collective thrust, hover = MPC_THR_HOVER)
        integral += Ki e' dt, e' = e - (2 / Kp)(a_cmd_xy - a_produced_xy) horizontally while |a_produced_xy|
                    < |a_cmd_xy| (PX4's tracking anti-windup, while the tilt limit clamps), vertical integration
                    frozen at a thrust limit
        attitude: the tilt vector follows its setpoint as a first-order lag (ATTITUDE_LAG_S), at most
                  MC_ROLLRATE_MAX / MC_PITCHRATE_MAX
        thrust: first-order lag SIH_T_TAU (SIH's rotor time constant)
        dv/dt  = thrust * (sin(tilt) tilt_direction, -cos(tilt)) + g - DRAG_PER_S v      (SIH: linear drag)

    Where the numbers come from:
      * Kp, Ki, Kd: MPC_XY_VEL_P_ACC / _I_ACC / _D_ACC (1.8 / 0.4 / 0.2) and MPC_Z_VEL_P_ACC / _I_ACC / _D_ACC
        (4.0 / 2.0 / 0.0) -- the vehicle's own parameters (setting MPC_XY_VEL_P_ACC = 4 reproduces steps_p4.csv);
      * MPC_TILTMAX_AIR 45 deg, MC_ROLLRATE_MAX / MC_PITCHRATE_MAX 220 deg/s, MPC_THR_HOVER / _MIN / _MAX
        0.5 / 0.12 / 1.0: parameters, PX4 defaults (params.json read them back from SITL);
      * fitted (fit.json model_validation, on the stock steps): DEAD_TIME_S 0.045 s (setpoint pipeline),
        ATTITUDE_LAG_S 0.203 s (attitude loop), DRAG_PER_S 0.93 1/s (SIH's nominal SIH_KDV / SIH_MASS is 1.0);
        THRUST_LAG_S 0.05 s is SIH's default SIH_T_TAU.
    MPC_ACC_HOR, MPC_JERK_MAX and MPC_ACC_UP_MAX do NOT act on offboard velocity setpoints (fit.json). PX4's auto
    modes shape their velocity setpoints with acceleration/jerk-limited trajectories; here a command flagged
    `Command.shaped` (the emulator's hold/take-off/land/RTL modes) has its setpoint slew-limited to MPC_ACC_HOR
    (horizontal) and MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX (vertical) before the controller; offboard commands are not.
    The loop is integrated in sub-steps of at most MAX_SUBSTEP_S; the dead time is exact (a history of the last
    `delay_slots` setpoints with their ages).
    Compared with fit.json's suggested model (one lag on the acceleration vector, integration frozen while
    clamped), tilt and thrust are separate states as in PX4/SIH -- which reproduces the climb and sink PX4 shows
    while it tips through a hard reversal -- and the anti-windup is PX4's tracking one: with the same three fitted
    numbers the worst per-segment error against PX4 drops from 0.21 to 0.10 m/s (north, 5 -> -5 m/s at P = 4) and
    the vertical one from 0.15 to 0.12 m/s (tests/sim_stub/test_px4_response.py).

``"fast"`` -- the emulator's original model: a first-order velocity lag of VELOCITY_LAG_S with the acceleration
    limited to MPC_ACC_HOR / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX. 4-5x faster than PX4; for tests that want a
    responsive vehicle.

Both: speed limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN) on the setpoint, free fall with the motors off, ground
contact (on the ground the px4 loop's integrators and attitude reset), yaw at most MPC_YAWRAUTO_MAX.

Estimate errors (`EstimateModel`, `advance_estimate`): what the vehicle's EKF gets wrong, measured in the SITL data
(EKF minus SIH truth). The state carries them; the px4 controller acts on the estimate (v_est = truth + error),
which is why a vehicle told vd = 0 really climbs. Telemetry reports truth + error; the truth stays the truth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

RESPONSES = ("px4", "fast")
#: The response a vehicle gets unless configured otherwise.
DEFAULT_RESPONSE = "px4"

GRAVITY_MPS2 = 9.81
GROUND_EPS_M = 0.02
AIR_DRAG_PER_S = 0.3  # horizontal drag when the motors are off

# "fast" response
VELOCITY_LAG_S = 0.25  # first-order lag of the velocity loop

# "px4" response: fitted constants (tests/data/px4_sitl/fit.json, model_validation) and SIH's rotor lag
DEAD_TIME_S = 0.045
ATTITUDE_LAG_S = 0.2028
DRAG_PER_S = 0.9291
THRUST_LAG_S = 0.05  # SIH_T_TAU default
MAX_SUBSTEP_S = 0.0125
DELAY_SLOTS = 8  # setpoint history; enough for one new setpoint per tick at up to ~150 Hz

# Estimate errors, measured in steps.csv / steps_p4.csv (LOCAL_POSITION_NED minus SIH truth, offboard flight):
# per-axis RMS about the mean (0.145 / 0.285 / 0.155 m/s) with 1/e autocorrelation times of 3.4 / 2.4 / 4.2 s
# (VEL_ERR_GM_TAU_S is the Gauss-Markov time constant that gives those once high-passed), the vertical mean (EKF vd
# bias), and per axis how fast the position estimate is pulled back to GPS/baro: the gains with which the velocity
# error, so filtered, reproduces PX4's position error (north/east: EKF position minus the integrated SIH truth
# velocity, 0.15 / 0.20 m RMS; down: reported minus true altitude, 0.24-0.31 m RMS; correlation 0.8-0.98).
# See EstimateModel.
VEL_ERR_RMS_MPS = (0.145, 0.285, 0.155)
VEL_ERR_GM_TAU_S = (4.7, 2.9, 6.0)
VEL_ERR_BIAS_MPS = (0.0, 0.0, 0.064)
VEL_ERR_HIGHPASS_S = 20.0
POS_ERR_GAIN_PER_S = (0.8, 1.3, 0.5)


class KinematicState(NamedTuple):
    """Truth of N vehicles, and the internal state of their velocity loops and estimators."""

    pos_ned_m: np.ndarray  # (N, 3) common NED frame
    vel_ned_mps: np.ndarray  # (N, 3)
    accel_ned_mps2: np.ndarray  # (N, 3) last step's acceleration
    yaw_rad: np.ndarray  # (N,) heading, 0 = north, clockwise positive
    on_ground: np.ndarray  # (N,) bool, in contact with the ground
    # px4 velocity loop
    vel_int_mps2: np.ndarray  # (N, 3) PID integrator
    tilt_rad: np.ndarray  # (N, 2) thrust tilt towards north / east (also the attitude telemetry reports)
    thrust_mps2: np.ndarray  # (N,) collective thrust per unit mass
    sp_shaped_mps: np.ndarray  # (N, 3) acceleration-limited setpoint of the auto modes
    sp_hist_mps: np.ndarray  # (N, M, 3) last M setpoints, newest first (dead time)
    sp_age_s: np.ndarray  # (N, M) how long ago each took effect (inf = before time)
    # estimator (reported minus true)
    vel_err_mps: np.ndarray  # (N, 3) velocity estimate error
    pos_err_m: np.ndarray  # (N, 3) position estimate error
    err_gm_mps: np.ndarray  # (N, 3) Gauss-Markov part of the velocity error
    err_slow_mps: np.ndarray  # (N, 3) its slow average (subtracted: the estimator keeps the drift bounded)

    @classmethod
    def at_rest(cls, pos_ned_m: np.ndarray, on_ground: bool = True, delay_slots: int = DELAY_SLOTS
                ) -> KinematicState:
        """N vehicles standing (or hovering) still at pos_ned_m (N, 3)."""
        pos = np.array(pos_ned_m, dtype=float)
        n = len(pos)
        z3 = np.zeros((n, 3))
        ages = np.full((n, delay_slots), np.inf)
        return cls(pos, z3.copy(), z3.copy(), np.zeros(n), np.full(n, on_ground, dtype=bool), z3.copy(),
                   np.zeros((n, 2)), np.full(n, GRAVITY_MPS2), z3.copy(), np.zeros((n, delay_slots, 3)), ages,
                   z3.copy(), z3.copy(), z3.copy(), z3.copy())


class Command(NamedTuple):
    """What each vehicle's controller asks for this step."""

    vel_ned_mps: np.ndarray  # (N, 3) desired velocity
    yaw_rad: np.ndarray  # (N,) desired heading; NaN keeps the current one
    motors_on: np.ndarray  # (N,) bool; False = free fall
    ground_down_m: np.ndarray  # (N,) down coordinate of the ground under each vehicle
    shaped: np.ndarray | None = None  # (N,) bool: an auto mode's setpoint (acceleration-limited); None: none


class Limits(NamedTuple):
    """Per-vehicle parameters of the step (PX4 MPC_*/MC_* parameters); build it with `limits_from_params`."""

    xy_vel_max_mps: np.ndarray  # (N,)
    z_vel_max_up_mps: np.ndarray
    z_vel_max_dn_mps: np.ndarray
    acc_hor_mps2: np.ndarray
    acc_up_mps2: np.ndarray
    acc_dn_mps2: np.ndarray
    yaw_rate_max_rps: np.ndarray
    px4: np.ndarray  # (N,) bool: "px4" response (else "fast")
    vel_p: np.ndarray  # (N, 3) velocity PID gains per axis (north, east, down)
    vel_i: np.ndarray
    vel_d: np.ndarray
    tilt_max_rad: np.ndarray  # (N,)
    tilt_rate_max_rps: np.ndarray
    thrust_min_mps2: np.ndarray
    thrust_max_mps2: np.ndarray


def limits_from_params(params: Sequence[Mapping[str, float]], responses: Sequence[str]) -> Limits:
    """Limits of N vehicles from their PX4 parameters (by PX4 name) and responses ("px4" / "fast")."""
    unknown = set(responses) - set(RESPONSES)
    if unknown:
        raise ValueError(f"unknown response {min(unknown)!r} (one of {', '.join(RESPONSES)})")

    def col(name: str) -> np.ndarray:
        return np.array([float(p[name]) for p in params])

    def axes(xy: str, z: str) -> np.ndarray:
        return np.stack([col(xy), col(xy), col(z)], axis=1)

    hover = col("MPC_THR_HOVER")
    return Limits(
        col("MPC_XY_VEL_MAX"), col("MPC_Z_VEL_MAX_UP"), col("MPC_Z_VEL_MAX_DN"), col("MPC_ACC_HOR"),
        col("MPC_ACC_UP_MAX"), col("MPC_ACC_DOWN_MAX"), np.radians(col("MPC_YAWRAUTO_MAX")),
        np.array([r == "px4" for r in responses], dtype=bool),
        axes("MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC"), axes("MPC_XY_VEL_I_ACC", "MPC_Z_VEL_I_ACC"),
        axes("MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC"), np.radians(col("MPC_TILTMAX_AIR")),
        np.radians(np.minimum(col("MC_ROLLRATE_MAX"), col("MC_PITCHRATE_MAX"))),
        GRAVITY_MPS2 * col("MPC_THR_MIN") / hover, GRAVITY_MPS2 * col("MPC_THR_MAX") / hover)


def _limit_norm_xy(v: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale the (N, 2) rows of v down to a norm of at most limit (N,) (v itself when none is over)."""
    norm = np.hypot(v[:, 0], v[:, 1])
    over = norm > limit
    if not over.any():
        return v
    scale = np.where(over, limit / np.maximum(norm, 1e-9), 1.0)
    return v * scale[:, None]


def _where(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise select: a where mask (N,) else b."""
    return np.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def _tilt_of_accel(accel_xy: np.ndarray) -> np.ndarray:
    """Tilt vector (N, 2) that produces a horizontal acceleration at constant height."""
    norm = np.hypot(accel_xy[:, 0], accel_xy[:, 1])
    return accel_xy * (np.arctan2(norm, GRAVITY_MPS2) / np.maximum(norm, 1e-9))[:, None]


def _thrust_accel(tilt: np.ndarray, thrust: np.ndarray) -> np.ndarray:
    """Acceleration (N, 3) from a thrust (N,) tilted by tilt (N, 2), gravity included."""
    mag = np.hypot(tilt[:, 0], tilt[:, 1])
    safe = np.maximum(mag, 1e-9)
    sinc = np.where(mag > 1e-9, np.sin(safe) / safe, 1.0)
    out = np.empty((len(thrust), 3))
    out[:, :2] = tilt * (thrust * sinc)[:, None]
    out[:, 2] = GRAVITY_MPS2 - thrust * np.cos(mag)
    return out


def _fast(state: KinematicState, target: np.ndarray, limits: Limits, dt_s: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The "fast" response: new velocity, position, acceleration."""
    vel = state.vel_ned_mps
    accel = (target - vel) / max(VELOCITY_LAG_S, dt_s)
    accel[:, :2] = _limit_norm_xy(accel[:, :2], limits.acc_hor_mps2)
    accel[:, 2] = np.clip(accel[:, 2], -limits.acc_up_mps2, limits.acc_dn_mps2)
    new_vel = vel + accel * dt_s
    return new_vel, state.pos_ned_m + 0.5 * (vel + new_vel) * dt_s, accel


class _Px4Gains(NamedTuple):
    """The px4 loop's constants for one (limits, dt_s): its sub-steps and per-sub-step gains."""

    substeps: int
    h: float  # sub-step, seconds
    dead_s: np.ndarray  # (substeps,) age a setpoint must exceed to be in effect at sub-step j (DEAD_TIME_S - j h)
    att_k: float
    thr_k: float
    drag_k: float
    drag_gain: float
    arw: np.ndarray  # (N, 1) tracking anti-windup gain 2 / Kp
    tan_max: np.ndarray  # (N,)
    rate_step: np.ndarray  # (N,) largest tilt change per sub-step, rad
    rows: np.ndarray  # (N, 1) vehicle index (to pick each one's setpoint in effect)
    any_px4: bool
    all_px4: bool


_last_gains: tuple[Limits, float, _Px4Gains] | None = None  # the last (limits, dt_s) asked for: a fixed step repeats


def _px4_gains(limits: Limits, dt_s: float) -> _Px4Gains:
    global _last_gains
    last = _last_gains  # read once: another thread's engine may replace it
    if last is not None and last[0] is limits and last[1] == dt_s:
        return last[2]
    substeps = max(1, int(np.ceil(dt_s / MAX_SUBSTEP_S - 1e-9)))
    h = dt_s / substeps
    drag_k = np.exp(-DRAG_PER_S * h)
    gains = _Px4Gains(
        substeps, h, DEAD_TIME_S - np.arange(substeps) * h, 1.0 - np.exp(-h / ATTITUDE_LAG_S),
        1.0 - np.exp(-h / THRUST_LAG_S), drag_k, (1.0 - drag_k) / DRAG_PER_S,
        (2.0 / np.maximum(limits.vel_p[:, 0], 1e-6))[:, None], np.tan(limits.tilt_max_rad),
        limits.tilt_rate_max_rps * h, np.arange(len(limits.px4))[:, None], bool(limits.px4.any()),
        bool(limits.px4.all()))  # fmt: skip
    _last_gains = (limits, dt_s, gains)
    return gains


def _px4(state: KinematicState, sp_in: np.ndarray, limits: Limits, dt_s: float, estimate: np.ndarray):
    """The "px4" response: new velocity, position, acceleration and loop state (see the module docstring);
    ``estimate`` is the estimated velocity at the start (truth + error)."""
    n = len(sp_in)
    # Dead time: push the setpoint when it changed, then read back the one in effect DEAD_TIME_S earlier.
    hist, age = state.sp_hist_mps, state.sp_age_s
    changed = (sp_in != hist[:, 0]).any(axis=1) | ~np.isfinite(age[:, 0])
    if changed.any():
        pushed_hist = np.concatenate([sp_in[:, None], hist[:, :-1]], axis=1)
        pushed_age = np.concatenate([np.zeros((n, 1)), age[:, :-1]], axis=1)
        every = changed.all()
        hist = pushed_hist if every else _where(changed, pushed_hist, hist)
        age = pushed_age if every else _where(changed, pushed_age, age)
    g = _px4_gains(limits, dt_s)
    h, att_k, thr_k, drag_k, drag_gain, arw = g.h, g.att_k, g.thr_k, g.drag_k, g.drag_gain, g.arw
    # the setpoint in effect at each sub-step (n, substeps, 3)
    idx = (age[:, None, :] < g.dead_s[None, :, None]).sum(axis=2)
    sp = hist[g.rows, np.minimum(idx, hist.shape[1] - 1)]
    kp, ki, kd = limits.vel_p, limits.vel_i, limits.vel_d
    tan_max, rate_step = g.tan_max, g.rate_step
    f_min, f_max = limits.thrust_min_mps2, limits.thrust_max_mps2

    pos, vel, integ = state.pos_ned_m.copy(), state.vel_ned_mps, state.vel_int_mps2.copy()
    tilt, thrust, err = state.tilt_rad, state.thrust_mps2, state.vel_err_mps
    accel = _thrust_accel(tilt, thrust)
    for j in range(g.substeps):
        e = sp[:, j] - (estimate if j == 0 else vel + err)
        a_cmd = kp * e + integ - kd * (accel - DRAG_PER_S * vel)
        # PX4 _accelerationControl: attitude from (a_xy, g) within the tilt limit, thrust projected on it.
        a_xy = a_cmd[:, :2]
        norm = np.maximum(np.hypot(a_cmd[:, 0], a_cmd[:, 1]), 1e-9)
        tan_sp = np.minimum(norm / GRAVITY_MPS2, tan_max)
        cos_sp = 1.0 / np.sqrt(1.0 + tan_sp * tan_sp)
        f_sp = (GRAVITY_MPS2 - a_cmd[:, 2]) / cos_sp
        low, high = f_sp <= f_min, f_sp >= f_max
        if (low | high).any():
            # vertical anti-windup at a thrust limit; PX4's tracking anti-windup horizontally
            e[:, 2] *= ~((low & (e[:, 2] >= 0)) | (high & (e[:, 2] <= 0)))
            f_sp = np.minimum(np.maximum(f_sp, f_min), f_max)
        # (only while saturated: the produced acceleration may also exceed the command, when climbing)
        produced = f_sp * tan_sp * cos_sp
        unit = a_xy / norm[:, None]
        e[:, :2] -= arw * (a_xy * (1.0 - np.minimum(produced / norm, 1.0))[:, None])
        integ += ki * e * h
        integ_z = integ[:, 2]
        np.minimum(np.maximum(integ_z, -GRAVITY_MPS2, out=integ_z), GRAVITY_MPS2, out=integ_z)
        # Attitude loop (first-order, rate-limited) and rotor lag.
        tilt = tilt + _limit_norm_xy((unit * np.arctan(tan_sp)[:, None] - tilt) * att_k, rate_step)
        thrust = thrust + (f_sp - thrust) * thr_k
        accel = _thrust_accel(tilt, thrust)
        new_vel = vel * drag_k + accel * drag_gain
        pos += 0.5 * (vel + new_vel) * h
        vel = new_vel
    return vel, pos, accel - DRAG_PER_S * vel, integ, tilt, thrust, hist, age + dt_s


def step(state: KinematicState, cmd: Command, limits: Limits, dt_s: float) -> KinematicState:
    """Advance all vehicles by dt_s: speed limits, each vehicle's velocity response ("px4" or "fast"), free fall
    with the motors off, ground contact, and a rate-limited yaw."""
    vel = state.vel_ned_mps
    target = cmd.vel_ned_mps.copy()
    target[:, :2] = _limit_norm_xy(target[:, :2], limits.xy_vel_max_mps)
    target[:, 2] = np.minimum(np.maximum(target[:, 2], -limits.z_vel_max_up_mps), limits.z_vel_max_dn_mps)
    px4 = limits.px4
    gains = _px4_gains(limits, dt_s)
    any_px4, all_px4 = gains.any_px4, gains.all_px4

    integ, tilt, thrust = state.vel_int_mps2, state.tilt_rad, state.thrust_mps2
    hist, age, shaped_sp = state.sp_hist_mps, state.sp_age_s, state.sp_shaped_mps
    if not all_px4:
        new_vel, new_pos, accel = _fast(state, target, limits, dt_s)
        tilt = _tilt_of_accel(accel[:, :2])
    if any_px4:
        # Auto modes: the setpoint is slew-limited (PX4's trajectory generators); otherwise it is used as is
        # and the shaped setpoint follows the estimated velocity (where an auto mode would start from).
        estimate = vel + state.vel_err_mps
        if cmd.shaped is not None and cmd.shaped.any():
            shaped = cmd.shaped
            delta = target - shaped_sp
            delta[:, :2] = _limit_norm_xy(delta[:, :2], limits.acc_hor_mps2 * dt_s)
            delta[:, 2] = np.minimum(np.maximum(delta[:, 2], -limits.acc_up_mps2 * dt_s),
                                     limits.acc_dn_mps2 * dt_s)  # fmt: skip
            shaped_sp = _where(shaped, shaped_sp + delta, estimate)
            sp_in = _where(shaped, shaped_sp, target)
        else:
            shaped_sp, sp_in = estimate, target
        out = _px4(state, sp_in, limits, dt_s, estimate)
        if all_px4:
            new_vel, new_pos, accel, integ, tilt, thrust, hist, age = out
        else:
            new_vel, new_pos, accel = (_where(px4, a, b) for a, b in zip(out[:3], (new_vel, new_pos, accel)))
            integ, tilt, thrust, hist, age = (_where(px4, a, b) for a, b in zip(
                out[3:], (state.vel_int_mps2, tilt, state.thrust_mps2, state.sp_hist_mps, state.sp_age_s)))

    falling = ~cmd.motors_on
    if falling.any():
        accel = accel.copy()
        accel[falling, :2] = -AIR_DRAG_PER_S * vel[falling, :2]
        accel[falling, 2] = GRAVITY_MPS2
        new_vel[falling] = vel[falling] + accel[falling] * dt_s
        new_pos[falling] = state.pos_ned_m[falling] + 0.5 * (vel[falling] + new_vel[falling]) * dt_s

    ground = new_pos[:, 2] >= cmd.ground_down_m - GROUND_EPS_M
    ground &= new_vel[:, 2] >= 0.0
    if ground.any():
        new_pos[ground, 2] = cmd.ground_down_m[ground]
        new_vel[ground] = 0.0
    idle = ground | falling  # the loop starts afresh: integrators reset, level attitude
    if idle.any():
        integ, tilt, thrust = integ.copy(), tilt.copy(), thrust.copy()
        integ[idle] = 0.0
        tilt[idle] = 0.0
        thrust[idle] = np.where(falling[idle], 0.0, GRAVITY_MPS2)
        accel = accel.copy()
        accel[ground] = 0.0

    yaw = state.yaw_rad
    want = np.where(np.isnan(cmd.yaw_rad), yaw, cmd.yaw_rad)
    err = (want - yaw + np.pi) % (2 * np.pi) - np.pi
    max_step = limits.yaw_rate_max_rps * dt_s
    new_yaw = yaw + np.where(cmd.motors_on & ~ground, np.minimum(np.maximum(err, -max_step), max_step), 0.0)
    new_yaw = (new_yaw + np.pi) % (2 * np.pi) - np.pi
    return state._replace(pos_ned_m=new_pos, vel_ned_mps=new_vel, accel_ned_mps2=accel, yaw_rad=new_yaw,
                          on_ground=ground, vel_int_mps2=integ, tilt_rad=tilt, thrust_mps2=thrust,
                          sp_shaped_mps=shaped_sp, sp_hist_mps=hist, sp_age_s=age)


def attitude_rad(state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (N,) of each vehicle: its thrust tilt in body axes (level on the ground)."""
    cos_y, sin_y = np.cos(state.yaw_rad), np.sin(state.yaw_rad)
    t_n, t_e = state.tilt_rad[:, 0], state.tilt_rad[:, 1]
    airborne = ~state.on_ground
    pitch = np.where(airborne, -(cos_y * t_n + sin_y * t_e), 0.0)
    roll = np.where(airborne, -sin_y * t_n + cos_y * t_e, 0.0)
    return roll, pitch


# ---- estimate errors --------------------------------------------------------------------------------------------

class EstimateModel(NamedTuple):
    """Per-vehicle parameters of the velocity/position estimate errors (reported minus true), each (N, 3) or (N,).

    Velocity error per axis = bias + g - s, where g is a Gauss-Markov (Ornstein-Uhlenbeck) process of RMS
    `gm_rms_mps` and time constant `tau_s`, and s its first-order average over `highpass_s`: the estimator
    (GPS velocity/position fusion) keeps the integral of the zero-mean part bounded, as in the SITL data, while the
    vertical bias (EKF vd ~ +0.064 m/s) persists -- a vehicle holding vd = 0 on its estimate really climbs. The
    position error follows the velocity error and is pulled back to GPS/baro with `pos_gain_per_s` (per axis), so
    the reported position stays within about a metre of the truth. `enabled` False: no error at all. On the ground the
    velocity error is zero (PX4 reports ~0.02 m/s standing) and the process restarts at take-off.
    """

    enabled: np.ndarray  # (N,) bool
    gm_rms_mps: np.ndarray  # (N, 3)
    tau_s: np.ndarray  # (N, 3)
    bias_mps: np.ndarray  # (N, 3)
    highpass_s: np.ndarray  # (N,)
    pos_gain_per_s: np.ndarray  # (N, 3)


def gm_rms_for(rms_mps: np.ndarray, tau_s: np.ndarray, highpass_s: np.ndarray) -> np.ndarray:
    """RMS of the Gauss-Markov part that gives a velocity error (g - s) of RMS rms_mps: var(g - s) =
    var(g) * highpass / (tau + highpass) for an OU process g and its first-order average s."""
    return rms_mps * np.sqrt((tau_s + highpass_s) / highpass_s)


def estimate_model(enabled: Sequence[bool]) -> EstimateModel:
    """The measured estimate errors (module constants) for N vehicles, on where enabled."""
    n = len(enabled)
    tau = np.tile(VEL_ERR_GM_TAU_S, (n, 1))
    highpass = np.full(n, VEL_ERR_HIGHPASS_S)
    return EstimateModel(np.array(enabled, dtype=bool), gm_rms_for(np.tile(VEL_ERR_RMS_MPS, (n, 1)), tau,
                                                                   highpass[:, None]),
                         tau, np.tile(VEL_ERR_BIAS_MPS, (n, 1)), highpass, np.tile(POS_ERR_GAIN_PER_S, (n, 1)))


class _EstimateGains(NamedTuple):
    """advance_estimate's constants for one (model, dt_s)."""

    decay: np.ndarray  # (N, 3) Gauss-Markov decay over dt_s
    drive: np.ndarray  # (N, 3) its white-noise gain
    slow_k: np.ndarray  # (N, 1) the slow average's gain
    pull: np.ndarray  # (N, 3) position error kept over dt_s
    pos_gain: np.ndarray  # (N, 3) position error per velocity error over dt_s


_last_estimate: tuple[EstimateModel, float, _EstimateGains] | None = None  # the last (model, dt_s) asked for


def _estimate_gains(model: EstimateModel, dt_s: float) -> _EstimateGains:
    global _last_estimate
    last = _last_estimate
    if last is not None and last[0] is model and last[1] == dt_s:
        return last[2]
    decay = np.exp(-dt_s / model.tau_s)
    k = model.pos_gain_per_s
    pull = np.exp(-k * dt_s)
    gains = _EstimateGains(decay, model.gm_rms_mps * np.sqrt(1.0 - decay * decay),
                           (1.0 - np.exp(-dt_s / model.highpass_s))[:, None], pull, (1.0 - pull) / k)
    _last_estimate = (model, dt_s, gains)
    return gains


def advance_estimate(state: KinematicState, model: EstimateModel, dt_s: float, white: np.ndarray
                     ) -> KinematicState:
    """Advance the estimate errors by dt_s; white (N, 3) are standard normal draws (the caller's random source)."""
    g = _estimate_gains(model, dt_s)
    gm = state.err_gm_mps * g.decay + g.drive * white
    slow = state.err_slow_mps + (gm - state.err_slow_mps) * g.slow_k
    flying = model.enabled & ~state.on_ground
    if flying.all():
        vel_err = model.bias_mps + gm - slow
    else:
        gm = _where(flying, gm, np.zeros_like(gm))
        slow = _where(flying, slow, np.zeros_like(slow))
        vel_err = _where(flying, model.bias_mps + gm - slow, np.zeros_like(gm))
    pos_err = state.pos_err_m * g.pull + vel_err * g.pos_gain
    if not model.enabled.all():
        pos_err = _where(model.enabled, pos_err, np.zeros_like(pos_err))
    return state._replace(vel_err_mps=vel_err, pos_err_m=pos_err, err_gm_mps=gm, err_slow_mps=slow)
