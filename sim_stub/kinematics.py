"""Quadcopter kinematics: one pure step over N vehicles (no I/O, no clock, no random draws of its own, no state
outside its arguments).

All positions/velocities are in the emulator's common NED frame (metres, m/s); arrays are (N, 3) or (N,).

Speed: the step, the estimate errors and the attitude are loops over the vehicles compiled by numba
(``_step_kernel``, ``_estimate_kernel``, ``_attitude_kernel``; cached on disk, ``compile_kernels`` loads or builds
them). For the fleets this emulates (4-64 vehicles) numpy's per-call overhead dominated: step + estimate errors
took ~270 us per physics tick for 4 vehicles vectorised in numpy, ~15 us compiled (the same results to 1e-14); the
whole engine tick (vehicle logic and telemetry included, ``bench/emulator.py --tick-cost``) went from 0.35 to
0.11 ms for 4 vehicles and from 1.78 to 1.61 ms for 64. NUMBA_DISABLE_JIT=1 runs the very same code as plain
Python (~140 us for 4), for debugging.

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

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numba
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



@numba.njit(cache=True)
def _limit_xy(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to a norm of at most limit."""
    norm = math.hypot(x, y)
    if norm > limit:
        scale = limit / max(norm, 1e-9)
        return x * scale, y * scale
    return x, y


@numba.njit(cache=True)
def _thrust_accel(tilt_n: float, tilt_e: float, thrust: float) -> tuple[float, float, float]:
    """Acceleration (north, east, down) from a thrust tilted by (tilt_n, tilt_e) rad, gravity included."""
    mag = math.hypot(tilt_n, tilt_e)
    sinc = math.sin(mag) / mag if mag > 1e-9 else 1.0
    return tilt_n * thrust * sinc, tilt_e * thrust * sinc, GRAVITY_MPS2 - thrust * math.cos(mag)


