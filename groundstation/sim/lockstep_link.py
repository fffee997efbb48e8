"""The fleet link of the lockstep simulator: the ``FleetLink`` protocol over MAVLink datagrams, without MAVSDK.

What the station makes of the vehicles' answers (confirmations, refusal reasons, waits, the connect sequence) is
:class:`~groundstation.link.base.LinkBase`, shared with the MAVSDK link; this module is the wire under it. It speaks MAVLink 2 (pymavlink's message definitions, framed and parsed here) over datagram endpoints of the
running loop -- in lockstep the in-memory network of :class:`~groundstation.sim.virtual_loop.VirtualTimeLoop` --
and reproduces what MAVSDK 4.1 does on the wire (the measured contract: /work/shared/notes/mavsdk4-contract.md):

- discovery on a vehicle's first HEARTBEAT from component 1; "disconnected" 3 s after its last one;
- armed, flight mode and health change only on HEARTBEAT (1 Hz, each vehicle's own phase); positions from
  GLOBAL_POSITION_INT at the requested rate (SET_MESSAGE_INTERVAL, as ``MavsdkVehicle.set_rates``), converted into
  the common NED frame around the shared origin with ``core.frames`` (the same ``VehicleCache`` as the real link);
- COMMAND_LONG for arm/disarm/kill/takeoff/land, DO_SET_MODE (176) for hold/offboard/RTL with MAVSDK's
  parameters, sent up to 4 times 0.5 s apart, ``TIMEOUT`` after 2 s; same-id commands serialised per vehicle;
  an ACK's result mapped to MAVSDK's result names (a :class:`~groundstation.link.base.WireError`);
- PARAM_SET / PARAM_REQUEST_READ of MIS_TAKEOFF_ALT answered by PARAM_VALUE, set and read back with retries;
- velocity setpoints as SET_POSITION_TARGET_LOCAL_NED (type mask 0x9C7), the last one resent every 50 ms until
  stopped; MAVSDK's own streaming stops once a HEARTBEAT shows a non-OFFBOARD mode more than 3 s after
  ``start()`` or the first setpoint, and ``start()`` then fails with NO_SETPOINT_SET (the link re-primes).

Differences on purpose: streams the station never reads (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
VFR_HUD) are switched off at discovery (saves the emulator's framing; MAVSDK leaves them on); no GCS
HEARTBEAT/PING/AUTOPILOT_VERSION traffic (the emulator ignores it); a thread-free :meth:`halt_from_thread`.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Self

from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import LinkError
from groundstation.events import Event
from groundstation.link.base import LinkBase, LinkVehicle, WireError
from groundstation.link.telemetry import (
    Battery,
    GpsInfo,
    Heading,
    Health,
    Named,
    Position,
    StatusTextItem,
    Velocity,
    status_level,
)
from groundstation.link.types import ActionFailed, Failure, VehicleLinkSpec

M = mavlink
GCS_SYSTEM_ID, GCS_COMPONENT_ID = 245, 190  # MAVSDK's own ids as a ground station
COMMAND_SENDS, COMMAND_RETRY_S = 4, 0.5  # MAVSDK: 4 sends 0.5 s apart, TIMEOUT after 2 s
IN_PROGRESS_TIMEOUT_S = 10.0
PARAM_SENDS, PARAM_RETRY_S = 6, 0.5  # measured: PARAMETER_ERROR after 3 s without an answer (pattern assumed)
SETPOINT_RESEND_S = 0.05  # MAVSDK's auto-resend of the last setpoint
RESEND_TIE_S = 0.001  # a resend due at the instant of the app's next call loses to it (real jitter decides)
OFFBOARD_AUTO_STOP_S = 3.0  # MAVSDK stops streaming on a non-OFFBOARD heartbeat this long after start/first setpoint
HEARTBEAT_TIMEOUT_S = 3.0  # MAVSDK: "disconnected" this long after the last HEARTBEAT
HOME_REQUEST_S = 1.5  # HOME_POSITION re-requested this often until one arrives
VELOCITY_TYPE_MASK = 0x9C7  # 2503: use vx, vy, vz and yaw (what MAVSDK sends for set_velocity_ned)
UNUSED_STREAMS = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                  M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_VFR_HUD)  # fmt: skip

# PX4 custom mode (main, sub) -> MAVSDK FlightMode name (contract §3.1)
_FLIGHT_MODES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "READY", (4, 2): "TAKEOFF", (4, 3): "HOLD",
    (4, 4): "MISSION", (4, 5): "RETURN_TO_LAUNCH", (4, 6): "LAND", (4, 8): "FOLLOW_ME", (5, 0): "ACRO",
    (6, 0): "OFFBOARD", (7, 0): "STABILIZED", (8, 0): "RATTITUDE",
}  # fmt: skip
_LANDED = {0: "UNKNOWN", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKING_OFF", 4: "LANDING"}
_IN_AIR = {2: True, 3: True, 4: True, 1: False}  # MAVSDK: in air while IN_AIR, TAKEOFF or LANDING
_FIX = {0: "NO_GPS", 1: "NO_FIX", 2: "FIX_2D", 3: "FIX_3D", 4: "FIX_DGPS", 5: "RTK_FLOAT", 6: "RTK_FIXED"}
_ACTION_RESULT = {1: "COMMAND_DENIED", 2: "COMMAND_DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
_OFFBOARD_RESULT = {1: "COMMAND_DENIED", 2: "COMMAND_DENIED", 4: "FAILED"}
SENSOR_GPS, SENSOR_PREARM = 0x20, 0x10000000

# -- MAVLink 2 framing and parsing -------------------------------------------------------------------------

_crc16: Callable[[bytes], int] = (
    (lambda data: mavlink.mcrf4xx(data, 0xFFFF)) if getattr(mavlink, "mcrf4xx", None)
    else (lambda data: mavlink.x25crc(data).crc))  # fmt: skip
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _wire_values(msg: mavlink.MAVLink_message) -> list[Any]:
    values: list[Any] = []
    for name, length in zip(msg.ordered_fieldnames, msg.array_lengths, strict=True):
        value = getattr(msg, name)
        if isinstance(value, str):
            values.append(value.encode())
        elif length and not isinstance(value, bytes):
            values.extend(value)
        else:
            values.append(value)
    return values


class Framer:
    """MAVLink 2 frames (unsigned) from one system/component, with its sequence counter."""

    def __init__(self, system_id: int = GCS_SYSTEM_ID, component_id: int = GCS_COMPONENT_ID) -> None:
        self.system_id, self.component_id, self.seq = system_id, component_id, 0

    def frame(self, msg: mavlink.MAVLink_message) -> bytes:
        cls = type(msg)
        return self.frame_payload(cls.id, cls.crc_extra, cls.unpacker.pack(*_wire_values(msg)))

    def frame_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """Frame a packed payload (wire order); trailing zero bytes stripped as MAVLink 2 does."""
        payload = payload.rstrip(b"\x00") or b"\x00"
        header = _HEADER.pack(0xFD, len(payload), 0, 0, self.seq, self.system_id, self.component_id,
                              msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload
        return body + _CRC.pack(_crc16(body[1:] + bytes([crc_extra])))


_SETPOINT = M.MAVLink_set_position_target_local_ned_message
assert _SETPOINT.ordered_fieldnames == [
    "time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate", "type_mask",
    "target_system", "target_component", "coordinate_frame"]  # fmt: skip
_SETPOINT_PACK = _SETPOINT.unpacker.pack


def _velocity_setpoint_payload(time_boot_ms: int, system_id: int, north: float, east: float, down: float,
                               yaw_rad: float) -> bytes:  # fmt: skip
    """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, type mask 0x9C7) as MAVSDK's set_velocity_ned, packed."""
    return _SETPOINT_PACK(time_boot_ms, 0.0, 0.0, 0.0, north, east, down, 0.0, 0.0, 0.0, yaw_rad, 0.0,
                          VELOCITY_TYPE_MASK, system_id, 1, M.MAV_FRAME_LOCAL_NED)  # fmt: skip


