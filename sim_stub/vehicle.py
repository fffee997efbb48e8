"""One emulated PX4 quadcopter: commander (arming, modes, failsafes), navigator and the MAVLink command side.

The vehicle never touches sockets or clocks: the swarm feeds it messages and the time, reads its outputs
(packed MAVLink frames via `send`) and asks it each tick for a velocity command (`control`), which the swarm's
kinematics turn into motion through the vehicle's velocity response (sim_stub/kinematics.py). Like PX4's navigator
it works on its *estimated* position and velocity (`observe`; truth plus the estimate errors, when those are on).
Positions here are in the vehicle's own local NED frame (origin at its boot position, as PX4's EKF origin).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_stub import px4
from sim_stub.geo import LocalFrame
from sim_stub.kinematics import DEFAULT_RESPONSE

# Position error -> velocity of the "fast" response's vehicles; "px4" ones use PX4's MPC_XY_P / MPC_Z_P (the
# slower PX4 velocity loop overshoots a take-off by ~0.8 m with the take-off gain below).
HOLD_GAIN_PER_S = 1.0  # position-holding modes
TAKEOFF_GAIN_PER_S = 2.0  # height error -> climb rate near the takeoff altitude (capped by MPC_TKO_SPEED)
ARRIVED_M = 0.15
LAND_BRAKE_DELAY_S = 0.6  # PX4's land point: braking distance's delay term (accel_delay_max / jerk = 0.6)
LAND_FAST_ABOVE_M = 10.0  # PX4 descends at MPC_Z_VEL_MAX_DN above this height, MPC_LAND_SPEED below
SEV_INFO, SEV_WARNING, SEV_CRITICAL = 6, 4, 2
# PX4 keeps correcting its home altitude after take-off (tests/data/px4_sitl/homealt.csv, events.csv HOME rows):
# HOME_POSITION (sent every 2 s) moves by up to ~1 m per message for ~2 minutes, so relative_alt jumps; the
# vehicle's own altitude estimate (GLOBAL_POSITION_INT.alt) does not.
HOME_ALT_STEP_S = 2.0
HOME_ALT_STEP_SIGMA_M = 0.6
HOME_ALT_MAX_ERROR_M = 1.2
HOME_ALT_CORRECTION_S = 120.0
#: Modes PX4 returns to after "Disarmed by landing" (its user intention: the last of these selected).
USER_MODES = frozenset({"POSCTL", "ALTCTL", "AUTO.LOITER", "OFFBOARD"})

Log = Callable[[int, str], None]  # (system_id, line)
HEALTH_DENIAL = "Arming denied: Resolve system health failures first"  # PX4's wording, TEMPORARILY_REJECTED


def _int(value: float) -> int:
    """A command parameter as int; NaN (unset) is 0."""
    return 0 if math.isnan(value) else int(value)


@dataclass
class Setpoint:
    """Last SET_POSITION_TARGET_LOCAL_NED, decoded per its type_mask (None = ignored field)."""

    pos_m: np.ndarray | None
    vel_mps: np.ndarray | None
    yaw_rad: float
    time_s: float


class Streams(Protocol):
    """The vehicle's telemetry scheduler (see sim_stub.telemetry)."""

    def request(self, msg_id: int, now_s: float) -> bool: ...
    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool: ...


class _NoStreams:
    def request(self, msg_id: int, now_s: float) -> bool:
        return False

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        return False


NO_STREAMS = _NoStreams()


@dataclass(frozen=True, slots=True)
class Report:
    """What the vehicle's estimator reports: local NED (m, m/s), geodetic, attitude (rad)."""

    pos_local_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0


@dataclass
class Faults:
    """Vehicle-side faults (link faults live in the swarm's transport)."""

    gps_lost: bool = False
    arming_refusal: str | None = None  # a failing pre-arm check, as PX4 would word it
    telemetry_frozen: bool = False


