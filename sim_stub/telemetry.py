"""Telemetry of one vehicle: PX4-like streams, SET_MESSAGE_INTERVAL / REQUEST_MESSAGE, message encoders."""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sim_stub import px4
from sim_stub.vehicle import Vehicle

M = mavlink
Encoder = Callable[[Vehicle, float], "mavlink.MAVLink_message | None"]

#: Stream rates (Hz) per profile. "px4": PX4 SITL's API link as measured at the client, on the ground and in
#: offboard alike (tests/data/px4_sitl/rates.csv; PX4's configured rate where it measured slightly below it).
PROFILES: dict[str, dict[int, float]] = {
    "light": {
        M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
        M.MAVLINK_MSG_ID_ATTITUDE: 10.0, M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    },
    "px4": {
        M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 5.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
        M.MAVLINK_MSG_ID_ATTITUDE: 100.0, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: 7.8, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    },
}

BASE_MODE = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
             | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED)
CELLS = 4
CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.5


def _ms(v: Vehicle, now_s: float) -> int:
    return int((now_s - v.boot_time_s) * 1000) & 0xFFFFFFFF


def heartbeat(v: Vehicle, now_s: float) -> M.MAVLink_message:
    base = BASE_MODE | (M.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0)
    status = (M.MAV_STATE_CRITICAL if v.failsafe else M.MAV_STATE_ACTIVE) if v.armed else M.MAV_STATE_STANDBY
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, px4.custom_mode(v.mode),
                                       status, 3)


def sys_status(v: Vehicle, now_s: float) -> M.MAVLink_message:
    health = px4.SENSORS_PRESENT
    if not v.gps_ok(now_s):
        health &= ~px4.SENSOR_GPS
    if v.prearm_failure(now_s):
        health &= ~px4.SENSOR_PREARM
    return M.MAVLink_sys_status_message(px4.SENSORS_PRESENT, px4.SENSORS_PRESENT, health, 250,
                                        int(battery_voltage_v(v) * 1000), battery_current_ca(v),
                                        int(v.battery_remaining * 100), 0, 0, 0, 0, 0, 0)


def battery_voltage_v(v: Vehicle) -> float:
    return CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * v.battery_remaining)


def battery_current_ca(v: Vehicle) -> int:
    return 1500 if v.out.motors_on else 50


def battery_status(v: Vehicle, now_s: float) -> M.MAVLink_message:
    cell_mv = int(battery_voltage_v(v) / CELLS * 1000)
    voltages = [cell_mv] * CELLS + [0xFFFF] * (10 - CELLS)
    return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 0x7FFF, voltages,
                                            battery_current_ca(v), -1, -1, int(v.battery_remaining * 100))


# Hot streams: encoders return the field values in wire order (arrays flattened) for Framer.frame_fields.

def global_position_int(v: Vehicle, now_s: float) -> tuple | None:
    if not v.gps_ok(now_s):
        return None
    r = v.report
    vn, ve, vd = r.vel_ned_mps
    return (_ms(v, now_s), round(r.lat_deg * 1e7), round(r.lon_deg * 1e7), int(r.alt_m * 1000),
            int((r.alt_m - v.reported_home_amsl_m()) * 1000), int(vn * 100), int(ve * 100), int(vd * 100),
            int(math.degrees(r.yaw_rad) * 100) % 36000)


def local_position_ned(v: Vehicle, now_s: float) -> tuple | None:
    if not v.gps_ok(now_s):
        return None
    r = v.report
    return (_ms(v, now_s), *r.pos_local_m, *r.vel_ned_mps)


def attitude(v: Vehicle, now_s: float) -> tuple:
    r = v.report
    return (_ms(v, now_s), r.roll_rad, r.pitch_rad, r.yaw_rad, 0.0, 0.0, 0.0)


def attitude_quaternion(v: Vehicle, now_s: float) -> tuple:
    r = v.report
    cr, sr = math.cos(r.roll_rad / 2), math.sin(r.roll_rad / 2)
    cp, sp = math.cos(r.pitch_rad / 2), math.sin(r.pitch_rad / 2)
    cy, sy = math.cos(r.yaw_rad / 2), math.sin(r.yaw_rad / 2)
    return (_ms(v, now_s), cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def gps_raw_int(v: Vehicle, now_s: float) -> M.MAVLink_message:
    r = v.report
    ok = v.gps_ok(now_s)
    speed = math.hypot(r.vel_ned_mps[0], r.vel_ned_mps[1])
    cog = int(math.degrees(math.atan2(r.vel_ned_mps[1], r.vel_ned_mps[0])) * 100) % 36000
    return M.MAVLink_gps_raw_int_message(
        int(now_s * 1e6), M.GPS_FIX_TYPE_3D_FIX if ok else M.GPS_FIX_TYPE_NO_FIX,
        round(r.lat_deg * 1e7) if ok else 0, round(r.lon_deg * 1e7) if ok else 0,
        int(r.alt_m * 1000) if ok else 0, 70 if ok else 0xFFFF, 100 if ok else 0xFFFF, int(speed * 100), cog,
        10 if ok else 0)


def extended_sys_state(v: Vehicle, now_s: float) -> M.MAVLink_message:
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state())


def home_position(v: Vehicle, now_s: float) -> M.MAVLink_message | None:
    if v.home_local_m is None:
        return None
    home = v.frame.geodetic_of_local(v.home_local_m)
    lat, lon, alt = home.lat_deg, home.lon_deg, home.alt_m + v.home_alt_error_m
    x, y = (float(c) for c in v.home_local_m[:2])
    z = float(v.home_local_m[2]) - v.home_alt_error_m
    return M.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7), int(alt * 1000),
                                           x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


