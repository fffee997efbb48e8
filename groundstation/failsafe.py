"""Station failsafes as pure decisions over one tick's telemetry (time comes in as an argument).

Rules (each decision becomes one :class:`FailsafeAction`, which the station turns into an Event and commands):

- position telemetry older than ``limits.stale_after_s`` marks a vehicle STALE (LOST if its heartbeats stopped
  too), older than ``lost_after_s`` LOST. In formation, a follower going stale is dropped (the others go on) and is commanded to hold
  when it comes back; a leader going stale makes everyone hold.
- geofence (polygon or circle, plus the altitude band of ``limits``): a vehicle whose position, carried forward
  by its measured or commanded velocity for the stopping lookahead, leaves the fence holds before it (a leader:
  everyone holds).
- two vehicles in formation closer than ``limits.min_separation_m``, or predicted to come closer by the safety
  filter even on its braking plan (``core.safety``: the predicted closest approach, braking distance included,
  when the filter found no command that keeps the guarantee): the pair stops (holds; with a leader, all) before
  the breach.
- battery under ``limits.low_battery_pct`` in the air: that vehicle lands (a leader: the others hold).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from groundstation.core.limits import breach_within, pairwise_distances
from groundstation.link.fleet import VehicleTelemetry
from groundstation.mission.convert import geofence
from groundstation.mission.schema import Mission
from groundstation.state import LinkStatus

FENCE_LOOKAHEAD_MARGIN_S = 0.5  # added to the time to brake from full speed


@dataclass(frozen=True)
class FailsafeAction:
    """``kind``: "note" (event only), "drop" (leaves the formation), "hold_vehicle", "land_vehicle", "hold_all"."""

    kind: str
    system_id: int | None
    text: str
    level: str = "warning"


class FailsafeMonitor:
    """Latches what it has decided (so each failsafe fires once) and classifies each vehicle's link."""

    def __init__(self, mission: Mission, ids: list[int], leaders: set[int]) -> None:
        self._limits = mission.limits
        self._ids = ids
        self._leaders = leaders
        self.fence = geofence(mission)
        self.fence_polygon_ne: tuple[tuple[float, float], ...] = (
            tuple(map(tuple, mission.geofence.polygon_ned_m)) if mission.geofence and mission.geofence.polygon_ned_m
            else ()
        )  # fmt: skip
        self.fence_radius_m = mission.geofence.circle_radius_m if mission.geofence else None
        self._lookahead_s = (
            self._limits.max_speed_mps / self._limits.max_accel_mps2 + FENCE_LOOKAHEAD_MARGIN_S
        )
        self._status = {sid: LinkStatus.NOT_CONNECTED for sid in ids}
        self._dropped: set[int] = set()  # left the formation over their link: hold them when they come back
        self._landing: set[int] = set()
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

    def classify(self, telemetry: VehicleTelemetry | None, now_s: float) -> LinkStatus:
        if telemetry is None or not np.isfinite(telemetry.position_time_s):
            return LinkStatus.NOT_CONNECTED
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
        streaming: set[int],
        formation_active: bool,
    ) -> list[FailsafeAction]:
        """Link, battery and separation decisions for this tick; ``pos_ned_m`` (N, 3) in fleet order (NaN rows)."""
        actions = [a for sid in self._ids for a in self._link(sid, telemetry.get(sid), now_s, streaming,
                                                            formation_active)]  # fmt: skip
        actions += self._battery(telemetry)
        actions += self._separation(pos_ned_m, telemetry, streaming, formation_active)
        return actions

    def predicted(self, min_pair_m: float, pair: tuple[int, int] | None, feasible: bool,
                  streaming: set[int]) -> list[FailsafeAction]:  # fmt: skip
        """Separation by prediction: ``pair`` (system ids) whose predicted closest approach on the safety
        filter's braking plan is under the minimum, with no safe command left (``feasible`` False), stops."""
        if feasible or pair is None or not min_pair_m < self._limits.min_separation_m:
            return []
        return list(self._pair_stop(*pair, f"predicted {min_pair_m:.2f} m apart on their braking plan",
                                    streaming))  # fmt: skip

    def _pair_stop(self, i: int, j: int, why: str, streaming: set[int]) -> Iterable[FailsafeAction]:
        pair = frozenset((i, j))
        if pair in self._pairs or i not in streaming or j not in streaming:
            return
        self._pairs.add(pair)
        text = f"vehicles {i} and {j} {why} (< {self._limits.min_separation_m:g} m): the pair stops"
        if i in self._leaders or j in self._leaders:
            yield FailsafeAction("hold_all", i, f"{text}; a leader, so all vehicles hold", level="error")
        else:
            yield FailsafeAction("hold_vehicle", i, text, level="error")
            yield FailsafeAction("hold_vehicle", j, text, level="error")

    def restrict(
        self, cmd_ned_mps: np.ndarray, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, streaming: set[int]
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
            return FailsafeAction("hold_all", sid, f"{text}; leader, so all vehicles hold")
        return FailsafeAction("hold_vehicle", sid, text)

    def _link(
        self,
        sid: int,
        tel: VehicleTelemetry | None,
        now_s: float,
        streaming: set[int],
        formation_active: bool,
    ) -> Iterable[FailsafeAction]:
        old, new = self._status[sid], self.classify(tel, now_s)
        self._status[sid] = new
        if new == old or new == LinkStatus.NOT_CONNECTED:
            return
        age = np.inf if tel is None else tel.link_age_s(now_s)
        if new == LinkStatus.OK:
            if sid in self._dropped:
                self._dropped.discard(sid)
                yield FailsafeAction("hold_vehicle", sid, f"vehicle {sid} link back: commanded to hold")
            elif old != LinkStatus.NOT_CONNECTED:
                yield FailsafeAction("note", sid, f"vehicle {sid} link back", level="info")
            return
        what = f"vehicle {sid} {new.value}: telemetry {age:.1f} s old"
        if old != LinkStatus.OK:
            yield FailsafeAction("note", sid, what)
        elif formation_active and sid in streaming:
            self._dropped.add(sid)
            if sid in self._leaders:
                yield FailsafeAction(
                    "hold_all", sid, f"{what}; leader lost, all vehicles hold", level="error"
                )
            else:
                yield FailsafeAction("drop", sid, f"{what}; dropped from the formation, the others go on")
        else:
            yield FailsafeAction("note", sid, what)

    def _battery(self, telemetry: Mapping[int, VehicleTelemetry]) -> Iterable[FailsafeAction]:
        for sid in self._ids:
            tel = telemetry.get(sid)
            if tel is None or tel.battery_pct is None or sid in self._landing or not tel.in_air:
                continue
            if tel.battery_pct < self._limits.low_battery_pct:
                self._landing.add(sid)
                text = f"vehicle {sid} battery {tel.battery_pct:.0f} % (< {self._limits.low_battery_pct:g} %): landing"
                yield FailsafeAction("land_vehicle", sid, text)
                if sid in self._leaders:
                    yield FailsafeAction(
                        "hold_all", sid, f"leader {sid} landing on low battery: all vehicles hold"
                    )

    def _separation(
        self,
        pos_ned_m: np.ndarray,
        telemetry: Mapping[int, VehicleTelemetry],
        streaming: set[int],
        formation_active: bool,
    ) -> Iterable[FailsafeAction]:
        flying = [k for k, sid in enumerate(self._ids)
                  if (t := telemetry.get(sid)) is not None and t.in_air and np.isfinite(pos_ned_m[k]).all()]  # fmt: skip
        if len(flying) < 2:
            self.min_separation_now_m = None
            return
        dist = pairwise_distances(pos_ned_m[flying, :2])
        iu = np.triu_indices(len(flying), 1)
        self.min_separation_now_m = float(dist[iu].min())
        if not formation_active:
            return
        seen = self.min_separation_seen_m
        self.min_separation_seen_m = (
            self.min_separation_now_m if seen is None else min(seen, self.min_separation_now_m)
        )
        close = dist[iu] < self._limits.min_separation_m
        for a, b in zip(iu[0][close], iu[1][close], strict=True):
            yield from self._pair_stop(self._ids[flying[a]], self._ids[flying[b]], f"{dist[a, b]:.2f} m apart",
                                       streaming)  # fmt: skip
