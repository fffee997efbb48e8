"""Latest-value telemetry cache of one vehicle, fed by one storing task per MAVSDK stream.

MAVSDK's subscription queues are unbounded (pitfall 8), so every consumer only stores the newest item; readers
take an immutable :class:`VehicleTelemetry` snapshot whenever they like, without awaiting anything. The stores
take MAVSDK-shaped items (attribute names of MAVSDK's telemetry types) but this module imports no mavsdk: the
lockstep link and the tests' fake feed the same cache with the items below.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from groundstation.core.frames import GeodeticOrigin, geodetic_to_ned
from groundstation.link.types import VehicleTelemetry

NO_HEALTH_REPORT = "no health report yet"  # health_detail before the first report (sent on each HEARTBEAT)
RATE_WINDOW_S = 2.0  # the position stream's rate is measured over this window
# Values that change less than this count as unchanged (frozen telemetry). A hovering PX4 never holds still: over
# the 73 s of hover in ../shared/px4-sitl/steps.csv (AUTO_LOITER before offboard and every zero-velocity segment)
# its EKF position moved at least 0.058 m (p1 0.079 m) and its velocity at least 0.049 m/s in every 1 s window,
# and always more than 0.01 m within 0.27 s. GLOBAL_POSITION_INT resolves ~0.011 m and 0.01 m/s.
UNCHANGED_POSITION_M = 0.01
UNCHANGED_VELOCITY_MPS = 0.01
METRES_PER_DEG_LAT = 111_320.0
CLOCK_RESOLUTION_S = time.get_clock_info("monotonic").resolution  # what asyncio's loops treat as "now"
STATUS_WARNING, STATUS_ERROR = 3, 4  # MAVSDK's StatusTextType values (severity counts up, MAVLink's down)


def status_level(severity: int) -> str:
    """The event level of a STATUSTEXT of MAVSDK ``severity``."""
    return "error" if severity >= STATUS_ERROR else "warning" if severity >= STATUS_WARNING else "info"


# -- MAVSDK-shaped items for the store_* methods, for links that do not get them from MAVSDK -------------

class Position(NamedTuple):
    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float


class Velocity(NamedTuple):
    north_m_s: float
    east_m_s: float
    down_m_s: float


class Heading(NamedTuple):
    heading_deg: float


class Named(NamedTuple):
    name: str


class Health(NamedTuple):
    is_global_position_ok: bool = True
    is_local_position_ok: bool = True
    is_home_position_ok: bool = True
    is_armable: bool = True


class Battery(NamedTuple):
    remaining_percent: float


class GpsInfo(NamedTuple):
    fix_type: Named
    num_satellites: int


class StatusTextItem(NamedTuple):
    type: int
    text: str


class VehicleCache:
    """Mutable latest values of one vehicle; written only by its stream tasks, read via :meth:`snapshot`."""

    RECENT_STATUS_TEXTS = 8

    def __init__(self, system_id: int, clock: Callable[[], float]) -> None:
        self.system_id = system_id
        self._clock = clock
        self.origin: GeodeticOrigin | None = None
        self.connected = False  # until discovered; then from MAVSDK's heartbeat timeout
        self.geodetic: tuple[float, float, float] | None = None  # lat_deg, lon_deg, absolute alt_m
        self._pos_ned_m: np.ndarray | None = None  # derived from geodetic and origin on demand
        self.position_time_s = -math.inf
        self.vel_ned_mps: np.ndarray | None = None
        self.yaw_deg: float | None = None
        self.armed = False
        self.flight_mode = "UNKNOWN"
        self.landed_state = "UNKNOWN"
        self.in_air = False
        self.health_detail = NO_HEALTH_REPORT
        self.battery_pct: float | None = None
        self.gps_fix = "NO_GPS"
        self.gps_satellites = 0
        self.home: tuple[float, float, float] | None = None
        self.ground_alt_m: float | None = None  # absolute altitude last measured disarmed on the ground
        self._position_times: deque[float] = deque()  # arrival times within RATE_WINDOW_S
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=self.RECENT_STATUS_TEXTS)
        self.unchanged_since_s = math.inf
        self.positions_received = 0
        self._unchanged_ref: tuple[tuple[float, float, float], np.ndarray | None] | None = None
        self.changed = asyncio.Event()  # set on every stored item; waiters clear it

    def set_origin(self, origin: GeodeticOrigin) -> None:
        self.origin = origin
        self._pos_ned_m = None

    def snapshot(self) -> VehicleTelemetry:
        return VehicleTelemetry(
            system_id=self.system_id,
            connected=self.connected,
            pos_ned_m=self._position_ned_m(),
            vel_ned_mps=self.vel_ned_mps,
            yaw_deg=self.yaw_deg,
            position_time_s=self.position_time_s,
            armed=self.armed,
            flight_mode=self.flight_mode,
            landed_state=self.landed_state,
            in_air=self.in_air,
            health_ok=not self.health_detail,
            health_detail=self.health_detail,
            battery_pct=self.battery_pct,
            gps_fix=self.gps_fix,
            gps_satellites=self.gps_satellites,
            home=self.home,
            last_status_text=self.status_texts[-1][2] if self.status_texts else "",
            height_m=(
                None
                if self.geodetic is None or self.ground_alt_m is None
                else self.geodetic[2] - self.ground_alt_m
            ),
            unchanged_since_s=self.unchanged_since_s,
            positions_received=self.positions_received,
        )

    def position_rate_hz(self, now_s: float) -> float:
        """Positions received per second over the last ``RATE_WINDOW_S``."""
        times = self._position_times
        while times and times[0] < now_s - RATE_WINDOW_S:
            times.popleft()
        return len(times) / RATE_WINDOW_S

    async def wait_for(self, test: Callable[[], bool], timeout_s: float) -> bool:
        """Re-check ``test`` after every stored item until it holds (True) or ``timeout_s`` passes (False)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not test():
            remaining = deadline - loop.time()
            if remaining <= CLOCK_RESOLUTION_S:  # asyncio runs a timer this near at once, without moving a
                return False  # virtual clock on: waiting again would wake at the same instant forever
            self.changed.clear()
            try:
                await asyncio.wait_for(self.changed.wait(), remaining)
            except TimeoutError:
                pass
        return True

    def status_text_since(self, since_s: float, min_severity: int = STATUS_WARNING) -> str | None:
        """The newest STATUSTEXT of at least ``min_severity`` that arrived at or after ``since_s``."""
        for time_s, severity, text in reversed(self.status_texts):
            if time_s < since_s:
                break
            if severity >= min_severity:
                return text
        return None

    def _position_ned_m(self) -> np.ndarray | None:
        if self.needs_conversion():
            assert self.geodetic is not None and self.origin is not None
            self.set_position_ned(geodetic_to_ned(*self.geodetic, self.origin))
        return self._pos_ned_m

    def needs_conversion(self) -> bool:
        """A new geodetic position awaits its conversion into the common frame."""
        return self._pos_ned_m is None and self.geodetic is not None and self.origin is not None

    def set_position_ned(self, pos_ned_m: np.ndarray) -> None:
        """Store the (3,) common-frame conversion of the current geodetic position."""
        ned = np.array(pos_ned_m, dtype=float)
        ned.flags.writeable = False
        self._pos_ned_m = ned

    # -- stores: one per stream, each called with the newest item --------------------------------------------

    def store_position(self, item: Any) -> None:
        self.geodetic = (item.latitude_deg, item.longitude_deg, item.absolute_altitude_m)
        if self.landed_state == "ON_GROUND" and not self.armed:  # the landed state lags a take-off, arming not
            self.ground_alt_m = item.absolute_altitude_m
        self._pos_ned_m = None
        self.position_time_s = now = self._clock()
        self.positions_received += 1
        times = self._position_times
        times.append(now)
        if times[0] < now - RATE_WINDOW_S:
            times.popleft()
        self._track_change()

    def _track_change(self) -> None:
        """Restart the unchanged run when position or velocity moved beyond the hover-noise floor."""
        assert self.geodetic is not None
        ref = self._unchanged_ref
        if ref is not None:
            (lat0, lon0, alt0), vel0 = ref
            lat, lon, alt = self.geodetic
            moved_m = max(abs(lat - lat0) * METRES_PER_DEG_LAT,
                          abs(lon - lon0) * METRES_PER_DEG_LAT * math.cos(math.radians(lat)), abs(alt - alt0))  # fmt: skip
            vel = self.vel_ned_mps
            same_vel = (vel is None) == (vel0 is None) and (
                vel is None or float(np.abs(vel - vel0).max()) <= UNCHANGED_VELOCITY_MPS)  # fmt: skip
            if moved_m <= UNCHANGED_POSITION_M and same_vel:
                return
        self._unchanged_ref = (self.geodetic, self.vel_ned_mps)
        self.unchanged_since_s = self.position_time_s

    def store_velocity(self, item: Any) -> None:
        vel = np.array([item.north_m_s, item.east_m_s, item.down_m_s], dtype=float)
        vel.flags.writeable = False
        self.vel_ned_mps = vel

    def store_heading(self, item: Any) -> None:
        self.yaw_deg = None if math.isnan(item.heading_deg) else float(item.heading_deg)

    def store_armed(self, item: bool) -> None:
        self.armed = bool(item)

    def store_flight_mode(self, item: Any) -> None:
        self.flight_mode = item.name

    def store_landed_state(self, item: Any) -> None:
        self.landed_state = item.name

    def store_in_air(self, item: bool) -> None:
        if bool(item) != self.in_air:  # an unchanged run counts in the air only (on the ground values rest)
            self._unchanged_ref, self.unchanged_since_s = None, math.inf
        self.in_air = bool(item)

    def store_health(self, item: Any) -> None:
        problems = [
            name
            for name, ok in (
                ("no global position", item.is_global_position_ok),
                ("no local position", item.is_local_position_ok),
                ("no home position", item.is_home_position_ok),
                ("not armable", item.is_armable),
            )
            if not ok
        ]
        self.health_detail = ", ".join(problems)

    def store_battery(self, item: Any) -> None:
        pct = item.remaining_percent
        self.battery_pct = None if math.isnan(pct) else float(pct)

    def store_gps_info(self, item: Any) -> None:
        self.gps_fix = item.fix_type.name
        self.gps_satellites = int(item.num_satellites)

    def store_home(self, item: Any) -> None:
        self.home = (item.latitude_deg, item.longitude_deg, item.absolute_altitude_m)

    def store_status_text(self, item: Any) -> None:
        self.status_texts.append((self._clock(), int(item.type), item.text))


def convert_positions(caches: list[VehicleCache], origin: GeodeticOrigin) -> None:
    """Convert every pending geodetic position in one vectorised call (pymap3d costs ~0.1 ms per call)."""
    pending = [cache for cache in caches if cache.needs_conversion()]
    if len(pending) < 2:
        return  # snapshot() converts a single one itself
    lat_deg, lon_deg, alt_m = np.array([cache.geodetic for cache in pending]).T
    for cache, pos_ned_m in zip(pending, geodetic_to_ned(lat_deg, lon_deg, alt_m, origin)):
        cache.set_position_ned(pos_ned_m)
