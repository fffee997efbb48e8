"""Per-tick guidance: mission reference + pure core -> NED velocity setpoints with yaw for the whole fleet.

Horizontal: the velocity-level formation law (``core.velocity_law``): slot velocity and acceleration
feed-forward through the inverse of the vehicle model (the mission's ``vehicle:`` section), PI feedback on the
measured positions (leaders: their slots; followers: the stress-weighted consensus), APF avoidance as velocities,
speed-limited and rate-limited to the acceleration limit. Its gains are designed once from the vehicle model
(``design_gains``). Vertical: a PI loop (``core.altitude``) on down toward the mission altitude above each vehicle's
altitude zero (``altitude_base_down_m``: its home or the shared origin, per the mission's ``altitude_reference``),
plus the height of its take-off layer (``layer_up_m``, ``mission.plan.takeoff_layers``: vehicles that took off too
close together for one altitude) until it is horizontally clear of every vehicle lower than it
(``LAYER_CLEAR_M`` beyond the safety filter's pair distance, which the filter then keeps): it descends only where
no one is below. Pairs whose reported altitudes differ by ``vertical_clearance_m`` are apart for the separation
failsafes (the filter still separates them horizontally). Yaw: the formation heading.

Two references: the mission's (mission time advances only while the mission runs), or a manual one built through
the same generator when the operator starts a formation or switches shape outside a mission.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.altitude import AltitudeHold
from groundstation.core.apf import Obstacles
from groundstation.core.arrays import nan_to_num
from groundstation.core.control import clamp_norm
from groundstation.core.formation import SHAPES
from groundstation.core.frames import GeodeticOrigin
from groundstation.core.limits import px4_land_point_ne
from groundstation.core.safety import MovingBodies, SafetyFilter, SafetyResult
from groundstation.core.velocity_law import VelocityBlend, VelocityLaw
from groundstation.engine.state import Obstacle
from groundstation.errors import FormationError
from groundstation.mission.plan import (
    FlightPlan,
    FormationStep,
    GotoStep,
    HoldStep,
    Step,
    vertical_clearance_m,
)
from groundstation.mission.reference import Reference, ReferenceSample

OTHER_RADIUS_M = 0.3  # uncertainty radius of a vehicle out of the formation, measured this tick
OTHER_GROWTH_MPS = 1.0  # and its growth with the age of its telemetry, until it must have stopped:
# a vehicle out of the formation has been sent a zero setpoint and HOLD, and without a link PX4 holds by itself
# after COM_OF_LOSS_T (1 s); then it brakes (its last speed / the vehicle's acceleration), plus this margin
OTHER_STOPPED_AFTER_S = 1.0
OTHER_STOP_MARGIN_S = 0.5
OTHER_EXTRAPOLATE_MAX_S = 1.0  # its last position is carried by its last velocity for at most this long
# a vehicle in PX4's AUTO.LAND holds its land point, and strays from it at up to this speed
# (0.42-0.49 m/s seen in the Monte Carlo's landings, seed 1 trial 232), up to limits.land_drift_m: its body is a disc
# there, at rest, growing at that rate, so the vehicles still in the formation make room gradually rather than at the
# step of a wider body (which pushed them at 2.8 m/s)
LAND_DRIFT_GROWTH_MPS = 0.5
LAYER_CLEAR_M = 0.5  # a vehicle leaves its take-off layer this far beyond the filter's pair distance from all below
SETTLE_S = 4.0  # time after a formation change (or the start) before its error counts as settled


@dataclass(frozen=True)
class GuidanceOutput:
    """One tick's commands, fleet order. Arrays: (N, 3) NED m/s, (N,) degrees, (N, 2) metres, (N,) metres."""

    vel_ned_mps: np.ndarray
    yaw_deg: np.ndarray
    slots_ne_m: np.ndarray
    slot_error_m: np.ndarray  # horizontal distance to the slot; NaN where unknown or out of the formation
    sample: ReferenceSample
    safety: SafetyResult | None  # the safety filter's verdict on the vehicles in the formation (None: none flying)
    safety_rows: np.ndarray  # fleet indices of the safety filter's rows
    undisturbed: bool  # no vehicle within an obstacle's influence radius and no command changed by the filter


