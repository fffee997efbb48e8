"""PX4 conventions the emulator reproduces: flight-mode encoding, parameters, protocol constants.

Sources: PX4 `px4_custom_mode.h` (main mode << 16 | sub mode << 24), PX4 parameter defaults (v1.14/1.15; the
velocity-controller ones as read back from PX4 SITL, tests/data/px4_sitl/params.json), and the measured MAVSDK 4.1
contract (/work/shared/notes/mavsdk4-contract.md).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

# (main mode, sub mode) of every PX4 mode the emulator knows, by PX4's own mode name.
MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_MODE_BY_PAIR = {pair: name for name, pair in MODES.items()}

#: Modes a MAVSDK/QGC user can select with DO_SET_MODE and the emulator flies.
SELECTABLE_MODES = frozenset({"POSCTL", "ALTCTL", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND", "AUTO.TAKEOFF", "OFFBOARD"})


def custom_mode(name: str) -> int:
    """HEARTBEAT.custom_mode of a PX4 mode name (e.g. "AUTO.LOITER" -> 0x03040000)."""
    main, sub = MODES[name]
    return (main << 16) | (sub << 24)


def mode_name(custom: int) -> str | None:
    """PX4 mode name of a HEARTBEAT.custom_mode, or None when unknown."""
    main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
    if main != 4:
        sub = 0
    return _MODE_BY_PAIR.get((main, sub))


def mode_from_set_mode(main: int, sub: int) -> str | None:
    """Mode name requested by DO_SET_MODE param2 (main) / param3 (sub); AUTO without sub means LOITER."""
    if main == 4 and sub == 0:
        sub = 3
    return _MODE_BY_PAIR.get((main, sub if main == 4 else 0))


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """A PX4 parameter: default value and MAVLink type (REAL32 or INT32, sent bytewise)."""

    default: float | int
    is_int: bool = False


PARAMS: dict[str, ParamSpec] = {
    "MIS_TAKEOFF_ALT": ParamSpec(2.5),
    "MPC_TKO_SPEED": ParamSpec(1.5),
    "MPC_LAND_SPEED": ParamSpec(0.7),
    "MPC_XY_VEL_MAX": ParamSpec(12.0),
    "MPC_XY_CRUISE": ParamSpec(5.0),
    "MPC_Z_VEL_MAX_UP": ParamSpec(3.0),
    "MPC_Z_VEL_MAX_DN": ParamSpec(1.5),
    "MPC_ACC_HOR": ParamSpec(3.0),
    "MPC_ACC_UP_MAX": ParamSpec(4.0),
    "MPC_ACC_DOWN_MAX": ParamSpec(3.0),
    "MPC_YAWRAUTO_MAX": ParamSpec(45.0),
    # Position gains, velocity controller and attitude limits (the "px4" response, sim_stub/kinematics.py).
    "MPC_XY_P": ParamSpec(0.95),
    "MPC_Z_P": ParamSpec(1.0),
    "MPC_XY_VEL_P_ACC": ParamSpec(1.8),
    "MPC_XY_VEL_I_ACC": ParamSpec(0.4),
    "MPC_XY_VEL_D_ACC": ParamSpec(0.2),
    "MPC_Z_VEL_P_ACC": ParamSpec(4.0),
    "MPC_Z_VEL_I_ACC": ParamSpec(2.0),
    "MPC_Z_VEL_D_ACC": ParamSpec(0.0),
    "MPC_TILTMAX_AIR": ParamSpec(45.0),
    "MPC_THR_HOVER": ParamSpec(0.5),
    "MPC_THR_MIN": ParamSpec(0.12),
    "MPC_THR_MAX": ParamSpec(1.0),
    "MC_ROLLRATE_MAX": ParamSpec(220.0),
    "MC_PITCHRATE_MAX": ParamSpec(220.0),
    "COM_OF_LOSS_T": ParamSpec(1.0),
    "COM_OBL_RC_ACT": ParamSpec(5, is_int=True),
    "COM_DISARM_LAND": ParamSpec(2.0),
    "COM_DISARM_PRFLT": ParamSpec(10.0),
    "COM_LOW_BAT_ACT": ParamSpec(3, is_int=True),
    "BAT_LOW_THR": ParamSpec(0.15),
    "BAT_CRIT_THR": ParamSpec(0.07),
    "BAT_EMERGEN_THR": ParamSpec(0.05),
    "RTL_RETURN_ALT": ParamSpec(60.0),
    "RTL_DESCEND_ALT": ParamSpec(30.0),
    "NAV_ACC_RAD": ParamSpec(2.0),
    "NAV_MC_ALT_RAD": ParamSpec(0.8),
    "RTL_MIN_DIST": ParamSpec(10.0),
    "RTL_CONE_ANG": ParamSpec(45, is_int=True),
    "MAV_SYS_ID": ParamSpec(1, is_int=True),
    "SYS_AUTOSTART": ParamSpec(10040, is_int=True),
}
PARAM_NAMES: tuple[str, ...] = tuple(PARAMS)

#: COM_OBL_RC_ACT values (PX4): what to do after offboard loss.
OFFBOARD_LOSS_MODES = {0: "POSCTL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}


def param_to_wire(value: float, is_int: bool) -> float:
    """PARAM_VALUE.param_value: floats as is, PX4 int32 parameters bytewise in the float."""
    if is_int:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def param_from_wire(raw: float, param_type: int) -> float | int:
    """Decode PARAM_SET.param_value sent with `param_type` (bytewise for integer types, as PX4/MAVSDK do)."""
    if param_type in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64):
        return float(raw)
    return struct.unpack("<i", struct.pack("<f", raw))[0]


# COMMAND_ACK results.
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

#: COMPONENT_ARM_DISARM param2 magic that forces the action (kill when disarming).
FORCE_MAGIC = 21196

# SYS_STATUS sensor bits.
SENSOR_GYRO = 0x1
SENSOR_ACCEL = 0x2
SENSOR_MAG = 0x4
SENSOR_BARO = 0x8
SENSOR_GPS = 0x20
SENSOR_MOTORS = 0x8000
SENSOR_AHRS = 0x200000
SENSOR_BATTERY = 0x2000000
SENSOR_PREARM = 0x10000000
SENSORS_PRESENT = (
    SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_GPS | SENSOR_MOTORS | SENSOR_AHRS
    | SENSOR_BATTERY | SENSOR_PREARM
)

#: AUTOPILOT_VERSION: PX4 1.15.0 official release, capabilities PX4 advertises.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