@numba.njit(cache=True)
def _step_kernel(pos0, vel0, yaw0, integ0, tilt0, thrust0, shaped_sp0, hist0, age0, vel_err,
                 cmd_vel, cmd_yaw, motors_on, ground_down, shaped,
                 xy_vel_max, z_vel_max_up, z_vel_max_dn, acc_hor, acc_up, acc_dn, yaw_rate_max, px4,
                 vel_p, vel_i, vel_d, tilt_max, tilt_rate_max, thrust_min, thrust_max, dt):
    """`step` for N vehicles, one at a time (compiled by numba): new pos, vel, accel, yaw, on_ground, integrator,
    tilt, thrust, shaped setpoint, setpoint history and ages."""
    n, slots = hist0.shape[0], hist0.shape[1]
    pos, vel, accel = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    yaw, on_ground = np.empty(n), np.empty(n, dtype=np.bool_)
    integ, tilt, thrust = integ0.copy(), tilt0.copy(), thrust0.copy()
    shaped_sp, hist, age = shaped_sp0.copy(), hist0.copy(), age0.copy()
    any_px4 = px4.any()
    substeps = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
    h = dt / substeps
    att_k, thr_k = 1.0 - math.exp(-h / ATTITUDE_LAG_S), 1.0 - math.exp(-h / THRUST_LAG_S)
    drag_k = math.exp(-DRAG_PER_S * h)
    drag_gain = (1.0 - drag_k) / DRAG_PER_S
    e = np.empty(3)
    for i in range(n):
        # speed limits on the setpoint
        tn, te = _limit_xy(cmd_vel[i, 0], cmd_vel[i, 1], xy_vel_max[i])
        td = min(max(cmd_vel[i, 2], -z_vel_max_up[i]), z_vel_max_dn[i])
        vn, ve, vd = vel0[i, 0], vel0[i, 1], vel0[i, 2]
        pn, pe, pd = pos0[i, 0], pos0[i, 1], pos0[i, 2]
        sp_in = (tn, te, td)
        if any_px4:
            # Auto modes: the setpoint is slew-limited (PX4's trajectory generators); otherwise it is used as is
            # and the shaped setpoint follows the estimated velocity (where an auto mode would start from).
            if shaped[i]:
                dn, de = _limit_xy(tn - shaped_sp[i, 0], te - shaped_sp[i, 1], acc_hor[i] * dt)
                dd = min(max(td - shaped_sp[i, 2], -acc_up[i] * dt), acc_dn[i] * dt)
                shaped_sp[i, 0] += dn
                shaped_sp[i, 1] += de
                shaped_sp[i, 2] += dd
                sp_in = (shaped_sp[i, 0], shaped_sp[i, 1], shaped_sp[i, 2])
            else:
                shaped_sp[i, 0] = vn + vel_err[i, 0]
                shaped_sp[i, 1] = ve + vel_err[i, 1]
                shaped_sp[i, 2] = vd + vel_err[i, 2]
        if px4[i]:
            # Dead time: push the setpoint when it changed, then read back the one in effect DEAD_TIME_S earlier.
            changed = sp_in[0] != hist[i, 0, 0] or sp_in[1] != hist[i, 0, 1] or sp_in[2] != hist[i, 0, 2]
            if changed or not np.isfinite(age[i, 0]):
                for k in range(slots - 1, 0, -1):
                    hist[i, k, :] = hist[i, k - 1, :]
                    age[i, k] = age[i, k - 1]
                hist[i, 0, 0], hist[i, 0, 1], hist[i, 0, 2] = sp_in
                age[i, 0] = 0.0
            kp, ki, kd = vel_p[i], vel_i[i], vel_d[i]
            arw = 2.0 / max(vel_p[i, 0], 1e-6)
            tan_max = math.tan(tilt_max[i])
            rate_step = tilt_rate_max[i] * h
            f_min, f_max = thrust_min[i], thrust_max[i]
            ig = integ[i]
            t_n, t_e, f = tilt[i, 0], tilt[i, 1], thrust[i]
            an, ae, ad = _thrust_accel(t_n, t_e, f)
            for j in range(substeps):
                dead = DEAD_TIME_S - j * h
                idx = 0
                for k in range(slots):
                    if age[i, k] < dead:
                        idx += 1
                idx = min(idx, slots - 1)
                e[0] = hist[i, idx, 0] - (vn + vel_err[i, 0])
                e[1] = hist[i, idx, 1] - (ve + vel_err[i, 1])
                e[2] = hist[i, idx, 2] - (vd + vel_err[i, 2])
                c_n = kp[0] * e[0] + ig[0] - kd[0] * (an - DRAG_PER_S * vn)
                c_e = kp[1] * e[1] + ig[1] - kd[1] * (ae - DRAG_PER_S * ve)
                c_d = kp[2] * e[2] + ig[2] - kd[2] * (ad - DRAG_PER_S * vd)
                # PX4 _accelerationControl: attitude from (a_xy, g) within the tilt limit, thrust projected on it.
                norm = max(math.hypot(c_n, c_e), 1e-9)
                tan_sp = min(norm / GRAVITY_MPS2, tan_max)
                cos_sp = 1.0 / math.sqrt(1.0 + tan_sp * tan_sp)
                f_sp = (GRAVITY_MPS2 - c_d) / cos_sp
                # vertical anti-windup at a thrust limit; PX4's tracking anti-windup horizontally
                if (f_sp <= f_min and e[2] >= 0.0) or (f_sp >= f_max and e[2] <= 0.0):
                    e[2] = 0.0
                f_sp = min(max(f_sp, f_min), f_max)
                # (only while saturated: the produced acceleration may also exceed the command, when climbing)
                short = 1.0 - min(f_sp * tan_sp * cos_sp / norm, 1.0)
                e[0] -= arw * c_n * short
                e[1] -= arw * c_e * short
                for a in range(3):
                    ig[a] += ki[a] * e[a] * h
                ig[2] = min(max(ig[2], -GRAVITY_MPS2), GRAVITY_MPS2)
                # Attitude loop (first-order, rate-limited) and rotor lag.
                angle = math.atan(tan_sp)
                dt_n, dt_e = _limit_xy((c_n / norm * angle - t_n) * att_k, (c_e / norm * angle - t_e) * att_k,
                                       rate_step)
                t_n += dt_n
                t_e += dt_e
                f += (f_sp - f) * thr_k
                an, ae, ad = _thrust_accel(t_n, t_e, f)
                nvn, nve = vn * drag_k + an * drag_gain, ve * drag_k + ae * drag_gain
                nvd = vd * drag_k + ad * drag_gain
                pn += 0.5 * (vn + nvn) * h
                pe += 0.5 * (ve + nve) * h
                pd += 0.5 * (vd + nvd) * h
                vn, ve, vd = nvn, nve, nvd
            tilt[i, 0], tilt[i, 1], thrust[i] = t_n, t_e, f
            accel[i, 0], accel[i, 1], accel[i, 2] = an - DRAG_PER_S * vn, ae - DRAG_PER_S * ve, ad - DRAG_PER_S * vd
            for k in range(slots):
                age[i, k] += dt
        else:
            # "fast": a first-order velocity lag, acceleration-limited
            lag = max(VELOCITY_LAG_S, dt)
            an, ae = _limit_xy((tn - vn) / lag, (te - ve) / lag, acc_hor[i])
            ad = min(max((td - vd) / lag, -acc_up[i]), acc_dn[i])
            nvn, nve, nvd = vn + an * dt, ve + ae * dt, vd + ad * dt
            pn += 0.5 * (vn + nvn) * dt
            pe += 0.5 * (ve + nve) * dt
            pd += 0.5 * (vd + nvd) * dt
            vn, ve, vd = nvn, nve, nvd
            norm = math.hypot(an, ae)
            k_tilt = math.atan2(norm, GRAVITY_MPS2) / max(norm, 1e-9)
            tilt[i, 0], tilt[i, 1] = an * k_tilt, ae * k_tilt
            accel[i, 0], accel[i, 1], accel[i, 2] = an, ae, ad
        if not motors_on[i]:  # free fall
            v0n, v0e, v0d = vel0[i, 0], vel0[i, 1], vel0[i, 2]
            accel[i, 0], accel[i, 1], accel[i, 2] = -AIR_DRAG_PER_S * v0n, -AIR_DRAG_PER_S * v0e, GRAVITY_MPS2
            vn, ve, vd = v0n + accel[i, 0] * dt, v0e + accel[i, 1] * dt, v0d + GRAVITY_MPS2 * dt
            pn = pos0[i, 0] + 0.5 * (v0n + vn) * dt
            pe = pos0[i, 1] + 0.5 * (v0e + ve) * dt
            pd = pos0[i, 2] + 0.5 * (v0d + vd) * dt
        ground = pd >= ground_down[i] - GROUND_EPS_M and vd >= 0.0
        if ground:
            pd = ground_down[i]
            vn, ve, vd = 0.0, 0.0, 0.0
            accel[i, 0], accel[i, 1], accel[i, 2] = 0.0, 0.0, 0.0
        if ground or not motors_on[i]:  # the loop starts afresh: integrators reset, level attitude
            integ[i, 0], integ[i, 1], integ[i, 2] = 0.0, 0.0, 0.0
            tilt[i, 0], tilt[i, 1] = 0.0, 0.0
            thrust[i] = GRAVITY_MPS2 if motors_on[i] else 0.0
        pos[i, 0], pos[i, 1], pos[i, 2] = pn, pe, pd
        vel[i, 0], vel[i, 1], vel[i, 2] = vn, ve, vd
        on_ground[i] = ground
        # yaw, rate-limited, in the air with the motors on
        y = yaw0[i]
        if motors_on[i] and not ground:
            want = y if math.isnan(cmd_yaw[i]) else cmd_yaw[i]
            err = (want - y + math.pi) % (2 * math.pi) - math.pi
            max_step = yaw_rate_max[i] * dt
            y += min(max(err, -max_step), max_step)
        yaw[i] = (y + math.pi) % (2 * math.pi) - math.pi
    return pos, vel, accel, yaw, on_ground, integ, tilt, thrust, shaped_sp, hist, age