class Guidance:
    """Holds the reference in use, mission time and the commanded velocity state."""

    def __init__(self, plan: FlightPlan) -> None:
        self.plan = plan
        self.params = plan.control
        self.set_origin(None)
        self.mission_reference = Reference.from_plan(plan)
        self._reference = self.mission_reference
        self._steps = plan.steps
        self._changes: tuple[Reference, tuple[Step, ...], tuple[tuple[float, float], ...]] | None = None
        self.in_mission = True
        self.time_s = 0.0
        self._clock_s = 0.0  # the ticks' own clock (every step advances it; time_s stands still in a hold)
        self._landing_since_s = np.full(len(plan.fleet), np.nan)  # _clock_s when each began AUTO.LAND
        self._landing_from_ne_m = np.full((len(plan.fleet), 2), np.nan)  # and its land point (common NE frame)
        self._sample = self._reference.at(0.0)
        self._vel_cmd_ne: np.ndarray | None = None  # last horizontal command (rate limit)
        self._altitude = AltitudeHold(len(plan.fleet))
        self._blend = VelocityBlend(len(plan.fleet))  # the velocity the law feeds back
        self._law: VelocityLaw | None = None  # of the formation in force, the obstacles and the params
        self.vehicle_model = plan.vehicle_model
        self.gains = plan.gains
        self._fence = plan.geofence
        self._safety: tuple[bytes, SafetyFilter] | None = None  # (active mask, its filter)
        self._path = tuple(tuple(map(float, p)) for p in self.mission_reference.path_ne_m())
        self._assignment_text: tuple[object, str] = (None, "")  # (assignment, its text)
        # (N,) common-frame down of each vehicle's altitude zero (the station sets it; zeros: the shared origin)
        self.altitude_base_down_m = np.zeros(len(plan.fleet))
        # (N,) metres above the mission altitude of each vehicle's take-off layer (the station sets it at take-off)
        self.layer_up_m = np.zeros(len(plan.fleet))
        self._vertical_clearance_m = vertical_clearance_m(plan.limits)

    def set_origin(self, origin: GeodeticOrigin | None) -> None:
        """Place the obstacles (lat/lon ones need the shared origin: the mission's, else the first home)."""
        placeable = origin is not None or all(o.local for o in self.plan.obstacles)
        self.obstacles_core: Obstacles = self.plan.obstacles_ne(origin) if placeable else Obstacles.empty()
        self._safety = None  # rebuilt with the placed obstacles
        o = self.obstacles_core
        self.obstacles = tuple(
            Obstacle(float(c[0]), float(c[1]), float(rc), float(ri))
            for c, rc, ri in zip(o.centers_ne_m, o.collision_radius_m, o.influence_radius_m, strict=True)
        )

    # -- what the formation is now -------------------------------------------------------------------------

    @property
    def formation_name(self) -> str:
        return self._sample.shape

    @property
    def spacing_m(self) -> float:
        """Spacing of the formation step in force (the first one from time 0), metres."""
        ref, spacing = self._reference, self.plan.spacing_m
        for k, st in enumerate(self._steps):
            if isinstance(st, FormationStep):
                if ref.step_start_s[k] > self.time_s:
                    break
                spacing = st.spacing_m or self.plan.spacing_m
        return float(spacing)

    @property
    def heading_deg(self) -> float:
        return float(np.degrees(self._sample.heading_rad) % 360.0)

    @property
    def sample(self) -> ReferenceSample:
        return self._sample

    def slots_ne_tuple(self) -> tuple[tuple[float, float], ...]:
        return tuple((float(n), float(e)) for n, e in self._sample.slots_ne_m)

    def path_ne_tuple(self) -> tuple[tuple[float, float], ...]:
        return self._path if self.in_mission else ()

    def settled(self) -> bool:
        """No formation change in progress, and at least ``SETTLE_S`` of reference time since the last one
        finished (or the start). (A change in progress counted as settled once ``SETTLE_S`` had passed since the
        one before: the slots' transition entered the hover figures.)"""
        t = self.time_s
        changes = self._formation_changes()
        if any(start <= t < end for start, end in changes):
            return False
        last = max((end for _, end in changes if end <= t), default=0.0)
        return t >= last + SETTLE_S

    def _formation_changes(self) -> tuple[tuple[float, float], ...]:
        """(start, end) reference times (s) of the formation changes of the reference in use; built once per
        reference (``settled`` asks twice a tick)."""
        ref, steps = self._reference, self._steps
        cached = self._changes
        if cached is None or cached[0] is not ref or cached[1] is not steps:
            spans = tuple((ref.step_start_s[k], ref.step_end_s[k]) for k, st in enumerate(steps)
                          if isinstance(st, FormationStep))  # fmt: skip
            self._changes = cached = (ref, steps, spans)
        return cached[2]

    def step_done(self, index: int) -> bool:
        """Mission time has passed the end of mission step ``index``."""
        return self.in_mission and self.time_s >= self.mission_reference.step_end_s[index] - 1e-9

    # -- changing the reference ----------------------------------------------------------------------------

    def begin(self, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, *, mission: bool) -> None:
        """Formation starts: follow the mission reference from its current time, or hold the formation in force
        around the fleet's current centroid. The commanded velocity starts from the measured one; the law's
        integral and feed-forward states start from zero, as does the altitude loop's integral."""
        self._vel_cmd_ne = np.nan_to_num(vel_ned_mps[:, :2])
        self._altitude.reset()
        self._safety = None
        self._blend = VelocityBlend(len(self.plan.fleet))
        if self._law is not None:
            self._law.reset()
        if mission:
            if self.time_s == 0.0 and np.isfinite(pos_ned_m[:, :2]).all():  # assemble from where they are
                self.mission_reference = Reference.from_plan(self.plan, start_positions_ne_m=pos_ned_m[:, :2])
            self._reference, self._steps, self.in_mission = self.mission_reference, self.plan.steps, True
        else:
            centre = np.nanmean(pos_ned_m[:, :2], axis=0)
            known = np.isfinite(pos_ned_m[:, :2]).all()
            self._manual(self._sample.shape, None, None, np.nan_to_num(centre), blend=False,
                         positions=pos_ned_m[:, :2] if known else None)  # fmt: skip
        self._sample = self._reference.at(self.time_s)

    def set_formation(self, shape: str, spacing_m: float | None, heading_deg: float | None) -> None:
        """Operator switch outside a mission: blend from the formation in force to ``shape`` over the mission's
        transition time, around the current reference centre. FormationError if the fleet cannot fly it."""
        if shape not in SHAPES:
            raise FormationError(f"unknown formation shape {shape!r} (expected one of {', '.join(SHAPES)})")
        if spacing_m is not None and not spacing_m > 0:
            raise FormationError(f"spacing must be a positive number of metres, got {spacing_m}")
        previous = self._reference, self._steps, self.in_mission, self.time_s
        self._manual(shape, spacing_m, heading_deg, self._sample.center_ne_m, blend=True)
        closest_m = self._closest_slots_m()
        if closest_m < self.plan.limits.min_separation_m:
            self._reference, self._steps, self.in_mission, self.time_s = previous
            raise FormationError(
                f"the change to {shape} would bring two slots {closest_m:.1f} m apart "
                f"(< {self.plan.limits.min_separation_m:g} m minimum separation); try a larger spacing"
            )
        self._sample = self._reference.at(self.time_s)

    def return_to(self, centre_ne_m: np.ndarray, speed_mps: float) -> None:
        """The formation in force (shape, spacing, heading, the same vehicles on the same slots) flies to
        ``centre_ne_m`` (2,) common NE metres at ``speed_mps`` and holds there: a manual reference (the leaders'
        path planned around the obstacles as a mission's goto). FormationError if it cannot be flown."""
        goto = GotoStep(waypoints_ne_m=((float(centre_ne_m[0]), float(centre_ne_m[1])),), speed_mps=float(speed_mps),
                        corner_radius_m=0.0, face_path=False)  # fmt: skip
        self._fly_manual((self._formation_in_force(), goto, HoldStep(duration_s=0.0)), self._sample.center_ne_m,
                         self._sample.slots_ne_m)  # fmt: skip
        self._sample = self._reference.at(0.0)

    def reference_done(self) -> bool:
        """The reference in use has reached its end (a manual one: its last slots hold from then on)."""
        return self.time_s >= self._reference.duration_s - 1e-9

    @property
    def mission_start_centre_ne_m(self) -> np.ndarray:
        """(2,) common NE metres: where the mission's first formation assembles (its start centre)."""
        return np.asarray(self.mission_reference.at(0.0).center_ne_m, dtype=float)

    def restart_mission(self) -> None:
        """A mission run starts: its reference from mission time 0."""
        self._reference, self._steps, self.in_mission, self.time_s = (
            self.mission_reference, self.plan.steps, True, 0.0)  # fmt: skip

    def _closest_slots_m(self) -> float:
        """Smallest distance between two slots of the reference in use over its changes (exact), and in force."""
        ref = self._reference
        closest = min(a.closest_m for a in ref.assignments)
        slots = ref.at(ref.duration_s).slots_ne_m
        d = np.linalg.norm(slots[:, None] - slots[None], axis=-1)
        return float(min(closest, d[np.triu_indices(ref.n, 1)].min()))

    def starts_at_rest(self, index: int) -> bool:
        """Mission step ``index`` starts with the formation at rest (the settle gate may hold mission time)."""
        return self.mission_reference.step_start_speed_mps[index] == 0.0

    def assignment_text(self) -> str:
        """The slot assignment in force and its stress matrix, for the log."""
        a = self._reference.assignments[self._sample.formation_index]
        if self._assignment_text[0] is not a:  # formatted once per assignment (asked every tick)
            stress = np.array2string(a.stress, precision=3, suppress_small=True, max_line_width=200)
            self._assignment_text = (a, f"{a.shape}: vehicle -> slot {list(a.slot_of_vehicle)}, stress {stress}")
        return self._assignment_text[1]

    def _manual(self, shape: str, spacing_m: float | None, heading_deg: float | None, centre: np.ndarray,
                *, blend: bool, positions: np.ndarray | None = None) -> None:  # fmt: skip
        target = FormationStep(shape=shape, spacing_m=spacing_m or self.spacing_m or None,
                               heading_deg=self.heading_deg if heading_deg is None else heading_deg,
                               transition_s=None, wait=True)  # fmt: skip
        hold = HoldStep(duration_s=0.0)
        steps = (self._formation_in_force(), target, hold) if blend else (target, hold)
        # the slots in force keep their vehicles (blend); a new formation is assigned from where they are
        self._fly_manual(steps, centre, self._sample.slots_ne_m if blend or positions is None else positions)

    def _formation_in_force(self) -> FormationStep:
        """The formation flown now (shape, spacing, heading) as a step a manual reference starts from."""
        return FormationStep(shape=self._sample.shape, spacing_m=self.spacing_m or None,
                             heading_deg=self.heading_deg, transition_s=None, wait=True)  # fmt: skip

    def _fly_manual(self, steps: tuple[Step, ...], centre_ne_m: np.ndarray, start_ne_m: np.ndarray) -> None:
        """Follow a manual reference of ``steps`` from ``centre_ne_m``, its vehicles assigned from ``start_ne_m``
        (n, 2) common NE metres, from its time 0. FormationError if the fleet cannot fly it."""
        self._reference = Reference.from_plan(self.plan, np.asarray(centre_ne_m, dtype=float),
                                              start_positions_ne_m=start_ne_m, steps=steps)
        self._steps = steps
        self.in_mission, self.time_s = False, 0.0

    def _velocity_law(self, sample: ReferenceSample) -> VelocityLaw:
        """The law of ``sample``'s formation with the placed obstacles, rebuilt (keeping its integral and
        feed-forward states) only when the formation in force or the obstacles change."""
        law = self._law
        formation, obstacles = sample.formation, self.obstacles_core
        if law is None or law.formation is not formation or law.obstacles is not obstacles:
            new = VelocityLaw(formation, obstacles, self.params, self.gains)
            if law is not None:
                new.carry_from(law)
            law = self._law = new
        return law

    def _safety_filter(self, active: np.ndarray) -> SafetyFilter:
        """The filter over the vehicles in the formation (rebuilt when that set changes: its observer starts
        from their measured states)."""
        key = active.tobytes()
        if self._safety is None or self._safety[0] != key:
            lim = self.plan.limits
            f = SafetyFilter(int(active.sum()), self.vehicle_model, 1.0 / self.plan.rate_hz,
                             min_separation_m=lim.min_separation_m, obstacles=self.obstacles_core,
                             fence=self._fence, design_speed_mps=lim.max_speed_mps,
                             margin_m=lim.estimate_margin_m)  # fmt: skip
            self._safety = (key, f)
        return self._safety[1]

    def _filtered(self, cmd_ne: np.ndarray, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray,
                  active: np.ndarray, age_s: np.ndarray | None,
                  landing: np.ndarray | None) -> tuple[np.ndarray, SafetyResult | None]:  # fmt: skip
        """The safety filter over the active vehicles; every other vehicle in the air is a body they avoid.
        Held, dropped or lost: its last position carried by its velocity, with an uncertainty growing with its
        age. Landing (PX4's AUTO.LAND holds it at its land point): a disc at rest there, of the stray that PX4
        allows it (``LAND_DRIFT_GROWTH_MPS``, up to ``limits.land_drift_m``) or as far as it has strayed, whichever
        is larger; its velocity is not extrapolated (it is the estimate's noise and PX4's corrections, not a
        path). A vehicle counts as landing from the tick the station sends it to land, before PX4's mode shows
        it: as a held body it would have been given room for 1 m/s^2 of manoeuvre, a step that pushed the
        vehicles next to it away at the filter's recovery speed."""
        if not active.any():
            return cmd_ne, None
        airborne = np.isfinite(pos_ned_m).all(axis=1) & (pos_ned_m[:, 2] < -0.5) & ~active
        lands = np.zeros(len(active), dtype=bool) if landing is None else landing & airborne
        ages = np.zeros(len(active)) if age_s is None else np.nan_to_num(age_s, nan=10.0, posinf=10.0)
        vel_ne = np.where(lands[:, None], 0.0, nan_to_num(vel_ned_mps[:, :2]))[airborne]
        age = ages[airborne]
        carried_s = np.minimum(age, OTHER_EXTRAPOLATE_MAX_S)[:, None]
        stopped_s = (OTHER_STOPPED_AFTER_S + OTHER_STOP_MARGIN_S
                     + np.linalg.norm(vel_ne, axis=1) / self.vehicle_model.max_accel_mps2)  # fmt: skip
        moving = np.where((age > OTHER_STOPPED_AFTER_S)[:, None], 0.0, vel_ne)  # then held: its radius grows
        centre = pos_ned_m[airborne, :2] + vel_ne * carried_s
        radius = OTHER_RADIUS_M + OTHER_GROWTH_MPS * np.minimum(age, stopped_s)
        if landing is not None:
            for_s, from_ne = self._landing_for_s(landing, pos_ned_m, vel_ned_mps)
            strayed = np.linalg.norm(pos_ned_m[:, :2] - from_ne, axis=1)
            allowed = np.minimum(self.plan.limits.land_drift_m, LAND_DRIFT_GROWTH_MPS * for_s)
            on_land = lands[airborne]
            centre[on_land] = from_ne[lands]
            radius[on_land] += np.maximum(allowed, strayed)[lands]
        safety = self._safety_filter(active)
        others = MovingBodies(centre, moving, radius, np.where(lands[airborne], 0.0, safety.other_accel_mps2))
        down = pos_ned_m[active, 2]
        apart = np.abs(down[:, None] - down[None, :]) >= self._vertical_clearance_m
        result = safety(pos_ned_m[active, :2], vel_ned_mps[active, :2], cmd_ne[active],
                        others if airborne.any() else None, apart if apart.any() else None)  # fmt: skip
        out = cmd_ne.copy()
        out[active] = result.u_ne_mps
        return out, result

    def formation_down_m(self) -> np.ndarray:
        """(N,) common-frame down (m) of the formation's altitude for each vehicle: the mission altitude above its
        altitude zero (its altitude loop's target once out of its take-off layer, ``layer_up_m`` above it before)."""
        return self.altitude_base_down_m - self.plan.altitude_m

    def _leave_layers(self, pos_ned_m: np.ndarray, rows: np.ndarray) -> None:
        """Vehicles in the formation (``rows``) leave their take-off layer (``layer_up_m`` to 0: they descend to
        the formation's altitude) once horizontally ``LAYER_CLEAR_M`` beyond the safety filter's pair distance
        from every vehicle in the air in a lower layer (common NE frame, as measured this tick)."""
        lim = self.plan.limits
        need_m = lim.min_separation_m + lim.estimate_margin_m + LAYER_CLEAR_M
        up = np.flatnonzero(rows & (self.layer_up_m > 0))
        air = np.isfinite(pos_ned_m).all(axis=1) & (pos_ned_m[:, 2] < -0.5)
        gaps = np.linalg.norm(pos_ned_m[up, None, :2] - pos_ned_m[None, :, :2], axis=-1)  # (up, N)
        below = air[None, :] & (self.layer_up_m[None, :] < self.layer_up_m[up, None])
        clear = ~(below & (gaps < need_m)).any(axis=1)
        self.layer_up_m[up[clear]] = 0.0

    def _landing_for_s(self, landing: np.ndarray, pos_ned_m: np.ndarray,
                       vel_ned_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """(N,) seconds each vehicle has been in AUTO.LAND (0 for those not landing), from the ticks' clock, and
        (N, 2) the land point PX4 holds it at (``px4_land_point_ne`` when it began; NaN for those not landing
        or not yet measured; common NE frame)."""
        self._landing_since_s = np.where(landing, np.fmin(self._landing_since_s, self._clock_s), np.nan)
        began = landing & np.isnan(self._landing_from_ne_m[:, 0]) & np.isfinite(pos_ned_m).all(axis=1)
        self._landing_from_ne_m[~landing] = np.nan
        for k in np.flatnonzero(began):
            self._landing_from_ne_m[k] = px4_land_point_ne(pos_ned_m[k], vel_ned_mps[k])
        return np.where(landing, self._clock_s - self._landing_since_s, 0.0), self._landing_from_ne_m

    # -- one tick ------------------------------------------------------------------------------------------

    def step(
        self,
        dt_s: float,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        active: np.ndarray,
        *,
        advance: bool,
        age_s: np.ndarray | None = None,
        landing: np.ndarray | None = None,
    ) -> GuidanceOutput:
        """Commands for every vehicle. ``pos_ned_m``/``vel_ned_mps`` (N, 3) with NaN rows where unknown;
        ``active`` (N,) bool: vehicles flying in the formation (the others are represented by their slots in
        the formation law, and are bodies to avoid for the safety filter); ``age_s`` (N,) telemetry ages;
        ``landing`` (N,) bool: in PX4's AUTO.LAND (a wider body, see :meth:`_filtered`)."""
        self._clock_s += dt_s
        if advance or not self.in_mission:
            self.time_s += dt_s
        s = self._sample = self._reference.at(self.time_s)
        moving = advance or not self.in_mission
        slot_vel = s.slots_vel_ne_mps if moving else np.zeros_like(s.slots_vel_ne_mps)
        slot_acc = s.slots_acc_ne_mps2 if moving else np.zeros_like(slot_vel)
        known = active & np.isfinite(np.concatenate((pos_ned_m, vel_ned_mps), axis=1)).all(axis=1)
        known_col = known[:, None]
        pos_ne = np.where(known_col, pos_ned_m[:, :2], s.slots_ne_m)
        vel_ne = np.where(known_col, self._blend.update(pos_ned_m[:, :2], vel_ned_mps[:, :2], dt_s), np.nan)
        drift = np.where(known_col, self._blend.drift_ne_mps, 0.0)
        cmd_ne = self._velocity_law(s).step(pos_ne, vel_ne, s.slots_ne_m, slot_vel, slot_acc, dt_s, drift)
        if self._vel_cmd_ne is not None:  # commands change at most at the acceleration limit
            cmd_ne = self._vel_cmd_ne + clamp_norm(cmd_ne - self._vel_cmd_ne, self.vehicle_model.max_accel_mps2 * dt_s)
        cmd_ne = np.where(known_col, cmd_ne, 0.0)
        self._vel_cmd_ne = cmd_ne
        rows = active & known
        cmd_ne, safety = self._filtered(cmd_ne, pos_ned_m, vel_ned_mps, rows, age_s, landing)
        if self.layer_up_m.any():
            self._leave_layers(pos_ned_m, rows)
        down_m = pos_ned_m[:, 2]
        alt_err_m = self.formation_down_m() - self.layer_up_m - down_m
        vel = np.empty((len(down_m), 3))
        vel[:, :2] = cmd_ne
        vel[:, 2] = self._altitude.step(alt_err_m, dt_s, active)  # none where the altitude is unknown
        offset = pos_ned_m[:, :2] - s.slots_ne_m
        err = np.where(active, np.sqrt(np.einsum("nk,nk->n", offset, offset)), np.nan)  # landing, held: no slot
        yaw = np.full(len(vel), self.heading_deg)
        near = False
        o = self.obstacles_core
        if len(o):
            for points in (pos_ne, s.slots_ne_m):  # a vehicle, or a slot it is pulled to, in an influence band
                gap = np.linalg.norm(points[:, None] - o.centers_ne_m[None], axis=-1) - o.influence_radius_m
                near = near or bool((gap[rows] < 0).any())
        undisturbed = not near and (safety is None or not safety.modified.any())
        return GuidanceOutput(vel, yaw, s.slots_ne_m, err, s, safety, np.flatnonzero(rows), undisturbed)