@dataclass
class Outputs:
    """What the controller wants this tick, in the vehicle's local NED frame."""

    vel_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = math.nan
    motors_on: bool = False
    # An auto mode's setpoint, which PX4 shapes with acceleration-limited trajectories (MPC_ACC_HOR, ...);
    # offboard setpoints go to the velocity controller as they are.
    shaped: bool = False


class Vehicle:
    """PX4 commander/navigator state machine for one vehicle."""

    def __init__(
        self, system_id: int, frame: LocalFrame, send: Callable[[mavlink.MAVLink_message], None], log: Log,
        params: dict[str, float | int] | None = None, boot_time_s: float = 0.0, gps_lock_delay_s: float = 0.0,
        response: str = DEFAULT_RESPONSE, rng: random.Random | None = None,
    ) -> None:
        self.system_id = system_id
        self._rng = rng or random.Random()  # the home-altitude corrections
        self.response = response  # the velocity response the swarm's kinematics give this vehicle
        self.frame = frame
        self.streams: Streams = NO_STREAMS
        self._send = send
        self._log = log
        self.params: dict[str, float | int] = {n: s.default for n, s in px4.PARAMS.items()}
        self.params["MAV_SYS_ID"] = system_id
        for name, value in (params or {}).items():  # typed as PX4 declares them (CLI values arrive as floats)
            self.params[name] = int(value) if px4.PARAMS[name].is_int else float(value)
        self.params_version = 0  # counts parameter changes (the swarm caches limits derived from them)
        self.faults = Faults()
        self.battery_remaining = 1.0  # fraction
        self.reset(boot_time_s, gps_lock_delay_s)

    def reset(self, boot_time_s: float, gps_lock_delay_s: float = 0.0) -> None:
        """Boot (or reboot): disarmed, HOLD, no home until GPS lock; parameters persist."""
        self.boot_time_s = boot_time_s
        self.gps_lock_time_s = boot_time_s + gps_lock_delay_s
        self.armed = False
        self.mode = "AUTO.LOITER"
        self.user_mode = "AUTO.LOITER"  # the mode PX4 reverts to after landing (see USER_MODES)
        self.home_alt_error_m = 0.0  # the reported home altitude's current correction error
        self.takeoff_time_s: float | None = None  # when the vehicle left the ground (home corrections run)
        self._next_home_step_s = 0.0
        self.home_local_m: np.ndarray | None = None
        self.setpoint: Setpoint | None = None
        self.setpoints_received = 0
        self.target_local_m: np.ndarray | None = None  # hold/reposition/takeoff/land target
        self.cruise_mps: float | None = None
        self.rtl_phase = ""
        self.rtl_return_down_m: float | None = None
        self.armed_time_s = 0.0
        self.has_flown = False
        self.landed_since_s: float | None = None
        self.reboot_requested = False
        self.failsafe: str | None = None  # the active failsafe, until disarmed
        self.out = Outputs()
        self.pos_local_m = np.zeros(3)
        self.vel_ned_mps = np.zeros(3)
        self.yaw_rad = 0.0
        self.on_ground = True
        self.report = Report()

    # ---- state seen by telemetry / truth -------------------------------------------------------------
    def gps_ok(self, now_s: float) -> bool:
        """3D fix (after the boot delay, and unless the GPS-loss fault is active)."""
        return now_s >= self.gps_lock_time_s and not self.faults.gps_lost

    @property
    def landed(self) -> bool:
        return self.on_ground and not (self.out.motors_on and self.out.vel_ned_mps[2] < 0)

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "AUTO.TAKEOFF":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "AUTO.LAND" or self.rtl_phase == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def home_amsl_m(self) -> float:
        """Altitude of home above mean sea level (the boot altitude before home is set)."""
        if self.home_local_m is None:
            return self.frame.origin.alt_m
        return self.frame.amsl_m(float(self.home_local_m[2]))

    def reported_home_amsl_m(self) -> float:
        """Home altitude AMSL as PX4 reports it (HOME_POSITION, relative_alt): with its correction error."""
        return self.home_amsl_m() + self.home_alt_error_m

    def prearm_failure(self, now_s: float) -> str | None:
        """Why arming would be refused now (PX4-like wording), or None."""
        if not self.gps_ok(now_s):
            return "Arming denied: no GPS lock (3D fix required)"
        if self.home_local_m is None:
            return "Arming denied: home position not set"
        if self.faults.arming_refusal:
            return f"Arming denied: {self.faults.arming_refusal}"
        if self.battery_remaining < float(self.params["BAT_CRIT_THR"]):
            return "Arming denied: low battery"
        if self.mode == "OFFBOARD" and not self._setpoint_fresh(now_s):
            return HEALTH_DENIAL  # PX4 left in OFFBOARD (e.g. after a landing) with no offboard signal
        return None

    # ---- helpers -------------------------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT and log it."""
        self._send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))
        self._log(self.system_id, text)

    def _set_mode(self, mode: str, now_s: float) -> None:
        if mode != self.mode:
            self._log(self.system_id, f"mode {self.mode} -> {mode}")
        self.mode = mode
        if mode in USER_MODES:
            self.user_mode = mode
        self.rtl_phase = "climb" if mode == "AUTO.RTL" else ""
        self.rtl_return_down_m = None  # computed when the return starts
        if mode in ("AUTO.LOITER", "POSCTL", "ALTCTL", "AUTO.LAND"):
            self.target_local_m = self.pos_local_m.copy()
            self.cruise_mps = None
        if mode == "AUTO.LAND":
            self.target_local_m[:2] += self._braking_ne_m()

    def _braking_ne_m(self) -> np.ndarray:
        """(2,) PX4's land point offset (``Navigator::preproject_stop_point``, called by ``Land::on_activation``):
        the braking distance ``v (v / (2 MPC_ACC_HOR) + 0.6 s)`` (TrajMath's computeBrakingDistanceFromVelocity
        with a delay acceleration of 0.6 x the jerk, so 0.6 s whatever MPC_JERK_AUTO is) along the estimated
        horizontal velocity: a vehicle landing in motion does not turn back to where the command found it."""
        vel = np.nan_to_num(np.asarray(self.vel_ned_mps, dtype=float)[:2])
        speed = float(np.linalg.norm(vel))
        if speed < 1e-6:
            return np.zeros(2)
        return vel * (speed / (2.0 * float(self.params["MPC_ACC_HOR"])) + LAND_BRAKE_DELAY_S)

    def _failsafe(self, reason: str, mode: str, now_s: float, severity: int = SEV_CRITICAL) -> None:
        self.statustext(severity, reason)
        self.failsafe = reason
        self._set_mode(mode, now_s)

    def _disarm(self, reason: str) -> None:
        self.armed = False
        self.failsafe = None
        self.out = Outputs()
        self._log(self.system_id, f"disarmed ({reason})")

    def _ack(self, command: int, result: int, sender: tuple[int, int]) -> None:
        self._send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, sender[0], sender[1]))

    # ---- incoming MAVLink ----------------------------------------------------------------------------
    def targets_me(self, msg: mavlink.MAVLink_message) -> bool:
        """True when a message with target fields is for this vehicle (or broadcast)."""
        target = getattr(msg, "target_system", 0)
        comp = getattr(msg, "target_component", 0)
        return target in (0, self.system_id) and comp in (0, 1)

    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> bool:
        """Process one message from a ground station. Returns False when it is not for this vehicle."""
        if not self.targets_me(msg):
            return False
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, now_s)
        elif kind == "COMMAND_LONG":
            self._on_command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6, msg.param7), sender, now_s)
        elif kind == "COMMAND_INT":
            self._on_command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7,
                                           msg.y * 1e-7, msg.z), sender, now_s)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            self._on_param(msg)
        elif kind == "PING" and msg.target_system == 0:
            self._send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, sender[0], sender[1]))
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(mavlink.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1))
        return True

    def _on_setpoint(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        if msg.coordinate_frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            return  # PX4 ignores other frames
        mask = msg.type_mask
        pos = None
        if mask & 0b111 != 0b111 and not (math.isnan(msg.x) and math.isnan(msg.y) and math.isnan(msg.z)):
            pos = np.array([msg.x, msg.y, msg.z])
        vel = None
        if mask & 0b111000 != 0b111000:  # PX4: a NaN velocity component is not controlled
            vn, ve, vd = (0.0 if math.isnan(c) else c for c in (msg.vx, msg.vy, msg.vz))
            if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
                c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
                vn, ve = c * vn - s * ve, s * vn + c * ve
            vel = np.array([vn, ve, vd])
        yaw = math.nan if mask & 0x400 else float(msg.yaw)
        if pos is None and vel is None:
            return
        self.setpoint = Setpoint(pos, vel, yaw, now_s)
        self.setpoints_received += 1

    def _setpoint_fresh(self, now_s: float) -> bool:
        return self.setpoint is not None and now_s - self.setpoint.time_s <= float(self.params["COM_OF_LOSS_T"])

    def _on_command(self, command: int, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> None:
        handler = _COMMANDS.get(command)
        try:
            result = handler(self, p, sender, now_s) if handler else px4.UNSUPPORTED
        except (ValueError, TypeError, ArithmeticError) as exc:  # malformed parameters
            self._log(self.system_id, f"command {command} failed: {exc}")
            result = px4.FAILED
        if result is not None:
            self._ack(command, result, sender)

    def _cmd_arm(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        forced = _int(p[1]) == px4.FORCE_MAGIC
        if _int(p[0]) == 1:
            if self.armed:
                return px4.ACCEPTED
            reason = None if forced else self.prearm_failure(now_s)
            if reason:
                self.statustext(SEV_CRITICAL, reason)
                return px4.TEMPORARILY_REJECTED if reason == HEALTH_DENIAL else px4.DENIED
            self.armed = True
            self.armed_time_s = now_s
            self.has_flown = False
            self.landed_since_s = None
            self.home_local_m = self.pos_local_m.copy()
            self.home_alt_error_m = 0.0
            self.takeoff_time_s = None
            self.statustext(SEV_INFO, "Armed by external command")
            return px4.ACCEPTED
        if not self.armed:
            return px4.ACCEPTED
        if not self.landed and not forced:
            self.statustext(SEV_CRITICAL, "Disarming denied: not landed")
            return px4.TEMPORARILY_REJECTED
        if forced and not self.landed:
            self.statustext(SEV_CRITICAL, "Kill switch engaged: motors off")
        else:
            self.statustext(SEV_INFO, "Disarmed by external command")
        self._disarm("forced" if forced else "command")
        return px4.ACCEPTED

    def _cmd_takeoff(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        # Like PX4 (user mode intention), a disarmed vehicle switches to TAKEOFF too and climbs once armed.
        if self.home_local_m is None or not self.gps_ok(now_s):
            self.statustext(SEV_CRITICAL, "Takeoff denied: no global position")
            return px4.TEMPORARILY_REJECTED
        alt_m = float(self.params["MIS_TAKEOFF_ALT"])
        if not math.isnan(p[6]):  # param7 is an AMSL altitude in PX4
            alt_m = max(p[6] - self.home_amsl_m(), 1.0)
        elif self.armed:
            self.statustext(SEV_INFO, f"Using default takeoff altitude: {alt_m:g} m")
        self._set_mode("AUTO.TAKEOFF", now_s)
        self.target_local_m = np.array([self.pos_local_m[0], self.pos_local_m[1],
                                        self.home_local_m[2] - alt_m])
        return px4.ACCEPTED

    def _cmd_land(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        self.statustext(SEV_INFO, "Landing at current position")
        self._set_mode("AUTO.LAND", now_s)
        return px4.ACCEPTED

    def _cmd_rtl(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        result = self._request_mode("AUTO.RTL", now_s)
        if result == px4.ACCEPTED:
            self.statustext(SEV_INFO, "Returning to launch")
        return result

    def _cmd_set_mode(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        """PX4 answers every DO_SET_MODE twice: ACCEPTED at once, then the real result (tests/data/px4_sitl)."""
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, px4.ACCEPTED, sender)
        if not _int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return px4.UNSUPPORTED
        mode = px4.mode_from_set_mode(_int(p[1]), _int(p[2]))
        if mode is None or mode not in px4.SELECTABLE_MODES:
            self.statustext(SEV_CRITICAL, "Mode switch rejected: mode not available")
            return px4.DENIED
        if mode == "AUTO.TAKEOFF":
            return self._cmd_takeoff((math.nan,) * 7, sender, now_s)
        return self._request_mode(mode, now_s)

    def _request_mode(self, mode: str, now_s: float) -> int:
        if mode == "OFFBOARD" and not self._setpoint_fresh(now_s):
            self.statustext(SEV_CRITICAL, "Switching to Offboard is currently not available")
            return px4.TEMPORARILY_REJECTED
        if mode == "AUTO.RTL" and (self.home_local_m is None or not self.gps_ok(now_s)):
            self.statustext(SEV_CRITICAL, "Switching to Return is currently not available")
            return px4.TEMPORARILY_REJECTED
        if mode != "AUTO.LAND" and mode != self.mode and not self.gps_ok(now_s) and not self.on_ground:
            self.statustext(SEV_CRITICAL, "Mode switch rejected: no global position")
            return px4.TEMPORARILY_REJECTED
        self._set_mode(mode, now_s)
        return px4.ACCEPTED

    def _cmd_reposition(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        if not self.gps_ok(now_s) or not self.armed or self.landed:
            return px4.TEMPORARILY_REJECTED
        target = self.frame.to_local_m(p[4], p[5], 0.0 if math.isnan(p[6]) else p[6])
        if math.isnan(p[6]):
            target[2] = self.pos_local_m[2]
        self._set_mode("AUTO.LOITER", now_s)
        self.target_local_m = target
        self.cruise_mps = p[0] if p[0] > 0 else None
        return px4.ACCEPTED

    def _cmd_change_speed(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        if p[1] > 0:  # NaN compares False
            self.cruise_mps = p[1]
        return px4.ACCEPTED

    def _cmd_terminate(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        if _int(p[0]) == 1:
            self.statustext(SEV_CRITICAL, "Flight termination active")
            self._disarm("flight termination")
        return px4.ACCEPTED

    def _cmd_reboot(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int | None:
        if _int(p[0]) != 1:
            return px4.UNSUPPORTED
        if self.armed:
            return px4.DENIED
        self._ack(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, px4.ACCEPTED, sender)
        self.reboot_requested = True
        return None

    def _cmd_request_message(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        return px4.ACCEPTED if self.streams.request(_int(p[0]), now_s) else px4.DENIED

    def _cmd_message_interval(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        return px4.ACCEPTED if self.streams.set_interval(_int(p[0]), p[1], now_s) else px4.DENIED

    def _cmd_capabilities(self, p: tuple[float, ...], sender: tuple[int, int], now_s: float) -> int:
        self.streams.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_s)
        return px4.ACCEPTED

    # ---- parameters ----------------------------------------------------------------------------------
    def param_value_message(self, name: str) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE for one parameter (PX4 int32 bytewise)."""
        spec = px4.PARAMS[name]
        kind = mavlink.MAV_PARAM_TYPE_INT32 if spec.is_int else mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(
            name.encode(), px4.param_to_wire(self.params[name], spec.is_int), kind,
            len(px4.PARAM_NAMES), px4.PARAM_NAMES.index(name))

    def _on_param(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in px4.PARAM_NAMES:
                self._send(self.param_value_message(name))
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ" and name not in px4.PARAMS and 0 <= msg.param_index < len(px4.PARAM_NAMES):
            name = px4.PARAM_NAMES[msg.param_index]
        if name not in px4.PARAMS:
            return  # PX4 stays silent about unknown parameters
        if kind == "PARAM_SET":
            self.set_param(name, px4.param_from_wire(msg.param_value, msg.param_type))
        self._send(self.param_value_message(name))

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter (typed as PX4 declares it) and log it."""
        spec = px4.PARAMS[name]
        self.params[name] = int(value) if spec.is_int else float(value)
        self.params_version += 1
        self._log(self.system_id, f"param {name} = {self.params[name]}")

    # ---- per-tick control ----------------------------------------------------------------------------
    def observe(self, pos_local_m: np.ndarray, vel_ned_mps: np.ndarray, yaw_rad: float, on_ground: bool,
                report: Report) -> None:
        """Take this tick's estimated position and velocity (local NED; the truth when estimate errors are off),
        ground contact, and what telemetry reports (unless frozen)."""
        self.pos_local_m, self.vel_ned_mps, self.yaw_rad, self.on_ground = pos_local_m, vel_ned_mps, yaw_rad, on_ground
        if not self.faults.telemetry_frozen:
            self.report = report

    def control(self, now_s: float) -> Outputs:
        """Home at GPS lock, failsafes, auto-disarm, then this tick's velocity command for the current mode."""
        if self.home_local_m is None and self.gps_ok(now_s):
            self.home_local_m = self.pos_local_m.copy()
            self._log(self.system_id, "GPS lock, home set")
        if not self.armed:
            self.out = Outputs()
            return self.out
        self._failsafes(now_s)
        if not self.armed:
            return self.out
        vel, yaw = self._mode_velocity(now_s)
        self.out = Outputs(vel, yaw, True, shaped=self.mode != "OFFBOARD")
        if not self.on_ground and not self.has_flown:
            self.has_flown = True
            self.takeoff_time_s = self._next_home_step_s = now_s
            self.statustext(SEV_INFO, "Takeoff detected")
        self._correct_home_altitude(now_s)
        self._auto_disarm(now_s)
        return self.out

    def _correct_home_altitude(self, now_s: float) -> None:
        """PX4's home-altitude corrections after take-off: a bounded random walk, one step per HOME_POSITION."""
        start = self.takeoff_time_s
        if start is None or now_s - start > HOME_ALT_CORRECTION_S or now_s < self._next_home_step_s:
            return
        self._next_home_step_s = now_s + HOME_ALT_STEP_S
        step = self._rng.gauss(0.0, HOME_ALT_STEP_SIGMA_M)
        self.home_alt_error_m = max(-HOME_ALT_MAX_ERROR_M, min(HOME_ALT_MAX_ERROR_M, self.home_alt_error_m + step))

    def _failsafes(self, now_s: float) -> None:
        params = self.params
        if self.mode == "OFFBOARD" and not self._setpoint_fresh(now_s):
            action = px4.OFFBOARD_LOSS_MODES.get(int(params["COM_OBL_RC_ACT"]), "AUTO.LOITER")
            if action in ("POSCTL", "ALTCTL"):  # manual modes need RC; there is none: PX4 falls back to Return
                action = "AUTO.RTL"
            label = {"AUTO.LOITER": "Hold", "AUTO.LAND": "Land", "AUTO.RTL": "Return"}[action]
            self._failsafe(f"Failsafe: offboard lost, switching to {label}", action, now_s, SEV_WARNING)
        if self.on_ground or self.mode == "AUTO.LAND":
            return
        if self.faults.gps_lost:
            self._failsafe("Failsafe: GPS lost, no global position, landing", "AUTO.LAND", now_s)
        elif self.battery_remaining < float(params["BAT_EMERGEN_THR"]):
            self._failsafe("Emergency battery level! Landing", "AUTO.LAND", now_s)
        elif self.battery_remaining < float(params["BAT_CRIT_THR"]) and self.mode != "AUTO.RTL":
            action = int(params["COM_LOW_BAT_ACT"])
            if action in (1, 3) and self.home_local_m is not None:
                self._failsafe("Critical battery level! Returning to launch", "AUTO.RTL", now_s)
            elif action == 2:
                self._failsafe("Critical battery level! Landing", "AUTO.LAND", now_s)

    def _auto_disarm(self, now_s: float) -> None:
        if not self.landed:
            self.landed_since_s = None
            return
        if self.landed_since_s is None:
            self.landed_since_s = now_s
            if self.has_flown:
                self.statustext(SEV_INFO, "Landing detected")
        if self.has_flown and now_s - self.landed_since_s >= float(self.params["COM_DISARM_LAND"]):
            self.statustext(SEV_INFO, "Disarmed by landing")
            self._disarm("landed")
            if self.mode != self.user_mode:  # PX4 reverts to the user's mode (OFFBOARD after an offboard flight)
                self._set_mode(self.user_mode, now_s)
        elif not self.has_flown and now_s - self.armed_time_s >= float(self.params["COM_DISARM_PRFLT"]):
            self.statustext(SEV_INFO, "Disarmed by auto preflight disarming")
            self._disarm("preflight timeout")

    def _gains(self) -> tuple[float, float]:
        """Position gains (horizontal, vertical) in 1/s: PX4's MPC_XY_P / MPC_Z_P for "px4" vehicles."""
        if self.response == "px4":
            return float(self.params["MPC_XY_P"]), float(self.params["MPC_Z_P"])
        return HOLD_GAIN_PER_S, HOLD_GAIN_PER_S

    def _towards(self, target: np.ndarray, speed_mps: float) -> np.ndarray:
        """Velocity that brings the vehicle to target (local NED) and stops there."""
        err = target - self.pos_local_m
        if not np.isfinite(err).all():
            err = np.nan_to_num(err)  # NaN target axes are not position-controlled
        gain_xy, gain_z = self._gains()
        vel = err * np.array([gain_xy, gain_xy, gain_z])
        xy = vel[:2]
        speed = math.sqrt(xy.dot(xy))  # np.linalg.norm's own sum, without its overhead
        if speed > speed_mps:
            vel[:2] *= speed_mps / speed
        return vel

    def _mode_velocity(self, now_s: float) -> tuple[np.ndarray, float]:
        cruise = self.cruise_mps or float(self.params["MPC_XY_CRUISE"])
        mode = self.mode
        if mode == "OFFBOARD" and self.setpoint is not None:
            sp = self.setpoint
            vel = np.zeros(3) if sp.vel_mps is None else sp.vel_mps.copy()
            if sp.pos_m is not None:
                vel = vel + self._towards(sp.pos_m, float(self.params["MPC_XY_VEL_MAX"]))
            if self.on_ground and vel[2] >= 0:
                return np.zeros(3), math.nan
            return vel, sp.yaw_rad
        if mode == "AUTO.TAKEOFF" and self.target_local_m is not None:
            target = self.target_local_m
            below_m = float(self.pos_local_m[2] - target[2])
            vel = self._towards(target, cruise)
            gain = self._gains()[1] if self.response == "px4" else TAKEOFF_GAIN_PER_S
            vel[2] = -min(float(self.params["MPC_TKO_SPEED"]), max(gain * below_m, 0.0))
            if below_m < ARRIVED_M:  # PX4 switches 0.8 m (NAV_MC_ALT_RAD) below already (sim_stub/README.md)
                self._set_mode("AUTO.LOITER", now_s)
                self.target_local_m = target
            return vel, math.nan
        if mode == "AUTO.LAND":
            return self._land_velocity(), math.nan
        if mode == "AUTO.RTL":
            return self._rtl_velocity(cruise), math.nan
        if self.target_local_m is None or self.on_ground:
            return np.zeros(3), math.nan
        return self._towards(self.target_local_m, cruise), math.nan

    def _land_velocity(self) -> np.ndarray:
        target = self.target_local_m if self.target_local_m is not None else self.pos_local_m
        vel = self._towards(target, float(self.params["MPC_XY_CRUISE"]))
        height = (self.home_local_m[2] if self.home_local_m is not None else 0.0) - self.pos_local_m[2]
        fast = height > LAND_FAST_ABOVE_M
        vel[2] = float(self.params["MPC_Z_VEL_MAX_DN"] if fast else self.params["MPC_LAND_SPEED"])
        return vel

    def _return_down_m(self, home: np.ndarray) -> float:
        """Local down of the return altitude, as PX4's RtlDirect computes it: within NAV_ACC_RAD of home
        2 x NAV_MC_ALT_RAD above it, within RTL_MIN_DIST the RTL_CONE_ANG cone, else RTL_RETURN_ALT; never below
        the current altitude."""
        p = self.params
        dist_m = float(np.linalg.norm(self.pos_local_m[:2] - home[:2]))
        max_up, min_up = float(p["RTL_RETURN_ALT"]), 2.0 * float(p["NAV_MC_ALT_RAD"])
        if dist_m <= float(p["NAV_ACC_RAD"]):
            up = min_up
        else:
            up = max_up
            if dist_m <= float(p["RTL_MIN_DIST"]):
                cone_rad = math.radians(min(max(float(p["RTL_CONE_ANG"]), 1.0), 89.0))
                up = min(max_up, dist_m / math.tan(cone_rad))
            up = max(up, min_up)
        return min(home[2] - min(up, max_up), float(self.pos_local_m[2]))

    def _rtl_velocity(self, cruise: float) -> np.ndarray:
        home = self.home_local_m if self.home_local_m is not None else self.pos_local_m
        if self.rtl_phase == "climb" and self.rtl_return_down_m is None:
            # PX4's RtlDirect sets the climb's setpoint once, on entering the climb: the position then, at the
            # return altitude; the position loop holds it (it does not follow the vehicle as it climbs)
            self.rtl_return_down_m = self._return_down_m(home)
            self.target_local_m = np.array([self.pos_local_m[0], self.pos_local_m[1], self.rtl_return_down_m])
        return_down = self.rtl_return_down_m if self.rtl_return_down_m is not None else float(self.pos_local_m[2])
        if self.rtl_phase == "climb" and (abs(self.pos_local_m[2] - self.target_local_m[2]) < 0.5
                                          or self.pos_local_m[2] <= return_down):
            self.rtl_phase = "return"
        if self.rtl_phase == "return":
            self.target_local_m = np.array([home[0], home[1], min(return_down, self.target_local_m[2])])
            if float(np.linalg.norm(self.pos_local_m[:2] - home[:2])) < float(self.params["NAV_ACC_RAD"]) / 4:
                self.rtl_phase = "land"
                self.statustext(SEV_INFO, "RTL: land at destination")
                self.target_local_m = np.array([home[0], home[1], home[2]])
        if self.rtl_phase == "land":
            return self._land_velocity()
        return self._towards(self.target_local_m, cruise)


_COMMANDS: dict[int, Callable[..., int | None]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Vehicle._cmd_arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: Vehicle._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: Vehicle._cmd_land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: Vehicle._cmd_rtl,
    mavlink.MAV_CMD_DO_SET_MODE: Vehicle._cmd_set_mode,
    mavlink.MAV_CMD_DO_REPOSITION: Vehicle._cmd_reposition,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: Vehicle._cmd_change_speed,
    mavlink.MAV_CMD_DO_FLIGHTTERMINATION: Vehicle._cmd_terminate,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: Vehicle._cmd_reboot,
    mavlink.MAV_CMD_REQUEST_MESSAGE: Vehicle._cmd_request_message,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: Vehicle._cmd_message_interval,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Vehicle._cmd_capabilities,
}