def step(state: KinematicState, cmd: Command, limits: Limits, dt_s: float) -> KinematicState:
    """Advance all vehicles by dt_s: speed limits, each vehicle's velocity response ("px4" or "fast"), free fall
    with the motors off, ground contact, and a rate-limited yaw."""
    shaped = cmd.shaped if cmd.shaped is not None else np.zeros(len(cmd.motors_on), dtype=bool)
    out = _step_kernel(
        state.pos_ned_m, state.vel_ned_mps, state.yaw_rad, state.vel_int_mps2, state.tilt_rad, state.thrust_mps2,
        state.sp_shaped_mps, state.sp_hist_mps, state.sp_age_s, state.vel_err_mps,
        cmd.vel_ned_mps, cmd.yaw_rad, cmd.motors_on, cmd.ground_down_m, shaped, *limits, float(dt_s))
    pos, vel, accel, yaw, on_ground, integ, tilt, thrust, shaped_sp, hist, age = out
    return state._replace(pos_ned_m=pos, vel_ned_mps=vel, accel_ned_mps2=accel, yaw_rad=yaw, on_ground=on_ground,
                          vel_int_mps2=integ, tilt_rad=tilt, thrust_mps2=thrust, sp_shaped_mps=shaped_sp,
                          sp_hist_mps=hist, sp_age_s=age)


