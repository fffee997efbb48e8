"""The leaders' reference over mission time: formation slots, centre, heading and step, in the common NE frame.

PURE (no I/O, no clock). Built once from a mission; ``at(t_s)`` (one tick of the live loop) and
``sample(times_s)`` (the offline simulator, vectorised over time) evaluate it.

The timeline runs the steps in order. ``takeoff``, ``land`` and ``rtl`` take no mission time (the station performs
them as vehicle actions and holds mission time meanwhile); ``hold`` keeps the centre still for its duration;
``goto`` moves the centre at constant speed along straight legs (corners optionally rounded by arcs);
``formation`` starts a smoothstep blend of the body-frame slots and of the heading over ``transition_s`` (taking
that long only with ``wait: true``). Overlapping blends add up, so each one moves from the previous target to its
own. The formation in force from mission time 0 is the first formation step's.

Slots are ``center + R(heading) @ body_slots`` with the core's body frame (x forward, y right) and heading from
north, clockwise (``core.formation``); slot velocities are exact derivatives of that expression.
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.formation import Formation, make_formation, rotation_ne
from groundstation.errors import MissionError
from groundstation.mission.schema import FormationStep, GotoStep, HoldStep, Mission, Step, TakeoffStep


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one mission time. Arrays: n vehicles in fleet order."""

    t_s: float
    slots_ne_m: np.ndarray  # (n, 2) slot targets (north, east), metres
    slots_vel_ne_mps: np.ndarray  # (n, 2) slot velocities, m/s
    center_ne_m: np.ndarray  # (2,) formation centre (slot centroid)
    center_vel_ne_mps: np.ndarray  # (2,)
    heading_rad: float  # formation heading, from north, clockwise
    formation: Formation  # the formation in force (target of the latest blend): its stress drives the followers
    step_index: int  # index of the current step in ``mission.steps``
    step_text: str  # human text of the current step
    done: bool  # mission time is past the end of the last step

    @property
    def shape(self) -> str:
        """Shape of the formation in force."""
        return self.formation.shape


@dataclass(frozen=True)
class ReferenceSamples:
    """The reference at T mission times (``Reference.sample``); fields as in ``ReferenceSample``, time first."""

    t_s: np.ndarray  # (T,)
    slots_ne_m: np.ndarray  # (T, n, 2)
    slots_vel_ne_mps: np.ndarray  # (T, n, 2)
    center_ne_m: np.ndarray  # (T, 2)
    center_vel_ne_mps: np.ndarray  # (T, 2)
    heading_rad: np.ndarray  # (T,)
    formation_index: np.ndarray  # (T,) int: index into ``Reference.formations``
    step_index: np.ndarray  # (T,) int


