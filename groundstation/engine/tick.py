"""One control tick as a pure step: (time, telemetry, formation state) -> (setpoints, failsafe actions, frame).

No I/O, no asyncio, no clock of its own: :class:`ControlTick` is told the time and handed the link's cached
telemetry; it runs the link and station failsafes, and while a formation flies the guidance step (mission
reference + pure core), zeroes the setpoint of whoever a failsafe stops, and returns what the station's shell
(``Station._tick``) then does: send the setpoints, record the events, apply the actions, keep the frame, write
the log record. Its state between ticks: the commanded speeds (frozen-telemetry rule), the last tick time (dt),
the formation error seen, the assignment last reported, and the parts it drives (guidance, failsafes, response
monitor), which the station shares.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.core.arrays import nan_to_num
from groundstation.engine.failsafe import FailsafeAction, FailsafeKind, FailsafeMonitor
from groundstation.engine.guidance import Guidance, GuidanceOutput
from groundstation.engine.response_monitor import ResponseMonitor
from groundstation.engine.snapshots import TickFrame, max_finite
from groundstation.engine.state import LinkStatus
from groundstation.link.telemetry import VehicleTelemetry
from groundstation.mission.plan import FlightPlan

MAX_DT_PERIODS = 5  # after a stall, the guidance integrates at most this many periods at once


@dataclass(frozen=True, slots=True)
class TickInput:
    """What one tick is given: the time (station clock, s), the schedule's period and lateness (s), the link's
    cached telemetry, who flies in the formation, whether it flies, whether mission time runs, each link's
    one-way delay measured in flight ((delay s, probes) by system id; empty out of formation) and before it (s),
    and who the station sent out of the formation to land (PX4 holds them at a land point)."""

    now_s: float
    period_s: float
    lateness_s: float
    telemetry: Mapping[int, VehicleTelemetry]
    streaming: frozenset[int]
    formation_active: bool
    advancing: bool
    delays_s: Mapping[int, tuple[float, int]] = field(default_factory=dict)
    preflight_delay_s: Mapping[int, float] = field(default_factory=dict)
    landing: frozenset[int] = frozenset()


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A NED velocity (m/s) and yaw (degrees) for one vehicle of the formation."""

    system_id: int
    vel_ned_mps: tuple[float, float, float]
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class TickEvent:
    kind: str
    text: str
    system_id: int | None = None
    level: str = "info"


@dataclass(frozen=True)
class TickOutput:
    """What the shell does with one tick. ``frame``: the tick's picture with the formation membership after the
    actions (its ``setpoint_age_s`` is the link's to fill in once the setpoints are sent); ``log``: the flight
    log's tick record (``flightlog`` fields); ``guidance``: the guidance step (None out of formation)."""

    setpoints: tuple[Setpoint, ...]
    actions: tuple[FailsafeAction, ...]
    events: tuple[TickEvent, ...]
    frame: TickFrame
    log: dict[str, Any] = field(repr=False)
    guidance: GuidanceOutput | None = field(repr=False, default=None)


def membership_after(action: FailsafeAction, streaming: frozenset[int],
                     formation_active: bool) -> tuple[frozenset[int], bool]:  # fmt: skip
    """Who flies in the formation, and whether it flies, once ``action`` is applied: a vehicle that is dropped,
    held, landed or that left is out; a fleet hold stops the formation."""
    if action.kind is FailsafeKind.HOLD_ALL and formation_active:
        return frozenset(), False
    if action.kind in (FailsafeKind.LEFT, FailsafeKind.DROP, FailsafeKind.HOLD_VEHICLE, FailsafeKind.LAND_VEHICLE):
        return streaming - {action.system_id}, formation_active
    return streaming, formation_active


def fleet_rows(telemetry: Mapping[int, VehicleTelemetry], ids: list[int], name: str) -> np.ndarray:
    """(N, 3) of one telemetry vector (``pos_ned_m``, ``vel_ned_mps``) in fleet order; NaN rows where unknown."""
    rows = [getattr(telemetry[i], name, None) if i in telemetry else None for i in ids]
    return np.array([[np.nan] * 3 if r is None else r for r in rows], dtype=float)