def vfr_hud(v: Vehicle, now_s: float) -> M.MAVLink_message:
    r = v.report
    speed = math.hypot(r.vel_ned_mps[0], r.vel_ned_mps[1])
    return M.MAVLink_vfr_hud_message(speed, speed, int(math.degrees(r.yaw_rad)) % 360,
                                     50 if v.out.motors_on else 0, r.alt_m, -r.vel_ned_mps[2])


def autopilot_version(v: Vehicle, now_s: float) -> M.MAVLink_message:
    return M.MAVLink_autopilot_version_message(px4.CAPABILITIES, px4.FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                               [0] * 8, 0, 0, v.system_id)


#: Hot streams: message id -> (message class, wire-order encoder).
FIELD_ENCODERS: dict[int, tuple[type, Callable[[Vehicle, float], tuple | None]]] = {
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (M.MAVLink_global_position_int_message, global_position_int),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (M.MAVLink_local_position_ned_message, local_position_ned),
    M.MAVLINK_MSG_ID_ATTITUDE: (M.MAVLink_attitude_message, attitude),
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (M.MAVLink_attitude_quaternion_message, attitude_quaternion),
}


ENCODERS: dict[int, Encoder] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
}


class Telemetry:
    """Stream scheduler of one vehicle; implements the vehicle's `Streams` protocol."""

    def __init__(self, vehicle: Vehicle, profile: str, send: Callable[[M.MAVLink_message], None],
                 fields_framer: Callable[[type], Callable[[tuple], bytes]], add_frame: Callable[[bytes], None],
                 now_s: float) -> None:
        self._vehicle = vehicle
        self._send = send
        self._emitters: dict[int, Callable[[float], bool]] = {
            msg_id: self._fast_emitter(encode, fields_framer(cls), add_frame)
            for msg_id, (cls, encode) in FIELD_ENCODERS.items()}
        self._emitters.update({msg_id: self._emitter(encode) for msg_id, encode in ENCODERS.items()})
        self._defaults = PROFILES[profile]
        self._interval_s: dict[int, float] = {}
        self._due_s: dict[int, float] = {}
        self.restart(now_s)

    def restart(self, now_s: float) -> None:
        """Back to the profile's default rates (boot), phase-shifted per vehicle to spread the load."""
        self._interval_s = {msg_id: 1.0 / hz for msg_id, hz in self._defaults.items()}
        # Spread each stream's phase over its interval (golden-ratio sequence over vehicles and streams),
        # so that every physics tick carries about the same load. Heartbeats too: vehicles booted together
        # would otherwise beat in phase, and MAVSDK's single callback thread then drops the burst of
        # armed/mode/health updates of a large fleet (64 vehicles: arm confirmations lost).
        sid = self._vehicle.system_id
        self._due_s = {msg_id: now_s + interval * ((sid * 0.618034 + k * 0.381966) % 1.0)
                       for k, (msg_id, interval) in enumerate(self._interval_s.items())}
        self._next_s = now_s  # earliest due time of any stream

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops, 0 restores the default, > 0 sets the interval."""
        if msg_id not in self._emitters or math.isnan(interval_us):
            return False
        if interval_us < 0:
            self._interval_s.pop(msg_id, None)
            self._due_s.pop(msg_id, None)
            return True
        if interval_us == 0:
            hz = self._defaults.get(msg_id)
            if hz is None:
                self._interval_s.pop(msg_id, None)
                self._due_s.pop(msg_id, None)
                return True
            self._interval_s[msg_id] = 1.0 / hz
        else:
            self._interval_s[msg_id] = max(interval_us * 1e-6, 0.001)
        self._due_s[msg_id] = min(self._due_s.get(msg_id, now_s), now_s + self._interval_s[msg_id])
        self._next_s = now_s
        return True

    def request(self, msg_id: int, now_s: float) -> bool:
        """REQUEST_MESSAGE: send one now; False when the message is unknown or unavailable."""
        return self._emit(msg_id, now_s)

    def _fast_emitter(self, encode: Callable[[Vehicle, float], tuple | None], frame: Callable[[tuple], bytes],
                      add: Callable[[bytes], None]) -> Callable[[float], bool]:
        vehicle = self._vehicle

        def emit(now_s: float) -> bool:
            values = encode(vehicle, now_s)
            if values is None:
                return False
            add(frame(values))
            return True

        return emit

    def _emitter(self, encode: Encoder) -> Callable[[float], bool]:
        vehicle, send = self._vehicle, self._send

        def emit(now_s: float) -> bool:
            msg = encode(vehicle, now_s)
            if msg is None:
                return False
            send(msg)
            return True

        return emit

    def _emit(self, msg_id: int, now_s: float) -> bool:
        emit = self._emitters.get(msg_id)
        return emit is not None and emit(now_s)

    def tick(self, now_s: float) -> None:
        """Send every stream that is due."""
        if now_s < self._next_s:
            return
        due_s, interval_s, emitters = self._due_s, self._interval_s, self._emitters
        for msg_id, due in due_s.items():
            if now_s < due:
                continue
            interval = interval_s[msg_id]
            due += interval
            due_s[msg_id] = due if due > now_s else now_s + interval
            emitters[msg_id](now_s)
        self._next_s = min(due_s.values(), default=math.inf)
