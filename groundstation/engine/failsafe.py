"""Station failsafes as pure decisions over one tick's telemetry (time comes in as an argument).

Rules (each decision becomes one :class:`FailsafeAction`, which the station turns into an Event and commands):

- position telemetry older than ``limits.stale_after_s`` marks a vehicle STALE (LOST if its heartbeats stopped
  too), older than ``lost_after_s`` LOST; so does frozen telemetry (positions arriving but position and velocity
  unchanged beyond PX4's hover noise for ``stale_after_s``, see ``link.telemetry.UNCHANGED_POSITION_M``) in the
  air, which makes the vehicle LOST. In formation, a follower going stale or lost is dropped (the others go on)
  and commanded to hold (its uplink may still work), again when it comes back; a leader makes everyone hold.
- a vehicle flying in the formation that leaves OFFBOARD without the station asking (PX4's own failsafe, an RC
  takeover) is out of the formation and keeps what it does: a follower is dropped, a leader makes the others hold.
- geofence (polygon or circle, plus the altitude band of ``limits``): a vehicle whose position, carried forward
  by its measured or commanded velocity for the stopping lookahead, leaves the fence holds before it (a leader:
  everyone holds).
- two vehicles in the air closer than ``limits.min_separation_m`` horizontally, their reported altitudes less than
  ``mission.plan.vertical_clearance_m`` apart (in the formation or not: a held, dropped,
  landing or lost vehicle counts at its last known position), or predicted to come closer by the safety filter
  even on its braking plan (``core.safety``: the predicted closest approach, braking distance included, when the
  filter found no command that keeps the guarantee): whoever of the pair is in the formation stops (holds; with a
  leader, all) before the breach. A pair of which neither is in the formation (both landing, holding or
  returning under PX4's own control, also after the formation ended) is reported, once: the station steers
  neither, and a hold would only stop their descent in place.
- battery under ``limits.low_battery_pct`` in the air: that vehicle lands (a leader: the others hold).
- a link whose delay, measured in flight (``groundstation.engine.link_delay``), exceeds what the safety prediction
  allows: a follower is dropped and held (an obstacle to the others), a leader makes everyone hold.
- no hold overrides a vehicle's own safety action (landing or returning): see :meth:`FailsafeMonitor.own_action`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from groundstation.core.limits import breach_within, separation_m
from groundstation.engine.state import LinkStatus
from groundstation.link.types import VehicleTelemetry
from groundstation.mission.plan import FlightPlan, vertical_clearance_m

FENCE_LOOKAHEAD_MARGIN_S = 0.5  # added to the time to brake from full speed
# A noise-free vehicle (the emulator's ``fast`` profile) hovering reports the same values for ever; unchanged
# values count as frozen only when they say the vehicle moves, or the station commands it to, faster than these.
FROZEN_REPORTED_SPEED_MPS = 0.05
FROZEN_COMMANDED_SPEED_MPS = 0.3
SAFETY_MODES = ("LAND", "RETURN_TO_LAUNCH")  # a vehicle in one of these is doing its own safety action
PILOT_MODES = ("MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE")


class FailsafeKind(enum.StrEnum):
    """What a failsafe decision makes the station do."""

    NOTE = "note"  # an event only
    DROP = "drop"  # the vehicle leaves the formation and is held (its uplink may still work)
    LEFT = "left"  # it left the formation by itself: no command, it keeps what it does
    HOLD_VEHICLE = "hold_vehicle"
    LAND_VEHICLE = "land_vehicle"
    HOLD_ALL = "hold_all"  # the formation stops, every vehicle holds


@dataclass(frozen=True)
class FailsafeAction:
    """One decision: its kind, the vehicle it is about (None: the fleet) and the operator's text."""

    kind: FailsafeKind
    system_id: int | None
    text: str
    level: str = "warning"