class ControlTick:
    """The rules of one tick over the station's guidance, failsafes and response monitor (fleet order ``ids``);
    ``allowed_delay_s``: the one-way link delay beyond which a vehicle leaves the formation."""

    def __init__(self, plan: FlightPlan, ids: list[int], guidance: Guidance, failsafe: FailsafeMonitor,
                 response: ResponseMonitor, *, allowed_delay_s: float) -> None:  # fmt: skip
        self._plan, self._ids, self._allowed_delay_s = plan, ids, allowed_delay_s
        self.guidance, self.failsafe, self.response = guidance, failsafe, response
        self._cmd_speed_mps = np.zeros(len(ids))  # horizontal speeds commanded at the last tick
        self._last_tick_s: float | None = None
        self._assignment_logged = ""
        self.max_formation_error_m: float | None = None  # while the mission holds a settled formation

    def idle_frame(self, now_s: float) -> TickFrame:
        """The picture before the first tick."""
        g = self.guidance
        return TickFrame(now_s, {}, tuple(LinkStatus.NOT_CONNECTED for _ in self._ids), (None,) * len(self._ids),
                         g.sample.slots_ne_m, None, g.formation_name, g.spacing_m, g.heading_deg, False, None)  # fmt: skip

    def __call__(self, tick: TickInput) -> TickOutput:
        now, period = tick.now_s, tick.period_s
        dt = period if self._last_tick_s is None else min(now - self._last_tick_s, MAX_DT_PERIODS * period)
        self._last_tick_s = now
        ids, telemetry, streaming = self._ids, tick.telemetry, tick.streaming
        pos, vel = fleet_rows(telemetry, ids, "pos_ned_m"), fleet_rows(telemetry, ids, "vel_ned_mps")
        fs = self.failsafe
        actions = fs.update(now, telemetry, pos, streaming, tick.formation_active, self._cmd_speed_mps)
        if tick.formation_active:
            actions += fs.slow_links(tick.delays_s, self._allowed_delay_s, streaming)
        out, cmd, setpoints, events = None, None, (), []
        commanded, self._cmd_speed_mps = self._cmd_speed_mps, np.zeros(len(ids))
        if tick.formation_active:
            base_down = self._altitude_base_down_m(telemetry, pos)
            self.guidance.altitude_base_down_m = base_down
            # altitudes above the mission's reference, for the fence's altitude band
            pos_alt = pos - np.column_stack((np.zeros((len(pos), 2)), base_down))
            active = np.array([i in streaming for i in ids])
            # what the station knows of a vehicle is as old as its telemetry plus the link's measured delay
            ages = np.array([fs.age_s(telemetry.get(i), now, float(commanded[k]))
                             + tick.delays_s.get(i, (tick.preflight_delay_s.get(i, 0.0), 0))[0]
                             for k, i in enumerate(ids)])  # fmt: skip
            landing = np.array([i in tick.landing or ((t := telemetry.get(i)) is not None and t.flight_mode == "LAND")
                                for i in ids])  # fmt: skip
            layered = self.guidance.layer_up_m > 0
            out = self.guidance.step(dt, pos, vel, active, advance=tick.advancing, age_s=ages, landing=landing)
            events += [TickEvent("formation", f"vehicle {ids[k]} is clear of the vehicles below: it leaves its take-off "
                                 "layer for the formation's altitude", ids[k])
                       for k in np.flatnonzero(layered & (self.guidance.layer_up_m == 0))]  # fmt: skip
            cmd = out.vel_ned_mps.copy()
            if out.safety is not None:
                pair = out.safety.closest_pair
                pair_ids = None if pair is None else tuple(ids[out.safety_rows[k]] for k in pair)
                actions += fs.predicted(out.safety.min_pair_distance_m, pair_ids, out.safety.feasible,
                                        streaming)  # fmt: skip
            actions += fs.restrict(cmd, pos_alt, vel, streaming)
            # whoever a failsafe stops gets a zero setpoint first (MAVSDK resends the last one on its own)
            for action in actions:
                if action.kind is FailsafeKind.HOLD_ALL:
                    cmd[:] = 0.0
                elif action.kind is not FailsafeKind.NOTE:
                    cmd[ids.index(action.system_id)] = 0.0
            self._cmd_speed_mps = np.where(active, np.hypot(cmd[:, 0], cmd[:, 1]), 0.0)
            setpoints = tuple(Setpoint(sid, (cmd[k, 0], cmd[k, 1], cmd[k, 2]), float(out.yaw_deg[k]))
                              for k, sid in enumerate(ids) if sid in streaming)  # fmt: skip
            self._track_formation_error(out.slot_error_m, active, tick.advancing)
            assignment = self.guidance.assignment_text()
            if assignment != self._assignment_logged:  # which vehicle flies which slot, and the stress used
                self._assignment_logged = assignment
                events.append(TickEvent("formation", f"assignment {assignment}"))
            # a vehicle follows the setpoints only once PX4 shows OFFBOARD (they stream before it switches, and a
            # vehicle that keeps still meanwhile is no lag to fit)
            obeying = active & np.array([(t := telemetry.get(i)) is not None and t.flight_mode == "OFFBOARD"
                                         for i in ids])  # fmt: skip
            events += [TickEvent("formation", text, sid, "warning")
                       for sid, text in self.response.update(vel[:, :2], cmd[:, :2], obeying)]  # fmt: skip
        after, flying = streaming, tick.formation_active
        for action in actions:
            after, flying = membership_after(action, after, flying)
        frame = self._frame(now, telemetry, out, flying, tick.advancing)
        log = {"ids": ids, "pos_ned_m": pos, "vel_ned_mps": vel, "cmd_ned_mps": cmd, "slots_ned_m": frame.slots_ne_m,
               "formation": frame.formation, "streaming": sorted(after), "min_separation_m": frame.min_separation_m,
               "formation_error_m": None if out is None else max_finite(out.slot_error_m),
               "lateness_s": tick.lateness_s, "response_lag_s": frame.response_lag_s}  # fmt: skip
        return TickOutput(setpoints, tuple(actions), tuple(events), frame, log, out)

    def _frame(self, now: float, telemetry: Mapping[int, VehicleTelemetry], out: GuidanceOutput | None,
               formation_active: bool, advancing: bool) -> TickFrame:  # fmt: skip
        g = self.guidance
        return TickFrame(
            time_s=now,
            telemetry=telemetry,
            links=tuple(self.failsafe.status(i) for i in self._ids),
            setpoint_age_s=(),
            slots_ne_m=g.sample.slots_ne_m,
            slot_error_m=None if out is None else out.slot_error_m,
            formation=g.formation_name,
            spacing_m=g.spacing_m,
            heading_deg=g.heading_deg,
            formation_active=formation_active,
            min_separation_m=self.failsafe.min_separation_now_m,
            response_lag_s=self.response.latest.lag_s,
            formation_settled=out is not None and out.undisturbed and advancing and g.settled(),
            reference_speed_mps=0.0 if out is None else float(np.hypot(*out.sample.center_vel_ne_mps)),
        )

    def _track_formation_error(self, slot_error_m: np.ndarray, active: np.ndarray, advancing: bool) -> None:
        """Largest formation error seen while the mission holds a settled formation (not during transitions)."""
        if not advancing:
            return
        err = max_finite(slot_error_m[active])
        if err is not None and self.guidance.settled():
            self.max_formation_error_m = max(err, self.max_formation_error_m or 0.0)

    def _altitude_base_down_m(self, telemetry: Mapping[int, VehicleTelemetry], pos_ned_m: np.ndarray) -> np.ndarray:
        """(N,) common-frame down of each vehicle's altitude zero: its home (``home``; 0 where not measured yet)
        or the shared origin (``origin``: zeros)."""
        if self._plan.altitude_reference == "origin":
            return np.zeros(len(self._ids))
        heights = np.array([np.nan if (t := telemetry.get(i)) is None or t.height_m is None else t.height_m
                            for i in self._ids])  # fmt: skip
        return nan_to_num(pos_ned_m[:, 2] + heights)