@dataclass(frozen=True)
class _Blends:
    """Ramps ``u`` from 0 to 1: start (K,), duration (K,), linear (K,) bool (else smoothstep) and what each adds:
    heading (K,) times ``u``, body slots (K, n, 2) times ``u`` plus a sideways bulge (K, n, 2) times sin(pi u)."""

    start_s: np.ndarray
    duration_s: np.ndarray
    linear: np.ndarray
    heading_rad: np.ndarray
    body_m: np.ndarray
    bulge_m: np.ndarray
    _rows: tuple[tuple[float, float, bool], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rows = zip(self.start_s.tolist(), self.duration_s.tolist(), self.linear.tolist(), strict=True)
        object.__setattr__(self, "_rows", tuple(rows))  # (start, duration, linear) per blend, Python scalars

    def weights(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ramp values and their time derivatives, each (T, K)."""
        span = np.maximum(self.duration_s, 1e-12)
        elapsed = t_s[:, None] - self.start_s
        x = np.where(self.duration_s > 0, np.minimum(np.maximum(elapsed / span, 0.0), 1.0), elapsed >= 0)
        value = np.where(self.linear, x, x * x * (3.0 - 2.0 * x))
        inside = (self.duration_s > 0) & (elapsed >= 0) & (elapsed <= self.duration_s)
        rate = np.where(inside, np.where(self.linear, 1.0, 6.0 * x * (1.0 - x)) / span, 0.0)
        return value, rate

    def weights_at(self, t_s: float) -> tuple[list[float], list[float]]:
        """Ramp values and their time derivatives (1/s) at one time, each K floats: ``weights`` in scalar
        arithmetic (same operations, same results), cheaper than numpy for one time."""
        values, rates = [], []
        for start, duration, linear in self._rows:
            elapsed = t_s - start
            span = max(duration, 1e-12)
            if duration > 0:
                x = min(max(elapsed / span, 0.0), 1.0)
            else:
                x = float(elapsed >= 0)
            values.append(x if linear else x * x * (3.0 - 2.0 * x))
            inside = duration > 0 and 0 <= elapsed <= duration
            rates.append((1.0 if linear else 6.0 * x * (1.0 - x)) / span if inside else 0.0)
        return values, rates


@dataclass(frozen=True)
class _Path:
    """Piecewise centre motion: lines ``p0 + v (t - t0)`` and arcs ``c + r (cos a, sin a)``, ``a = a0 + w (t - t0)``.

    All (S,) or (S, 2) arrays over S segments sorted by start time; a hold is a line with v = 0.
    """

    start_s: np.ndarray
    is_arc: np.ndarray
    p0_m: np.ndarray
    vel_mps: np.ndarray
    arc_center_m: np.ndarray
    arc_radius_m: np.ndarray
    arc_angle0_rad: np.ndarray
    arc_rate_radps: np.ndarray
    _start_list: list[float] = field(init=False, repr=False)
    _rows: tuple[tuple, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # per segment, Python scalars: start, is_arc, p0 (n, e), vel (n, e), arc centre (n, e), radius, angle0,
        # rate (``at_one``)
        object.__setattr__(self, "_start_list", self.start_s.tolist())
        columns = (self.start_s, self.is_arc, *self.p0_m.T, *self.vel_mps.T, *self.arc_center_m.T,
                   self.arc_radius_m, self.arc_angle0_rad, self.arc_rate_radps)  # fmt: skip
        object.__setattr__(self, "_rows", tuple(zip(*(c.tolist() for c in columns), strict=True)))

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre position and velocity, each (T, 2)."""
        k = np.clip(np.searchsorted(self.start_s, t_s, side="right") - 1, 0, len(self.start_s) - 1)
        dt = np.maximum(t_s - self.start_s[k], 0.0)[:, None]
        line_p = self.p0_m[k] + self.vel_mps[k] * dt
        angle = self.arc_angle0_rad[k] + self.arc_rate_radps[k] * dt[:, 0]
        cos, sin = np.cos(angle), np.sin(angle)
        radial = np.stack([cos, sin], axis=-1)
        tangent = np.stack([-sin, cos], axis=-1)
        arc = self.is_arc[k][:, None]
        radius = self.arc_radius_m[k][:, None]
        pos = np.where(arc, self.arc_center_m[k] + radius * radial, line_p)
        vel = np.where(arc, radius * self.arc_rate_radps[k][:, None] * tangent, self.vel_mps[k])
        return pos, vel

    def at_one(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Centre position (m) and velocity (m/s), each (2,) north/east, at one time: ``at`` in scalar
        arithmetic, cheaper than numpy for one time."""
        k = min(max(bisect.bisect_right(self._start_list, t_s) - 1, 0), len(self._rows) - 1)
        start, is_arc, p0_n, p0_e, v_n, v_e, c_n, c_e, radius, angle0, rate = self._rows[k]
        dt = max(t_s - start, 0.0)
        if not is_arc:
            return np.array([p0_n + v_n * dt, p0_e + v_e * dt]), np.array([v_n, v_e])
        angle = angle0 + rate * dt
        cos, sin = math.cos(angle), math.sin(angle)
        speed = radius * rate
        return np.array([c_n + radius * cos, c_e + radius * sin]), np.array([speed * -sin, speed * cos])


class _Builder:
    """Walks the steps once, collecting path segments, blends and step times."""

    def __init__(self, mission: Mission, start_center_ne_m: np.ndarray) -> None:
        self.mission = mission
        self.n = len(mission.fleet)
        self.t = 0.0
        self.pos = np.asarray(start_center_ne_m, dtype=float)
        self.segments: list[tuple[float, bool, np.ndarray, np.ndarray, np.ndarray, float, float, float]] = []
        self.blends: list[tuple[float, float, bool, float, np.ndarray, np.ndarray]] = []
        self.formations: list[Formation] = []
        self.formation_start_s: list[float] = []
        self.cache: dict[tuple[str, float], Formation] = {}
        self.step_start_s: list[float] = []
        self.step_end_s: list[float] = []
        self.heading = 0.0
        self.body: np.ndarray | None = None

    def formation(self, shape: str, spacing_m: float) -> Formation:
        key = (shape, spacing_m)
        if key not in self.cache:
            self.cache[key] = make_formation(shape, self.n, spacing_m, leaders=self.mission.leader_indices)
        return self.cache[key]

    def line(self, duration_s: float, vel: np.ndarray) -> None:
        zero = np.zeros(2)
        self.segments.append((self.t, False, self.pos.copy(), vel, zero, 0.0, 0.0, 0.0))
        self.pos = self.pos + vel * duration_s
        self.t += duration_s

    def arc(self, center: np.ndarray, radius: float, turn_rad: float, speed: float) -> None:
        angle0 = float(np.arctan2(*(self.pos - center)[::-1]))
        rate = np.sign(turn_rad) * speed / radius
        self.segments.append((self.t, True, self.pos.copy(), np.zeros(2), center, radius, angle0, rate))
        end = angle0 + turn_rad
        self.pos = center + radius * np.array([np.cos(end), np.sin(end)])
        self.t += abs(turn_rad) * radius / speed

    def blend(self, duration_s: float, heading_rad: float, body: np.ndarray, linear: bool = False) -> None:
        self.blends.append((self.t, duration_s, linear, heading_rad, body, _bulge(self.body, body)))

    def run_formation(self, step: FormationStep) -> None:
        spacing = step.spacing_m if step.spacing_m is not None else self.mission.spacing_m
        target = self.formation(step.shape, spacing)
        heading = np.radians(step.heading_deg) if step.heading_deg is not None else self.heading
        if self.body is None:  # the first formation is in force from mission time 0
            self.blend(0.0, float(heading), target.body_slots_m)
            self.body, self.heading = target.body_slots_m, float(heading)
            self.formations.append(target)
            self.formation_start_s.append(0.0)
            return
        turn = (heading - self.heading + np.pi) % (2 * np.pi) - np.pi
        duration = step.transition_s if step.transition_s is not None else self.mission.limits.transition_s
        self.blend(duration, float(turn), target.body_slots_m - self.body)
        self.body, self.heading = target.body_slots_m, self.heading + float(turn)
        self.formations.append(target)
        self.formation_start_s.append(self.t)
        if step.wait:
            self.line(duration, np.zeros(2))

    def run_goto(self, index: int, step: GotoStep) -> None:
        points = [self.pos.copy()]
        for wp in step.waypoints_ne_m:
            if np.linalg.norm(np.asarray(wp) - points[-1]) > 1e-9:
                points.append(np.asarray(wp, dtype=float))
        legs = [b - a for a, b in itertools.pairwise(points)]
        if not legs:
            return
        lengths = [float(np.linalg.norm(v)) for v in legs]
        units = [v / length for v, length in zip(legs, lengths, strict=True)]
        turns = [float(np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w)) for u, w in itertools.pairwise(units)]
        cut = [0.0] + [step.corner_radius_m * np.tan(abs(a) / 2) for a in turns] + [0.0]
        for k, length in enumerate(lengths):
            if cut[k] + cut[k + 1] > length + 1e-6:
                raise MissionError(
                    f"corner radius {step.corner_radius_m:g} m does not fit leg {k + 1} ({length:.1f} m long)",
                    field=f"steps[{index}].goto.corner_radius_m",
                    expected="a radius whose arcs fit the legs, or 0 for sharp corners",
                )
        for k, (unit, length) in enumerate(zip(units, lengths, strict=True)):
            straight = length - cut[k] - cut[k + 1]
            self.line(straight / step.speed_mps, unit * step.speed_mps)
            if k < len(turns):
                self.corner(step, unit, turns[k])

    def corner(self, step: GotoStep, unit: np.ndarray, turn: float) -> None:
        if step.face_path:
            duration = abs(turn) * step.corner_radius_m / step.speed_mps
            self.blend(duration, turn, np.zeros((self.n, 2)), linear=True)
            self.heading += turn
        if step.corner_radius_m > 0 and abs(turn) > 1e-9:
            normal = np.sign(turn) * np.array([-unit[1], unit[0]])
            self.arc(self.pos + step.corner_radius_m * normal, step.corner_radius_m, turn, step.speed_mps)


_BULGES = np.linspace(-0.5, 0.5, 21)


def _bulge(start_m: np.ndarray | None, delta_m: np.ndarray) -> np.ndarray:
    """Sideways offsets (n, 2) for a blend of body slots ``start_m`` by ``delta_m`` (n, 2).

    Straight blends can make two slots meet (e.g. two vehicles swapping sides); each slot instead bows
    sideways by ``k`` times its displacement turned 90 degrees, with the ``k`` in [-0.5, 0.5] that keeps the
    slots (nearly) farthest apart over the blend, the smallest such.
    """
    perp = np.stack([-delta_m[:, 1], delta_m[:, 0]], axis=-1)
    if start_m is None or not np.any(delta_m):
        return np.zeros_like(delta_m)
    u = np.linspace(0.0, 1.0, 101)[:, None, None, None]  # (U, 1, 1, 1)
    k = _BULGES[None, :, None, None]  # (1, B, 1, 1)
    slots = start_m + u * delta_m + np.sin(np.pi * u) * k * perp  # (U, B, n, 2)
    gaps = np.linalg.norm(slots[:, :, :, None, :] - slots[:, :, None, :, :], axis=-1)
    n = len(delta_m)
    gaps[..., np.arange(n), np.arange(n)] = np.inf
    closest = gaps.min(axis=(0, 2, 3))  # (B,)
    good = _BULGES[closest >= 0.95 * closest.max()]
    return good[np.argmin(np.abs(good))] * perp


def _step_text(step: Step, mission: Mission) -> str:
    if isinstance(step, TakeoffStep):
        return f"takeoff to {step.altitude_m or mission.altitude_m:g} m"
    if isinstance(step, FormationStep):
        text = f"formation {step.shape}"
        if step.heading_deg is not None:
            text += f" heading {step.heading_deg:g} deg"
        return text
    if isinstance(step, GotoStep):
        last = step.waypoints_ne_m[-1]
        return f"goto ({last[0]:g}, {last[1]:g}) m NE at {step.speed_mps:g} m/s"
    if isinstance(step, HoldStep):
        return f"hold {step.duration_s:g} s"
    return {"land": "land", "rtl": "return to launch"}[step.kind]


class Reference:
    """The leaders' reference of a mission over mission time (seconds from the start of the first step)."""

    def __init__(self, builder: _Builder) -> None:
        mission = builder.mission
        cols = list(zip(*builder.segments, strict=True))
        arrays = [np.array(c, dtype=float) for c in cols]
        arrays[1] = arrays[1].astype(bool)  # is_arc
        self._path = _Path(*arrays)
        self._blends = _Blends(*(np.array(column) for column in zip(*builder.blends, strict=True)))
        k = len(builder.blends)
        self._body_and_bulge = np.concatenate([self._blends.body_m, self._blends.bulge_m]).reshape(2 * k, -1)
        self.formations: tuple[Formation, ...] = tuple(builder.formations)
        """Formations in force, in order; ``ReferenceSamples.formation_index`` points here."""
        self._formation_start_s = np.array(builder.formation_start_s)
        self._formation_start_list: list[float] = list(builder.formation_start_s)
        self.step_start_s: tuple[float, ...] = tuple(builder.step_start_s)
        """Mission time at which each step starts, seconds."""
        self.step_end_s: tuple[float, ...] = tuple(builder.step_end_s)
        """Mission time at which each step ends (equal to its start for takeoff, land, rtl), seconds."""
        self.step_texts: tuple[str, ...] = tuple(_step_text(s, mission) for s in mission.steps)
        """Human text of each step."""
        self.duration_s: float = float(builder.t)
        """Mission time at which the last step ends, seconds."""
        self._last_formation_ne: tuple | None = None  # ``_formation_ne``'s latest ((values, rates), result)

    @classmethod
    def from_mission(cls, mission: Mission, start_center_ne_m: np.ndarray | None = None) -> Reference:
        """Build the reference; ``start_center_ne_m`` (2,) overrides ``mission.start_center_ne_m``.

        Raises FormationError (a shape the fleet cannot fly) or MissionError (a corner radius that does not fit,
        no formation step).
        """
        if not any(isinstance(s, FormationStep) for s in mission.steps):
            raise MissionError("the mission has no formation step", field="steps",
                               expected="a formation step (e.g. '- formation: square')")
        start = mission.start_center_ne_m if start_center_ne_m is None else start_center_ne_m
        builder = _Builder(mission, np.asarray(start, dtype=float))
        first = next(i for i, s in enumerate(mission.steps) if isinstance(s, FormationStep))
        builder.run_formation(mission.steps[first])  # in force from time 0
        for index, step in enumerate(mission.steps):
            builder.step_start_s.append(float(builder.t))
            if isinstance(step, FormationStep) and index != first:
                builder.run_formation(step)
            elif isinstance(step, GotoStep):
                builder.run_goto(index, step)
            elif isinstance(step, HoldStep):
                builder.line(step.duration_s, np.zeros(2))
            builder.step_end_s.append(float(builder.t))
        builder.line(0.0, np.zeros(2))  # the centre stays at the end of the last leg
        return cls(builder)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return self.formations[0].n

    def sample(self, times_s: np.ndarray) -> ReferenceSamples:
        """The reference at every time of ``times_s`` (T,), vectorised."""
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        center, center_vel = self._path.at(t)
        value, rate = self._blends.weights(t)
        heading = value @ self._blends.heading_rad
        heading_rate = rate @ self._blends.heading_rad
        shape = (len(t), self.n, 2)
        body = (np.hstack([value, np.sin(np.pi * value)]) @ self._body_and_bulge).reshape(shape)
        body_rate = (np.hstack([rate, np.pi * np.cos(np.pi * value) * rate]) @ self._body_and_bulge).reshape(shape)
        rot = np.moveaxis(rotation_ne(heading), -1, 0)  # (T, 2, 2)
        d_rot = rot @ np.array([[0.0, -1.0], [1.0, 0.0]])
        slots = np.einsum("tij,tnj->tni", rot, body) + center[:, None, :]
        slots_vel = (
            np.einsum("tij,tnj->tni", d_rot * heading_rate[:, None, None], body)
            + np.einsum("tij,tnj->tni", rot, body_rate)
            + center_vel[:, None, :]
        )
        starts = np.array(self.step_start_s)
        return ReferenceSamples(
            t_s=t,
            slots_ne_m=slots,
            slots_vel_ne_mps=slots_vel,
            center_ne_m=center,
            center_vel_ne_mps=center_vel,
            heading_rad=heading,
            formation_index=np.searchsorted(self._formation_start_s, t, side="right") - 1,
            step_index=np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1),
        )

    def at(self, t_s: float) -> ReferenceSample:
        """The reference at mission time ``t_s`` (one control tick): ``sample([t_s])``'s values (to rounding),
        by a single-time path (scalar arithmetic and a few small products: tens of microseconds, not hundreds)."""
        t = float(t_s)
        center, center_vel = self._path.at_one(t)
        body_ne, body_vel_ne, heading = self._formation_ne(*self._blends.weights_at(t))
        step = min(max(bisect.bisect_right(self.step_start_s, t) - 1, 0), len(self.step_start_s) - 1)
        return ReferenceSample(
            t_s=t,
            slots_ne_m=body_ne + center,
            slots_vel_ne_mps=body_vel_ne + center_vel,
            center_ne_m=center,
            center_vel_ne_mps=center_vel,
            heading_rad=heading,
            formation=self.formations[bisect.bisect_right(self._formation_start_list, t) - 1],
            step_index=step,
            step_text=self.step_texts[step],
            done=t >= self.duration_s,
        )

    def _formation_ne(self, values: list[float], rates: list[float]) -> tuple[np.ndarray, np.ndarray, float]:
        """Slots about the centre (n, 2) NE metres, their velocities (n, 2) m/s and the heading (radians) for
        blend ramp values and rates (``_Blends.weights_at``). The last result is kept: between blends the ramps
        stay put and a tick only moves the centre."""
        key = (values, rates)
        last = self._last_formation_ne
        if last is not None and last[0] == key:
            return last[1]
        value, rate = np.array(values), np.array(rates)
        heading = float(value @ self._blends.heading_rad)
        heading_rate = float(rate @ self._blends.heading_rad)
        phase = np.pi * value
        weights = np.concatenate([value, np.sin(phase), rate, np.pi * np.cos(phase) * rate]).reshape(2, -1)
        body, body_rate = (weights @ self._body_and_bulge).reshape(2, self.n, 2)
        c, s = math.cos(heading), math.sin(heading)
        rot_t = np.array([[c, s], [-s, c]])  # rotation_ne(heading).T: body rows (n, 2) -> NE rows
        d_rot_t = np.array([[-s, c], [-c, -s]]) * heading_rate  # its time derivative, 1/s
        result = body @ rot_t, body @ d_rot_t + body_rate @ rot_t, heading
        self._last_formation_ne = key, result
        return result

    def path_ne_m(self, step_m: float = 5.0) -> np.ndarray:
        """The planned path of the formation centre, (k, 2) points about ``step_m`` apart or closer."""
        speed = max(float(np.max(np.linalg.norm(self._path.vel_mps, axis=1), initial=0.0)),
                    float(np.max(np.abs(self._path.arc_rate_radps * self._path.arc_radius_m), initial=0.0)), 1e-3)
        times = np.linspace(0.0, self.duration_s, max(2, int(self.duration_s * speed / step_m) + 2))
        return self._path.at(times)[0]