class _Decoder(NamedTuple):
    unpack: Callable[[bytes], tuple[Any, ...]]
    size: int
    index: dict[str, int]  # field name -> position in the unpacked tuple (arrays: their first element)


def _decoder(cls: type) -> _Decoder:
    index, k = {}, 0
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        index[name] = k
        is_char = cls.fieldtypes[cls.fieldnames.index(name)] == "char"
        k += 1 if (length == 0 or is_char) else length
    return _Decoder(cls.unpacker.unpack, cls.unpacker.size, index)


_WANTED = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_COMMAND_ACK,
           M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_PARAM_VALUE, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
           M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
           M.MAVLINK_MSG_ID_HOME_POSITION)  # fmt: skip
_DECODERS = {msg_id: _decoder(M.mavlink_map[msg_id]) for msg_id in _WANTED}
_CRC_EXTRA = {msg_id: bytes([M.mavlink_map[msg_id].crc_extra]) for msg_id in _WANTED}


def parse_frames(data: bytes) -> list[tuple[int, int, int, tuple[Any, ...]]]:
    """(message id, system id, component id, unpacked fields) of the wanted MAVLink 2 frames in a datagram;
    other messages, MAVLink 1 and bad frames are skipped (MAVLink 2 only: what the emulator sends)."""
    out = []
    i, end = 0, len(data)
    while i + 12 <= end:
        if data[i] != 0xFD:
            i += 1
            continue
        length, incompat = data[i + 1], data[i + 2]
        size = 12 + length + (13 if incompat & 1 else 0)
        msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        frame_end = i + 10 + length
        decoder = _DECODERS.get(msg_id)
        if decoder is not None and frame_end + 2 <= end:
            crc = _crc16(data[i + 1:frame_end] + _CRC_EXTRA[msg_id])
            if crc == _CRC.unpack_from(data, frame_end)[0]:
                payload = data[i + 10:frame_end]
                if len(payload) < decoder.size:
                    payload += bytes(decoder.size - len(payload))
                out.append((msg_id, data[i + 5], data[i + 6], decoder.unpack(payload[:decoder.size])))
        i += size
    return out