class FailsafeMonitor:
    """Latches what it has decided (so each failsafe fires once) and classifies each vehicle's link."""

    def __init__(self, plan: FlightPlan, ids: list[int], leaders: set[int]) -> None:
        self._limits = plan.limits
        self._vertical_clearance_m = vertical_clearance_m(plan.limits)
        self._ids = ids
        self._leaders = leaders
        self.fence = plan.geofence
        self._lookahead_s = (
            self._limits.max_speed_mps / self._limits.max_accel_mps2 + FENCE_LOOKAHEAD_MARGIN_S
        )
        self._status = {sid: LinkStatus.NOT_CONNECTED for sid in ids}
        self._dropped: set[int] = set()  # left the formation over their link: hold them when they come back
        self._landing: set[int] = set()
        self._offboard: set[int] = set()  # seen flying in OFFBOARD in this formation flight
        self._pairs: set[frozenset[int]] = set()
        self._fenced: set[int] = set()
        self.min_separation_now_m: float | None = None
        self.min_separation_seen_m: float | None = None  # over the ticks flown in formation

    def status(self, system_id: int) -> LinkStatus:
        return self._status[system_id]

    def reset(self) -> None:
        """A new formation flight starts: separation and fence decisions may fire again."""
        self._pairs.clear()
        self._fenced.clear()
        self._offboard.clear()

    def own_action(self, system_id: int, telemetry: VehicleTelemetry | None) -> bool:
        """The vehicle is landing or returning on its own safety action (PX4's or this station's low-battery
        land): no hold may override it."""
        return system_id in self._landing or (telemetry is not None and telemetry.flight_mode in SAFETY_MODES)

    def frozen_s(self, telemetry: VehicleTelemetry, commanded_mps: float = 0.0) -> float:
        """How long the telemetry of a vehicle in the air has been frozen (0: it is not): positions arriving
        with position and velocity unchanged, while they say it moves or the station commands it to."""
        unchanged = telemetry.unchanged_s()
        if not telemetry.in_air or unchanged <= 0.0:
            return 0.0
        vel = telemetry.vel_ned_mps
        moving = vel is not None and float(np.hypot(vel[0], vel[1])) > FROZEN_REPORTED_SPEED_MPS
        return unchanged if moving or commanded_mps > FROZEN_COMMANDED_SPEED_MPS else 0.0

    def age_s(self, telemetry: VehicleTelemetry | None, now_s: float, commanded_mps: float = 0.0) -> float:
        """Age of what the station knows of a vehicle: since its last position, or since its telemetry froze."""
        if telemetry is None:
            return np.inf
        return max(telemetry.link_age_s(now_s), self.frozen_s(telemetry, commanded_mps))

    def classify(self, telemetry: VehicleTelemetry | None, now_s: float, commanded_mps: float = 0.0) -> LinkStatus:
        if telemetry is None or not math.isfinite(telemetry.position_time_s):
            return LinkStatus.NOT_CONNECTED
        if self.frozen_s(telemetry, commanded_mps) > self._limits.stale_after_s:
            return LinkStatus.LOST
        age = telemetry.link_age_s(now_s)
        if age > self._limits.lost_after_s:
            return LinkStatus.LOST
        if age > self._limits.stale_after_s:  # positions stopped; no heartbeat either means lost
            return LinkStatus.STALE if telemetry.connected else LinkStatus.LOST
        return LinkStatus.OK  # positions flowing: a few lost heartbeats (MAVSDK's 3 s timeout) do not matter

    def update(
        self,
        now_s: float,
        telemetry: Mapping[int, VehicleTelemetry],
        pos_ned_m: np.ndarray,
        streaming: AbstractSet[int],
        formation_active: bool,
        commanded_mps: np.ndarray | None = None,
    ) -> list[FailsafeAction]:
        """Link, mode, battery and separation decisions for this tick; ``pos_ned_m`` (N, 3) in fleet order (NaN
        rows); ``commanded_mps`` (N,) the horizontal speeds commanded at the last tick."""
        cmd = np.zeros(len(self._ids)) if commanded_mps is None else commanded_mps
        actions = [a for k, sid in enumerate(self._ids)
                   for a in self._link(sid, telemetry.get(sid), now_s, streaming, formation_active, float(cmd[k]))]  # fmt: skip
        if formation_active:
            actions += [a for sid in self._ids if sid in streaming for a in self._mode(sid, telemetry.get(sid))]
        actions += self._battery(telemetry)
        actions += self._separation(pos_ned_m, telemetry, streaming, formation_active)
        return actions

    def predicted(self, min_pair_m: float, pair: tuple[int, int] | None, feasible: bool,
                  streaming: AbstractSet[int]) -> list[FailsafeAction]:  # fmt: skip
        """Separation by prediction: ``pair`` (system ids) whose predicted closest approach on the safety
        filter's braking plan is under the minimum, with no safe command left (``feasible`` False), stops."""
        if feasible or pair is None or not min_pair_m < self._limits.min_separation_m:
            return []
        return list(self._pair_stop(*pair, f"predicted {min_pair_m:.2f} m apart on their braking plan",
                                    streaming))  # fmt: skip

    def slow_links(self, delays_s: Mapping[int, tuple[float, int]], allowed_s: float,
                   streaming: AbstractSet[int]) -> list[FailsafeAction]:  # fmt: skip
        """Vehicles in the formation whose measured one-way delay ((delay, probes) by system id) is over
        ``allowed_s``: out of the formation (it only ever fires for a vehicle still in it)."""
        actions = []
        for sid, (delay, probes) in sorted(delays_s.items()):
            if sid not in streaming or delay <= allowed_s:
                continue
            text = (f"vehicle {sid} link delay {delay:.2f} s one way (half the second fastest of its last {probes} timed "
                    f"parameter reads), more than the {allowed_s:.2f} s the safety prediction allows")  # fmt: skip
            if sid in self._leaders:
                actions.append(FailsafeAction(FailsafeKind.HOLD_ALL, sid, f"{text}; leader, all vehicles hold",
                                              level="error"))  # fmt: skip
            else:
                actions.append(FailsafeAction(FailsafeKind.DROP, sid, f"{text}; dropped from the formation and held, "
                                                                      "the others go on", level="error"))  # fmt: skip
        return actions

    def _pair_stop(self, i: int, j: int, why: str, streaming: AbstractSet[int]) -> Iterable[FailsafeAction]:
        """The members of the pair flying in the formation stop (a leader among them: all); a pair of which
        neither is in the formation is only reported (the station commands neither)."""
        pair = frozenset((i, j))
        if pair in self._pairs:
            return
        self._pairs.add(pair)
        text = f"vehicles {i} and {j} {why} (< {self._limits.min_separation_m:g} m)"
        flying = [k for k in (i, j) if k in streaming]
        if not flying:
            yield FailsafeAction(FailsafeKind.NOTE, i, f"{text}; neither is in the formation", level="error")
        elif any(k in self._leaders for k in flying):
            yield FailsafeAction(FailsafeKind.HOLD_ALL, flying[0], f"{text}: the pair stops; a leader, so all vehicles hold",
                                 level="error")  # fmt: skip
        else:
            out = [k for k in (i, j) if k not in streaming]
            why_out = f" (vehicle {out[0]} is out of the formation)" if out else ""
            for k in flying:
                yield FailsafeAction(FailsafeKind.HOLD_VEHICLE, k, f"{text}: the pair stops{why_out}", level="error")

    def restrict(
        self, cmd_ned_mps: np.ndarray, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, streaming: AbstractSet[int]
    ) -> list[FailsafeAction]:
        """Geofence: vehicles about to leave the fence with their measured or commanded velocity hold."""
        if self.fence is None:
            return []
        rows = [k for k, sid in enumerate(self._ids) if sid in streaming and sid not in self._fenced
                and np.isfinite(pos_ned_m[k]).all()]  # fmt: skip
        if not rows:
            return []
        pos = pos_ned_m[rows]
        breach = breach_within(pos, cmd_ned_mps[rows], self.fence, self._lookahead_s)
        breach |= breach_within(pos, np.nan_to_num(vel_ned_mps[rows]), self.fence, self._lookahead_s)
        actions = []
        for k in np.asarray(rows)[breach]:
            sid = self._ids[k]
            self._fenced.add(sid)
            actions.append(self._stop(sid, f"vehicle {sid} would leave the geofence within "
                                           f"{self._lookahead_s:.1f} s: holding before the fence"))  # fmt: skip
        return actions

    # -- rules ---------------------------------------------------------------------------------------------

    def _stop(self, sid: int, text: str) -> FailsafeAction:
        if sid in self._leaders:
            return FailsafeAction(FailsafeKind.HOLD_ALL, sid, f"{text}; leader, so all vehicles hold")
        return FailsafeAction(FailsafeKind.HOLD_VEHICLE, sid, text)

    def _link(
        self,
        sid: int,
        tel: VehicleTelemetry | None,
        now_s: float,
        streaming: AbstractSet[int],
        formation_active: bool,
        commanded_mps: float,
    ) -> Iterable[FailsafeAction]:
        old, new = self._status[sid], self.classify(tel, now_s, commanded_mps)
        self._status[sid] = new
        if new == old or new == LinkStatus.NOT_CONNECTED:
            return
        age = np.inf if tel is None else tel.link_age_s(now_s)
        frozen = 0.0 if tel is None else self.frozen_s(tel, commanded_mps)
        if new == LinkStatus.OK:
            if sid in self._dropped:
                self._dropped.discard(sid)
                yield FailsafeAction(FailsafeKind.HOLD_VEHICLE, sid, f"vehicle {sid} link back: commanded to hold")
            elif old != LinkStatus.NOT_CONNECTED:
                yield FailsafeAction(FailsafeKind.NOTE, sid, f"vehicle {sid} link back", level="info")
            return
        what = (f"vehicle {sid} {new.value}: telemetry frozen for {frozen:.1f} s (position and velocity unchanged "
                f"while it arrives)" if frozen > self._limits.stale_after_s
                else f"vehicle {sid} {new.value}: telemetry {age:.1f} s old")  # fmt: skip
        if old != LinkStatus.OK:
            yield FailsafeAction(FailsafeKind.NOTE, sid, what)
        elif formation_active and sid in streaming:
            self._dropped.add(sid)
            if sid in self._leaders:
                yield FailsafeAction(
                    FailsafeKind.HOLD_ALL, sid, f"{what}; leader lost, all vehicles hold", level="error"
                )
            else:
                yield FailsafeAction(FailsafeKind.DROP, sid, f"{what}; dropped from the formation and held, the others go on")
        else:
            yield FailsafeAction(FailsafeKind.NOTE, sid, what)

    def _mode(self, sid: int, tel: VehicleTelemetry | None) -> Iterable[FailsafeAction]:
        """A vehicle of the formation seen in OFFBOARD that is now in another mode left it by itself."""
        if tel is None:
            return
        if tel.flight_mode == "OFFBOARD":
            self._offboard.add(sid)
            return
        if sid not in self._offboard:
            return  # not switched yet (the formation is starting)
        self._offboard.discard(sid)
        mode = tel.flight_mode
        if mode in PILOT_MODES:
            who = "a pilot took it (RC takeover)"
        elif mode in ("HOLD", *SAFETY_MODES):
            who = "PX4's failsafe (offboard loss, battery, geofence or GPS)"
        else:
            who = "PX4 or another ground station"
        said = f"; PX4 said: {tel.last_status_text!r}" if tel.last_status_text else ""
        text = f"vehicle {sid} left OFFBOARD without the station asking: {who} switched it to {mode}{said}"
        if sid in self._leaders:
            yield FailsafeAction(FailsafeKind.HOLD_ALL, sid, f"{text}; leader out of the formation, the others hold",
                                 level="error")  # fmt: skip
        else:
            yield FailsafeAction(FailsafeKind.LEFT, sid, f"{text}; out of the formation, the others go on", level="error")

    def _battery(self, telemetry: Mapping[int, VehicleTelemetry]) -> Iterable[FailsafeAction]:
        for sid in self._ids:
            tel = telemetry.get(sid)
            if tel is None or tel.battery_pct is None or sid in self._landing or not tel.in_air:
                continue
            if tel.battery_pct < self._limits.low_battery_pct:
                self._landing.add(sid)
                text = f"vehicle {sid} battery {tel.battery_pct:.0f} % (< {self._limits.low_battery_pct:g} %): landing"
                yield FailsafeAction(FailsafeKind.LAND_VEHICLE, sid, text)
                if sid in self._leaders:
                    yield FailsafeAction(
                        FailsafeKind.HOLD_ALL, sid, f"leader {sid} landing on low battery: all vehicles hold"
                    )

    def _separation(
        self,
        pos_ned_m: np.ndarray,
        telemetry: Mapping[int, VehicleTelemetry],
        streaming: AbstractSet[int],
        formation_active: bool,
    ) -> Iterable[FailsafeAction]:
        flying = [k for k, sid in enumerate(self._ids)
                  if (t := telemetry.get(sid)) is not None and t.in_air and np.isfinite(pos_ned_m[k]).all()]  # fmt: skip
        if len(flying) < 2:
            self.min_separation_now_m = None
            return
        pos = pos_ned_m[flying]
        a, b = _pairs(len(flying))
        gaps = separation_m(pos[a] - pos[b], self._vertical_clearance_m)  # (pairs,)
        self.min_separation_now_m = float(gaps.min())
        if formation_active:
            seen = self.min_separation_seen_m
            self.min_separation_seen_m = (
                self.min_separation_now_m if seen is None else min(seen, self.min_separation_now_m)
            )
        close = gaps < self._limits.min_separation_m
        for i, j, gap in zip(a[close], b[close], gaps[close], strict=True):
            yield from self._pair_stop(self._ids[flying[i]], self._ids[flying[j]], f"{gap:.2f} m apart",
                                       streaming)  # fmt: skip


@lru_cache(maxsize=16)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 1)``, read-only (built once per fleet size)."""
    iu = np.triu_indices(n, 1)
    for a in iu:
        a.flags.writeable = False
    return iu