def attitude_rad(state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (N,) of each vehicle: its thrust tilt in body axes (level on the ground)."""
    return _attitude_kernel(state.tilt_rad, state.yaw_rad, state.on_ground)


@numba.njit(cache=True)
def _attitude_kernel(tilt, yaw, on_ground):
    """`attitude_rad` for N vehicles, one at a time (compiled by numba)."""
    n = yaw.shape[0]
    roll, pitch = np.zeros(n), np.zeros(n)
    for i in range(n):
        if not on_ground[i]:
            cos_y, sin_y = math.cos(yaw[i]), math.sin(yaw[i])
            pitch[i] = -(cos_y * tilt[i, 0] + sin_y * tilt[i, 1])
            roll[i] = -sin_y * tilt[i, 0] + cos_y * tilt[i, 1]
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


@numba.njit(cache=True)
def _estimate_kernel(vel_err0, pos_err0, gm0, slow0, on_ground, enabled, gm_rms, tau, bias, highpass, pos_gain,
                     dt, white):
    """`advance_estimate` for N vehicles, one at a time (compiled by numba): new velocity error, position error,
    Gauss-Markov part and its slow average."""
    n = vel_err0.shape[0]
    vel_err, pos_err, gm, slow = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        if not enabled[i]:
            continue
        flying = not on_ground[i]
        slow_k = 1.0 - math.exp(-dt / highpass[i])
        for a in range(3):
            decay = math.exp(-dt / tau[i, a])
            g = gm0[i, a] * decay + gm_rms[i, a] * math.sqrt(1.0 - decay * decay) * white[i, a]
            s = slow0[i, a] + (g - slow0[i, a]) * slow_k
            if flying:
                gm[i, a], slow[i, a] = g, s
                vel_err[i, a] = bias[i, a] + g - s
            k = pos_gain[i, a]
            pull = math.exp(-k * dt)
            pos_err[i, a] = pos_err0[i, a] * pull + vel_err[i, a] * (1.0 - pull) / k
    return vel_err, pos_err, gm, slow


def advance_estimate(state: KinematicState, model: EstimateModel, dt_s: float, white: np.ndarray
                     ) -> KinematicState:
    """Advance the estimate errors by dt_s; white (N, 3) are standard normal draws (the caller's random source)."""
    vel_err, pos_err, gm, slow = _estimate_kernel(
        state.vel_err_mps, state.pos_err_m, state.err_gm_mps, state.err_slow_mps, state.on_ground, *model,
        float(dt_s), white)
    return state._replace(vel_err_mps=vel_err, pos_err_m=pos_err, err_gm_mps=gm, err_slow_mps=slow)


def compile_kernels() -> None:
    """Compile the numba kernels now (from numba's on-disk cache when it has them, ~0.3 s; else ~6 s): a
    real-time emulator calls this before its first tick, which must not wait for the compiler."""
    one, gains = np.ones(1), np.ones((1, 3))
    limits = Limits(*[one] * 7, np.ones(1, dtype=bool), gains, gains, gains, *[one] * 4)
    state = KinematicState.at_rest(np.zeros((1, 3)))
    state = advance_estimate(state, estimate_model([True]), 0.01, np.zeros((1, 3)))
    step(state, Command(np.zeros((1, 3)), np.zeros(1), np.ones(1, dtype=bool), np.zeros(1)), limits, 0.01)
    attitude_rad(state)