def _field(msg_id: int, fields: tuple[Any, ...], name: str) -> Any:
    return fields[_DECODERS[msg_id].index[name]]


class NedConverter:
    """Geodetic (WGS-84) -> NED around ``origin``: the maths of ``core.frames.geodetic_to_ned`` (pymap3d) in
    closed form for one point (geodetic -> ECEF -> rotation), a few microseconds instead of ~40."""

    _A = 6378137.0
    _E2 = (1 / 298.257223563) * (2 - 1 / 298.257223563)

    def __init__(self, origin: GeodeticOrigin) -> None:
        lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        self._origin = self._ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
        self._rows = ((-sl * co, -sl * so, cl), (-so, co, 0.0), (-cl * co, -cl * so, -sl))

    def _ecef(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        n = self._A / math.sqrt(1 - self._E2 * sl * sl)
        return (n + alt_m) * cl * math.cos(lon), (n + alt_m) * cl * math.sin(lon), (n * (1 - self._E2) + alt_m) * sl

    def __call__(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        x, y, z = self._ecef(lat_deg, lon_deg, alt_m)
        ox, oy, oz = self._origin
        x, y, z = x - ox, y - oy, z - oz
        (a, b, c), (d, e, _), (g, h, i) = self._rows
        return a * x + b * y + c * z, d * x + e * y, g * x + h * y + i * z


@dataclass
class _Vehicle(LinkVehicle):
    transport: asyncio.DatagramTransport | None = None
    remote: tuple[str, int] | None = None
    discovered: bool = False
    framer: Framer = field(default_factory=Framer)
    last_heartbeat_s: float = -math.inf
    heartbeat_timer: asyncio.TimerHandle | None = None
    base_mode: int = 0
    sensors: tuple[int, int] | None = None  # SYS_STATUS (present, health)
    acks: dict[int, asyncio.Future[int]] = field(default_factory=dict)
    command_locks: dict[int, asyncio.Lock] = field(default_factory=dict)
    params: dict[str, asyncio.Future[float]] = field(default_factory=dict)
    tasks: list[asyncio.Task[Any]] = field(default_factory=list)
    wire: _Wire | None = None
    # setpoints: the station's side (the MAVSDK link's sender; LinkVehicle has the newest accepted one) ...
    pending_setpoint: tuple[float, float, float, float] | None = None  # newest not yet handed over
    send_scheduled: bool = False
    # ... and MAVSDK's own streaming
    streaming: bool = False
    stream_wire: bytes | None = None  # packed SET_POSITION_TARGET_LOCAL_NED payload being streamed
    stream_since_s: float = -math.inf  # first setpoint of this stream, or the last start()
    resend: asyncio.TimerHandle | None = None
    sent_s: float = -math.inf  # last setpoint sent (by the app's call or a resend)


class _Wire:
    """One vehicle's requests as MAVSDK's Action/Offboard calls put them on the wire (``VehicleWire``)."""

    def __init__(self, link: LockstepLink, v: _Vehicle) -> None:
        self._link, self._v = link, v

    async def arm(self) -> None:
        link, v = self._link, self._v
        if v.cache.flight_mode in ("MISSION", "RETURN_TO_LAUNCH"):  # MAVSDK holds first (src)
            await link._set_mode(v, 4, 3, "hold()", _ACTION_RESULT)
        await link._command_long(v, M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm()", _ACTION_RESULT)

    async def disarm(self) -> None:
        await self._link._command_long(self._v, M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), "disarm()", _ACTION_RESULT)

    async def kill(self) -> None:
        await self._link._command_long(self._v, M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0), "kill()",
                                       _ACTION_RESULT)  # fmt: skip

    async def takeoff(self) -> None:
        await self._link._command_long(self._v, M.MAV_CMD_NAV_TAKEOFF, (), "takeoff()", _ACTION_RESULT)

    async def land(self) -> None:
        await self._link._command_long(self._v, M.MAV_CMD_NAV_LAND, (), "land()", _ACTION_RESULT)

    async def hold(self) -> None:
        await self._link._set_mode(self._v, 4, 3, "hold()", _ACTION_RESULT)

    async def return_to_launch(self) -> None:
        await self._link._set_mode(self._v, 4, 5, "return_to_launch()", _ACTION_RESULT)

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        await self._link._param(self._v, "MIS_TAKEOFF_ALT", altitude_m)

    async def get_takeoff_altitude(self) -> float:
        return await self._link._param(self._v, "MIS_TAKEOFF_ALT", None)

    async def offboard_start(self) -> None:
        link, v = self._link, self._v
        if not v.streaming:
            raise WireError("NO_SETPOINT_SET", "start()", Failure.NOT_READY)
        v.stream_since_s = link._clock()
        await link._set_mode(v, 6, 0, "start()", _OFFBOARD_RESULT)

    async def offboard_stop(self) -> None:
        self._link._stop_stream(self._v)
        await self._link._set_mode(self._v, 4, 3, "stop()", _OFFBOARD_RESULT)

    async def prime(self, setpoint: tuple[float, float, float, float]) -> None:
        self._link._set_velocity_ned(self._v, setpoint)


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, link: LockstepLink, vehicle: _Vehicle) -> None:
        self.link, self.vehicle = link, vehicle

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._receive(self.vehicle, data, addr)



