"""Per-tick guidance: mission reference + pure core -> NED velocity setpoints with yaw for the whole fleet.

Horizontal: the core's formation law (followers: stress consensus, leaders: slot tracking; everyone: APF,
rotational force, separation) gives an acceleration; it is integrated into a **commanded** velocity state
``v_cmd <- clamp(v_cmd + a dt)`` (eq. 14), and that state (not the measured velocity) is also the velocity the law
damps. The vehicle's velocity loop tracks ``v_cmd`` with a lag (~0.25 s), and measured velocities arrive late
(link latency): integrating or damping on the measurement would scale every gain down by dt / lag and put the
whole loop delay inside the damping term. Positions are measured. Vertical: a P-loop on down toward the mission
altitude. Yaw: the formation heading.

Two references: the mission's (mission time advances only while the mission runs), or a manual one built through
the same generator when the operator starts a formation or switches shape outside a mission.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.apf import Obstacles
from groundstation.core.control import ControlStep, clamp_norm
from groundstation.core.formation import SHAPES
from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import FormationError
from groundstation.mission.convert import control_params, obstacles_ne
from groundstation.mission.reference import Reference, ReferenceSample
from groundstation.mission.schema import FormationStep, HoldStep, Mission
from groundstation.state import Obstacle

SETTLE_S = 4.0  # time after a formation change (or the start) before its error counts as settled
ALTITUDE_GAIN_PER_S = 1.0  # down-velocity per metre of altitude error
MAX_CLIMB_MPS = 1.5


@dataclass(frozen=True)
class GuidanceOutput:
    """One tick's commands, fleet order. Arrays: (N, 3) NED m/s, (N,) degrees, (N, 2) metres, (N,) metres."""

    vel_ned_mps: np.ndarray
    yaw_deg: np.ndarray
    slots_ne_m: np.ndarray
    slot_error_m: np.ndarray  # horizontal distance to the slot; NaN where the position is unknown
    sample: ReferenceSample


