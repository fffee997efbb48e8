"""Quadcopter kinematics: one pure, vectorised step over N vehicles (no I/O, no clock).

All positions/velocities are in the emulator's common NED frame (metres, m/s); arrays are (N, 3) or (N,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

GRAVITY_MPS2 = 9.81
VELOCITY_LAG_S = 0.25  # first-order lag of the velocity loop
AIR_DRAG_PER_S = 0.3  # horizontal drag when the motors are off
GROUND_EPS_M = 0.02


class KinematicState(NamedTuple):
    """Truth of N vehicles."""

    pos_ned_m: np.ndarray  # (N, 3) common NED frame
    vel_ned_mps: np.ndarray  # (N, 3)
    accel_ned_mps2: np.ndarray  # (N, 3) last step's acceleration (for attitude)
    yaw_rad: np.ndarray  # (N,) heading, 0 = north, clockwise positive
    on_ground: np.ndarray  # (N,) bool, in contact with the ground


class Command(NamedTuple):
    """What each vehicle's controller asks for this step."""

    vel_ned_mps: np.ndarray  # (N, 3) desired velocity
    yaw_rad: np.ndarray  # (N,) desired heading; NaN keeps the current one
    motors_on: np.ndarray  # (N,) bool; False = free fall
    ground_down_m: np.ndarray  # (N,) down coordinate of the ground under each vehicle


class Limits(NamedTuple):
    """Per-vehicle limits (PX4 MPC_* parameters), each (N,)."""

    xy_vel_max_mps: np.ndarray
    z_vel_max_up_mps: np.ndarray
    z_vel_max_dn_mps: np.ndarray
    acc_hor_mps2: np.ndarray
    acc_up_mps2: np.ndarray
    acc_dn_mps2: np.ndarray
    yaw_rate_max_rps: np.ndarray


def _limit_norm_xy(v: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale the (N, 2) rows of v down to a norm of at most limit (N,)."""
    norm = np.linalg.norm(v, axis=1)
    scale = np.where(norm > limit, limit / np.maximum(norm, 1e-9), 1.0)
    return v * scale[:, None]


def step(state: KinematicState, cmd: Command, limits: Limits, dt_s: float) -> KinematicState:
    """Advance all vehicles by dt_s: speed limits, first-order velocity lag with acceleration limits,
    free fall with the motors off, ground contact, and a rate-limited yaw."""
    vel = state.vel_ned_mps
    target = cmd.vel_ned_mps.copy()
    target[:, :2] = _limit_norm_xy(target[:, :2], limits.xy_vel_max_mps)
    target[:, 2] = np.clip(target[:, 2], -limits.z_vel_max_up_mps, limits.z_vel_max_dn_mps)
    accel = (target - vel) / max(VELOCITY_LAG_S, dt_s)
    accel[:, :2] = _limit_norm_xy(accel[:, :2], limits.acc_hor_mps2)
    accel[:, 2] = np.clip(accel[:, 2], -limits.acc_up_mps2, limits.acc_dn_mps2)
    falling = ~cmd.motors_on
    accel[falling, :2] = -AIR_DRAG_PER_S * vel[falling, :2]
    accel[falling, 2] = GRAVITY_MPS2
    new_vel = vel + accel * dt_s
    new_pos = state.pos_ned_m + 0.5 * (vel + new_vel) * dt_s

    ground = new_pos[:, 2] >= cmd.ground_down_m - GROUND_EPS_M
    ground &= new_vel[:, 2] >= 0.0
    new_pos[ground, 2] = cmd.ground_down_m[ground]
    new_vel[ground] = 0.0

    yaw = state.yaw_rad
    want = np.where(np.isnan(cmd.yaw_rad), yaw, cmd.yaw_rad)
    err = (want - yaw + np.pi) % (2 * np.pi) - np.pi
    max_step = limits.yaw_rate_max_rps * dt_s
    new_yaw = yaw + np.where(cmd.motors_on & ~ground, np.clip(err, -max_step, max_step), 0.0)
    new_yaw = (new_yaw + np.pi) % (2 * np.pi) - np.pi
    return KinematicState(new_pos, new_vel, (new_vel - vel) / dt_s, new_yaw, ground)


def attitude_rad(state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (N,) a multicopter needs for its current horizontal acceleration (small-angle model)."""
    cos_y, sin_y = np.cos(state.yaw_rad), np.sin(state.yaw_rad)
    a_n, a_e = state.accel_ned_mps2[:, 0], state.accel_ned_mps2[:, 1]
    a_fwd = cos_y * a_n + sin_y * a_e
    a_right = -sin_y * a_n + cos_y * a_e
    airborne = ~state.on_ground
    pitch = np.where(airborne, -np.arctan2(a_fwd, GRAVITY_MPS2), 0.0)
    roll = np.where(airborne, np.arctan2(a_right, GRAVITY_MPS2), 0.0)
    return roll, pitch