class LockstepLink(LinkBase[_Vehicle]):
    """The FleetLink protocol (what Station calls) over MAVLink datagrams on the running loop's endpoints."""

    def __init__(
        self,
        specs: Sequence[VehicleLinkSpec],
        *,
        origin: GeodeticOrigin | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_event: Callable[[Event], None] | None = None,
        telemetry_rate_hz: float = 20.0,
        quiet_unused_streams: bool = True,
    ) -> None:
        super().__init__(specs, _Vehicle, origin=origin, clock=clock, on_event=on_event,
                         telemetry_rate_hz=telemetry_rate_hz)  # fmt: skip
        for v in self._vehicles.values():
            if v.url.listen_port is None:
                raise LinkError(f"vehicle {v.spec.system_id}: the lockstep link listens (udpin) only, "
                                f"not on {v.url.mavsdk_url}")  # fmt: skip
            v.wire = _Wire(self, v)
        self._quiet_unused = quiet_unused_streams
        self._loop: asyncio.AbstractEventLoop | None = None
        self._boot_s = 0.0
        self._to_ned: NedConverter | None = None  # set with the origin (connect)

    # -- lifecycle -------------------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        """Bind one datagram endpoint per vehicle at its udpin address."""
        self._loop = loop = asyncio.get_running_loop()
        self._boot_s = self._clock()
        try:
            for v in self._vehicles.values():
                host = v.url.listen_host if v.url.listen_host not in (None, "0.0.0.0") else "127.0.0.1"
                try:
                    v.transport, _ = await loop.create_datagram_endpoint(
                        lambda v=v: _Endpoint(self, v), local_addr=(host, v.url.listen_port))
                except OSError as exc:
                    raise LinkError(f"vehicle {v.spec.system_id}: cannot listen on {v.url.mavsdk_url}: {exc}") from exc
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        tasks = []
        for v in self._vehicles.values():
            self._stop_stream(v)
            for handle in (v.heartbeat_timer,):
                if handle is not None:
                    handle.cancel()
            tasks += v.tasks
            v.tasks = []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for v in self._vehicles.values():
            if v.transport is not None:
                v.transport.close()
                v.transport = None


    # -- LinkBase hooks --------------------------------------------------------------------------------------

    def _wire(self, vehicle: _Vehicle) -> _Wire:
        assert vehicle.wire is not None
        return vehicle.wire

    def _discovered(self, vehicle: _Vehicle) -> bool:
        return vehicle.discovered

    def _origin_fixed(self, origin: GeodeticOrigin) -> None:
        self._to_ned = NedConverter(origin)

    # -- offboard and setpoints (the MAVSDK link's sender; MAVSDK's streaming below) ---------------------------

    async def start_offboard(self, system_id: int) -> None:
        v = self._bound(system_id)
        self._flush_setpoints(v)
        setpoint = v.last_setpoint
        if setpoint is None:
            raise ActionFailed("no velocity setpoint sent yet", system_id=system_id, command="offboard",
                               failure=Failure.NOT_READY)  # fmt: skip
        await self._start_offboard(v, setpoint)

    async def stop_offboard(self, system_id: int) -> None:
        v = self._bound(system_id)
        v.pending_setpoint = None
        self._flush_setpoints(v)
        await self._stop_offboard(v)

    def send_velocity_ned_nowait(self, system_id: int, vel_ned_mps: tuple[float, float, float],
                                 yaw_deg: float) -> None:  # fmt: skip
        """Latest wins; handed over on the next loop iteration (the MAVSDK link's sender task), then resent by the
        'MAVSDK' stream every 50 ms until stopped."""
        v = self._bound(system_id)
        north, east, down = vel_ned_mps
        v.pending_setpoint = (float(north), float(east), float(down), float(yaw_deg))
        if not v.send_scheduled:
            v.send_scheduled = True
            asyncio.get_running_loop().call_soon(self._flush_setpoints, v)

    def halt_from_thread(self, system_ids: Sequence[int]) -> None:
        """Zero velocity, then HOLD, for each vehicle. Lockstep has no watchdog thread: this must be called on
        the loop (it schedules the holds as tasks)."""
        loop = self._loop
        assert loop is not None
        for sid in system_ids:
            v = self._vehicles.get(sid)
            if v is None or not v.discovered:
                continue
            v.pending_setpoint = None
            yaw = v.last_setpoint[3] if v.last_setpoint is not None else 0.0
            self._set_velocity_ned(v, (0.0, 0.0, 0.0, yaw))
            v.tasks.append(loop.create_task(self._ignore_errors(self._set_mode(v, 4, 3, "hold()", _ACTION_RESULT))))


    # -- MAVSDK-like protocol internals ----------------------------------------------------------------------

    def _send(self, v: _Vehicle, msg: mavlink.MAVLink_message) -> None:
        if v.transport is not None and v.remote is not None:
            v.transport.sendto(v.framer.frame(msg), v.remote)

    def _send_setpoint(self, v: _Vehicle) -> None:
        if v.transport is not None and v.remote is not None and v.stream_wire is not None:
            v.transport.sendto(v.framer.frame_payload(_SETPOINT.id, _SETPOINT.crc_extra, v.stream_wire), v.remote)


    async def _command_long(self, v: _Vehicle, command: int, params: tuple[float, ...], origin: str,
                            results: dict[int, str]) -> None:  # fmt: skip
        """Send COMMAND_LONG (unset params NaN) until ACKed, as MAVSDK: 4 sends 0.5 s apart, then TIMEOUT;
        IN_PROGRESS stops the resends and waits up to 10 s for the final ACK. Raises WireError."""
        p = [*params, *([math.nan] * (7 - len(params)))]
        loop = asyncio.get_running_loop()
        lock = v.command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            try:
                for confirmation in range(COMMAND_SENDS):
                    ack = v.acks[command] = loop.create_future()
                    self._send(v, M.MAVLink_command_long_message(
                        v.spec.system_id, 1, command, confirmation, *p))  # fmt: skip
                    done, _ = await asyncio.wait((ack,), timeout=COMMAND_RETRY_S)
                    if not done:
                        continue
                    result = ack.result()
                    if result == M.MAV_RESULT_IN_PROGRESS:
                        final = v.acks[command] = loop.create_future()
                        done, _ = await asyncio.wait((final,), timeout=IN_PROGRESS_TIMEOUT_S)
                        if not done:
                            break
                        result = final.result()
                    if result != M.MAV_RESULT_ACCEPTED:
                        raise WireError(results.get(result, "UNKNOWN"), origin)
                    return
                raise WireError("TIMEOUT", origin, Failure.NO_ANSWER)
            finally:
                v.acks.pop(command, None)

    async def _set_mode(self, v: _Vehicle, main: int, sub: int, origin: str, results: dict[int, str]) -> None:
        """DO_SET_MODE as MAVSDK sends it: p1 = custom mode enabled (+128 when the last HEARTBEAT said armed)."""
        base = 1 | (v.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        await self._command_long(v, M.MAV_CMD_DO_SET_MODE, (float(base), float(main), float(sub)), origin, results)

    async def _param(self, v: _Vehicle, name: str, value: float | None) -> float:
        """PARAM_SET (value given) or PARAM_REQUEST_READ, until the PARAM_VALUE echo; PARAMETER_ERROR after
        PARAM_SENDS tries PARAM_RETRY_S apart."""
        loop = asyncio.get_running_loop()
        origin = "set_takeoff_altitude()" if value is not None else "get_takeoff_altitude()"
        try:
            for _ in range(PARAM_SENDS):
                echo = v.params[name] = loop.create_future()
                if value is None:
                    self._send(v, M.MAVLink_param_request_read_message(v.spec.system_id, 1, name.encode(), -1))
                else:
                    self._send(v, M.MAVLink_param_set_message(v.spec.system_id, 1, name.encode(), value,
                                                              M.MAV_PARAM_TYPE_REAL32))  # fmt: skip
                done, _ = await asyncio.wait((echo,), timeout=PARAM_RETRY_S)
                if done:
                    return echo.result()
            raise WireError("PARAMETER_ERROR", origin)
        finally:
            v.params.pop(name, None)

    async def _set_rates(self, v: _Vehicle) -> None:
        """``MavsdkVehicle.set_rates`` on the wire: position (and velocity) at the telemetry rate, slower state."""
        rates = [(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, self._rate_hz), (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
                 (M.MAVLINK_MSG_ID_GPS_RAW_INT, 1.0), (M.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0)]  # fmt: skip
        results = await asyncio.gather(*(self._message_interval(v, msg_id, 1e6 / hz) for msg_id, hz in rates),
                                       return_exceptions=True)  # fmt: skip
        for result in results:
            if isinstance(result, WireError):
                self._emit("link", f"telemetry rate not set: {result}", v.spec.system_id, "warning")
            elif isinstance(result, BaseException):
                raise result

    async def _message_interval(self, v: _Vehicle, msg_id: int, interval_us: float) -> None:
        results = {1: "COMMAND_DENIED", 2: "COMMAND_DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
        await self._command_long(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), float(interval_us)),
                                 "set_rate()", results)  # fmt: skip

    async def _on_discovery(self, v: _Vehicle) -> None:
        """What MAVSDK asks a new system for: HOME_POSITION (again until one arrives), the landed state
        stream (ActionAsync), and here: the unused streams off."""
        requests = [self._message_interval(v, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6)]
        if self._quiet_unused:
            requests += [self._message_interval(v, msg_id, -1.0) for msg_id in UNUSED_STREAMS]
        await asyncio.gather(*requests, return_exceptions=True)
        while v.cache.home is None:
            await asyncio.gather(self._command_long(
                v, M.MAV_CMD_REQUEST_MESSAGE, (float(M.MAVLINK_MSG_ID_HOME_POSITION),), "home", {}),
                return_exceptions=True)  # fmt: skip
            if v.cache.home is None:
                await asyncio.sleep(HOME_REQUEST_S)

    @staticmethod
    async def _ignore_errors(coro: Awaitable[Any]) -> None:
        try:
            await coro
        except WireError:
            pass

    # -- setpoint streaming ----------------------------------------------------------------------------------

    def _flush_setpoints(self, v: _Vehicle) -> None:
        """Hand the newest pending setpoint over (the MAVSDK link's sender task; MAVSDK's set_velocity_ned)."""
        v.send_scheduled = False
        setpoint = v.pending_setpoint
        if setpoint is None or not v.discovered:
            return
        v.pending_setpoint = None
        self._set_velocity_ned(v, setpoint)
        v.last_setpoint = setpoint
        v.setpoint_time_s = self._clock()

    def _set_velocity_ned(self, v: _Vehicle, setpoint: tuple[float, float, float, float]) -> None:
        """MAVSDK set_velocity_ned: send now, (re)start streaming, resend every 50 ms after the last call."""
        north, east, down, yaw_deg = setpoint
        now = self._clock()
        time_boot_ms = int((now - self._boot_s) * 1000) & 0xFFFFFFFF
        v.stream_wire = _velocity_setpoint_payload(time_boot_ms, v.spec.system_id, north, east, down,
                                                   math.radians(yaw_deg))  # fmt: skip
        if not v.streaming:
            v.streaming, v.stream_since_s = True, now
        self._send_setpoint(v)
        v.sent_s = now
        if v.resend is None:  # one timer per stream, moved on (not re-created) by every call
            assert self._loop is not None
            v.resend = self._loop.call_later(SETPOINT_RESEND_S + RESEND_TIE_S, self._resend, v)

    def _resend(self, v: _Vehicle) -> None:
        """Resend the last setpoint 50 ms after the last send (a call in between moves the resend on)."""
        assert self._loop is not None
        v.resend = None
        if not v.streaming or v.stream_wire is None:
            return
        now = self._clock()
        due_s = v.sent_s + SETPOINT_RESEND_S
        if now < due_s:  # the app called meanwhile: resend 50 ms after that call (ties go to the app)
            v.resend = self._loop.call_later(due_s - now + RESEND_TIE_S, self._resend, v)
            return
        self._send_setpoint(v)
        v.sent_s = now
        v.resend = self._loop.call_later(SETPOINT_RESEND_S, self._resend, v)

    def _stop_stream(self, v: _Vehicle) -> None:
        v.streaming = False
        if v.resend is not None:
            v.resend.cancel()
            v.resend = None

    # -- incoming --------------------------------------------------------------------------------------------

    def _receive(self, v: _Vehicle, data: bytes, addr: tuple[str, int]) -> None:
        v.remote = addr  # udpin: answer whoever sends to us
        cache = v.cache
        changed = False
        for msg_id, sysid, compid, f in parse_frames(data):
            if sysid != v.spec.system_id:
                continue
            if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                if not v.discovered:
                    continue
                lat, lon, alt = f[1] * 1e-7, f[2] * 1e-7, f[3] * 1e-3
                cache.store_position(Position(lat, lon, alt))
                if self._to_ned is not None:  # converted now (same maths as the cache's pymap3d, cheaper)
                    cache.set_position_ned(self._to_ned(lat, lon, alt))
                cache.store_velocity(Velocity(f[5] * 1e-2, f[6] * 1e-2, f[7] * 1e-2))
                cache.store_heading(Heading(math.nan if f[8] == 0xFFFF else f[8] * 1e-2))
                changed = True
            elif msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                if compid == 1:
                    self._on_heartbeat(v, f)
                    changed = True
            elif not v.discovered:
                continue
            elif msg_id == M.MAVLINK_MSG_ID_COMMAND_ACK:
                command, result = f[0], f[1]
                target = _field(msg_id, f, "target_system")
                ack = v.acks.get(command)
                if target in (0, GCS_SYSTEM_ID) and ack is not None and not ack.done():
                    ack.set_result(result)
            elif msg_id == M.MAVLINK_MSG_ID_STATUSTEXT:
                severity = 7 - int(f[0])
                text = f[1].split(b"\x00", 1)[0].decode(errors="replace")
                cache.store_status_text(StatusTextItem(severity, text))
                self._emit("statustext", text, v.spec.system_id, status_level(severity))
                changed = True
            elif msg_id == M.MAVLINK_MSG_ID_PARAM_VALUE:
                name = _field(msg_id, f, "param_id").split(b"\x00", 1)[0].decode(errors="replace")
                echo = v.params.get(name)
                if echo is not None and not echo.done():
                    echo.set_result(float(_field(msg_id, f, "param_value")))
            elif msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                landed = int(_field(msg_id, f, "landed_state"))
                cache.store_landed_state(Named(_LANDED.get(landed, "UNKNOWN")))
                if landed in _IN_AIR:
                    cache.store_in_air(_IN_AIR[landed])
                changed = True
            elif msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
                v.sensors = (f[0], f[2])
            elif msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
                remaining = int(_field(msg_id, f, "battery_remaining"))
                cache.store_battery(Battery(math.nan if remaining < 0 else float(remaining)))
                changed = True
            elif msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
                fix = int(_field(msg_id, f, "fix_type"))
                cache.store_gps_info(GpsInfo(Named(_FIX.get(fix, "NO_GPS")),
                                              int(_field(msg_id, f, "satellites_visible"))))  # fmt: skip
                changed = True
            elif msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
                cache.store_home(Position(f[0] * 1e-7, f[1] * 1e-7, f[2] * 1e-3))
                changed = True
        if changed:
            cache.changed.set()

    def _on_heartbeat(self, v: _Vehicle, f: tuple[Any, ...]) -> None:
        custom_mode, base_mode = int(f[0]), int(f[3])
        now = self._clock()
        v.last_heartbeat_s = now
        cache = v.cache
        if not v.discovered:
            v.discovered = True
            cache.connected = True
            assert self._loop is not None
            v.tasks.append(self._loop.create_task(self._on_discovery(v), name=f"discovery-{v.spec.system_id}"))
            self._emit("link", f"vehicle {v.spec.system_id} connected on {v.url.mavsdk_url}", v.spec.system_id,
                       "info")  # fmt: skip
            self._systems_changed.set()
        elif not cache.connected:
            cache.connected = True
            self._emit("link", f"vehicle {v.spec.system_id} reconnected", v.spec.system_id, "info")
        if v.heartbeat_timer is None:
            assert self._loop is not None
            v.heartbeat_timer = self._loop.call_later(HEARTBEAT_TIMEOUT_S, self._heartbeat_check, v)
        v.base_mode = base_mode
        cache.store_armed(bool(base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
        mode = "UNKNOWN"
        if base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            mode = _FLIGHT_MODES.get((main, sub if main == 4 else 0), "UNKNOWN")
        cache.store_flight_mode(Named(mode))
        present, health = v.sensors if v.sensors is not None else (0, 0)
        gps = bool(present & health & SENSOR_GPS)
        cache.store_health(Health(gps, gps, cache.home is not None, bool(health & SENSOR_PREARM)))
        if v.streaming and mode != "OFFBOARD" and now - v.stream_since_s > OFFBOARD_AUTO_STOP_S:
            self._stop_stream(v)  # MAVSDK's offboard plugin gives up on its own (§3.5)

    def _heartbeat_check(self, v: _Vehicle) -> None:
        now = self._clock()
        if now - v.last_heartbeat_s >= HEARTBEAT_TIMEOUT_S - 1e-9:
            v.heartbeat_timer = None
            if v.cache.connected:
                v.cache.connected = False
                v.cache.changed.set()
                self._emit("link", f"vehicle {v.spec.system_id}: heartbeats lost", v.spec.system_id, "warning")
            return
        assert self._loop is not None
        v.heartbeat_timer = self._loop.call_later(v.last_heartbeat_s + HEARTBEAT_TIMEOUT_S - now,
                                                  self._heartbeat_check, v)