class Guidance:
    """Holds the reference in use, mission time and the commanded velocity state."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.params = control_params(mission)
        self.set_origin(None)
        self.mission_reference = Reference.from_mission(mission)
        self._reference = self.mission_reference
        self._steps = mission.steps
        self.in_mission = True
        self.time_s = 0.0
        self._sample = self._reference.at(0.0)
        self._vel_cmd_ne: np.ndarray | None = None
        self._control: ControlStep | None = None  # of the formation in force, the obstacles and the params
        self._path = tuple(tuple(map(float, p)) for p in self.mission_reference.path_ne_m())

    def set_origin(self, origin: GeodeticOrigin | None) -> None:
        """Place the obstacles (lat/lon ones need the shared origin: the mission's, else the first home)."""
        placeable = origin is not None or all(o.north_m is not None for o in self.mission.obstacles)
        self.obstacles_core: Obstacles = (
            obstacles_ne(self.mission, origin) if placeable else Obstacles.empty()
        )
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
        ref, spacing = self._reference, self.mission.spacing_m
        for k, st in enumerate(self._steps):
            if isinstance(st, FormationStep):
                if ref.step_start_s[k] > self.time_s:
                    break
                spacing = st.spacing_m or self.mission.spacing_m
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
        """At least ``SETTLE_S`` of reference time since the last formation change finished (or the start)."""
        ref = self._reference
        ends = [ref.step_end_s[k] for k, st in enumerate(self._steps) if isinstance(st, FormationStep)]
        last = max((e for e in ends if e <= self.time_s), default=0.0)
        return self.time_s >= last + SETTLE_S

    def step_done(self, index: int) -> bool:
        """Mission time has passed the end of mission step ``index``."""
        return self.in_mission and self.time_s >= self.mission_reference.step_end_s[index] - 1e-9

    # -- changing the reference ----------------------------------------------------------------------------

    def begin(self, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, *, mission: bool) -> None:
        """Formation starts: follow the mission reference from its current time, or hold the formation in force
        around the fleet's current centroid. The commanded velocity starts from the measured one."""
        self._vel_cmd_ne = np.nan_to_num(vel_ned_mps[:, :2])
        if mission:
            self._reference, self._steps, self.in_mission = self.mission_reference, self.mission.steps, True
        else:
            centre = np.nanmean(pos_ned_m[:, :2], axis=0)
            self._manual(self._sample.shape, None, None, np.nan_to_num(centre), blend=False)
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
        if closest_m < self.mission.limits.min_separation_m:
            self._reference, self._steps, self.in_mission, self.time_s = previous
            raise FormationError(
                f"the change to {shape} would bring two slots {closest_m:.1f} m apart "
                f"(< {self.mission.limits.min_separation_m:g} m minimum separation); try a larger spacing"
            )
        self._sample = self._reference.at(self.time_s)

    def restart_mission(self) -> None:
        """A mission run starts: its reference from mission time 0."""
        self._reference, self._steps, self.in_mission, self.time_s = (
            self.mission_reference, self.mission.steps, True, 0.0)  # fmt: skip

    def _closest_slots_m(self) -> float:
        """Smallest distance between two slots of the reference in use, over its whole blend."""
        ref = self._reference
        slots = ref.sample(np.linspace(0.0, ref.duration_s, 60)).slots_ne_m  # (T, n, 2)
        d = np.linalg.norm(slots[:, :, None] - slots[:, None], axis=-1)
        return float(d[:, *np.triu_indices(ref.n, 1)].min())

    def _manual(self, shape: str, spacing_m: float | None, heading_deg: float | None, centre: np.ndarray,
                *, blend: bool) -> None:  # fmt: skip
        now = FormationStep(
            shape=self._sample.shape, spacing_m=self.spacing_m or None, heading_deg=self.heading_deg
        )
        target = FormationStep(shape=shape, spacing_m=spacing_m or self.spacing_m or None,
                               heading_deg=self.heading_deg if heading_deg is None else heading_deg)  # fmt: skip
        steps = [now, target, HoldStep(duration_s=0.0)] if blend else [target, HoldStep(duration_s=0.0)]
        manual = self.mission.model_copy(
            update={"steps": steps, "start_center_ne_m": tuple(map(float, centre))}
        )
        self._reference = Reference.from_mission(manual)  # FormationError if the fleet cannot fly the shape
        self._steps = manual.steps
        self.in_mission, self.time_s = False, 0.0

    def _control_step(self, sample: ReferenceSample) -> ControlStep:
        """The prepared control step of ``sample``'s formation with the placed obstacles and the params,
        rebuilt only when the formation in force or the obstacles change."""
        control = self._control
        formation, obstacles = sample.formation, self.obstacles_core
        if control is None or control.formation is not formation or control.obstacles is not obstacles:
            control = self._control = ControlStep(formation, obstacles, self.params)
        return control

    # -- one tick ------------------------------------------------------------------------------------------

    def step(
        self,
        dt_s: float,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        active: np.ndarray,
        *,
        advance: bool,
    ) -> GuidanceOutput:
        """Commands for every vehicle. ``pos_ned_m``/``vel_ned_mps`` (N, 3) with NaN rows where unknown;
        ``active`` (N,) bool: vehicles flying in the formation (the others are represented by their slots)."""
        if advance or not self.in_mission:
            self.time_s += dt_s
        s = self._sample = self._reference.at(self.time_s)
        slot_vel = s.slots_vel_ne_mps if advance or not self.in_mission else np.zeros_like(s.slots_vel_ne_mps)
        known = active & np.isfinite(np.concatenate((pos_ned_m, vel_ned_mps), axis=1)).all(axis=1)
        known_col = known[:, None]
        pos_ne = np.where(known_col, pos_ned_m[:, :2], s.slots_ne_m)
        if self._vel_cmd_ne is None:
            self._vel_cmd_ne = np.where(known_col, vel_ned_mps[:, :2], slot_vel)
        vel_ne = np.where(known_col, self._vel_cmd_ne, slot_vel)  # the velocity state: see module doc
        control = self._control_step(s)
        accel = control(pos_ne, vel_ne, s.slots_ne_m, slot_vel)
        cmd_ne = self._vel_cmd_ne = control.velocity_command(vel_ne, accel, dt_s)
        down_m = pos_ned_m[:, 2]
        alt_err_m = -self.mission.altitude_m - down_m
        vel = np.empty((len(down_m), 3))
        vel[:, :2] = clamp_norm(cmd_ne, self.params.v_max_mps)
        # down-velocity toward the mission altitude; none where the altitude is unknown
        climb = np.minimum(np.maximum(ALTITUDE_GAIN_PER_S * alt_err_m, -MAX_CLIMB_MPS), MAX_CLIMB_MPS)
        vel[:, 2] = np.where(np.isnan(down_m), 0.0, climb)
        offset = pos_ned_m[:, :2] - s.slots_ne_m
        err = np.sqrt(np.einsum("nk,nk->n", offset, offset))
        yaw = np.full(len(vel), self.heading_deg)
        return GuidanceOutput(vel, yaw, s.slots_ne_m, err, s)
