"""The leaders' reference over mission time: formation slots, centre, heading and step, in the common NE frame.

PURE (no I/O, no clock). Built once from a mission; ``at(t_s)`` (one tick of the live loop) and
``sample(times_s)`` (the offline simulator, vectorised over time) evaluate it.

The timeline runs the steps in order. ``takeoff``, ``land`` and ``rtl`` take no mission time (the station performs
them as vehicle actions and holds mission time meanwhile); ``hold`` keeps the centre still for its duration;
``goto`` moves the centre along straight legs (corners optionally rounded by arcs); ``formation`` starts a change
of the slots (taking mission time only with ``wait: true``). The formation in force from mission time 0 is the
first formation step's.

**Nothing steps** (velocities are continuous everywhere; accelerations too except where an arc starts or ends:
its centripetal acceleration v^2 / r switches on there). The reference uses at most ``a_ref`` =
``REFERENCE_ACCEL_FRACTION`` x ``limits.max_accel_mps2`` (the rest is the feedback's margin):

- A goto's speed ramps (the speed follows a smoothstep: the acceleration rises from 0 to ``a_ref`` and back) from
  rest at its start and to rest at its end, and at every sharp corner (the centre stops there: a sharp corner is a
  velocity step otherwise). Consecutive gotos continue without stopping when the next one starts in the direction
  the previous one ends in (only ``formation`` steps with ``wait: false`` between them); the speed then changes at
  ``a_ref`` too. A leg too short to reach its speed flies a lower peak speed.
- ``face_path`` turns the formation with the path: over each arc, with a rotation rate that ramps up and down at
  the arc's ends (the slots' velocities would step otherwise), or, at a sharp corner, on the spot while the centre
  is stopped there.
- A formation change is an assignment (``core.assignment``: CAPT, the minimum sum of squared distances from the
  slots in force to the new ones, leaders kept on slots whose nominal points span the plane) flown as synchronised
  straight lines, either in the NE frame or in a frame that turns rigidly with the heading (the shorter of the two
  clear plans); when two slots would come closer than ``limits.min_separation_m`` + ``estimate_margin_m`` the
  change is sequenced in
  legs, flown expanded, or (few vehicles) given another valid assignment (``core.assignment.plan_path``). Its
  duration is ``transition_s`` or longer, so that no slot accelerates faster than ``a_ref``; the closest approach
  is exact (``SlotAssignment.closest_m``). A change that starts while another is running waits for it to end.

Slots are ``center + R(phi) @ q`` (``R`` as ``core.formation.rotation_ne``): ``phi`` is the frame rotation
(face_path turns and rigidly rotating changes), ``q`` (n, 2) the offsets in that frame; the heading (yaw, from
north, clockwise) is tracked apart, since a change may turn the heading without turning the frame (e.g. a square
turned by 90 degrees: every vehicle takes the slot it is on). Slot velocities are exact time derivatives.
"""

from __future__ import annotations

import bisect
import functools
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.assignment import (
    assign_slots,
    closest_approach,
    leaders_span,
    permute_formation,
    plan_path,
    squared_distances,
)
from groundstation.core.formation import Formation, make_formation, rotation_ne
from groundstation.errors import MissionError
from groundstation.mission.plan import FlightPlan, FormationStep, GotoStep, HoldStep, Step, TakeoffStep

REFERENCE_ACCEL_FRACTION = 0.5
"""Share of ``limits.max_accel_mps2`` the reference itself may use (speed ramps, formation changes, rotations).
The leaders track their slots with a PD and no acceleration feed-forward, and the whole command is limited to
``max_accel_mps2``: half is left for the feedback (and for a change flown while the centre accelerates)."""

_ALTERNATIVES_MAX_N = 6  # up to this many vehicles, a conflicting change also tries every other valid assignment
_J = np.array([[0.0, -1.0], [1.0, 0.0]])  # d R(phi) / d phi = R(phi) @ _J


@dataclass(frozen=True)
class SlotAssignment:
    """Which vehicle flies which slot of one formation in force (``Reference.assignments``), and how the change to
    it is flown. Vehicles are fleet indices; slots are rows of ``make_formation(shape, n, spacing_m).nominal``."""

    step_index: int  # the mission step that set it (the first formation step for the one in force from time 0)
    shape: str
    spacing_m: float
    heading_rad: float  # target heading, from north, clockwise
    slot_of_vehicle: tuple[int, ...]  # fleet index -> nominal slot index
    formation: Formation  # the formation permuted to fleet order: its stress (fleet order) drives the followers
    start_s: float  # mission time at which the change starts (and this formation is in force), seconds
    end_s: float  # mission time at which the change ends, seconds (= start_s for the first formation)
    phases: tuple[tuple[int, ...], ...]  # vehicles moving in each leg of the change (straight, synchronised in
    # the frame; sequenced or expanded changes have several), in order; () if no slot moves
    rotation_rad: float  # rotation of the whole formation during the change (0: straight lines in the NE frame)
    closest_m: float  # closest approach of two slots during the change, metres (inf if no slot moves)
    clear: bool  # closest_m >= min_separation_m + estimate_margin_m (False: no assignment or sequencing found that keeps it)

    @property
    def stress(self) -> np.ndarray:
        """(n, n) stress matrix in fleet order (``formation.stress``)."""
        return self.formation.stress


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one mission time. Arrays: n vehicles in fleet order."""

    t_s: float
    slots_ne_m: np.ndarray  # (n, 2) slot targets (north, east), metres
    slots_vel_ne_mps: np.ndarray  # (n, 2) slot velocities, m/s
    center_ne_m: np.ndarray  # (2,) formation centre (slot centroid)
    center_vel_ne_mps: np.ndarray  # (2,)
    heading_rad: float  # formation heading, from north, clockwise
    formation: Formation  # the formation in force (target of the latest change), in fleet order: its stress
    # drives the followers
    step_index: int  # index of the current step in ``mission.steps``
    step_text: str  # human text of the current step
    done: bool  # mission time is past the end of the last step
    formation_index: int = 0  # index into ``Reference.formations`` / ``Reference.assignments``
    slots_acc_ne_mps2: np.ndarray | None = None  # (n, 2) slot accelerations (exact), m/s^2
    center_acc_ne_mps2: np.ndarray | None = None  # (2,)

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
    slots_acc_ne_mps2: np.ndarray | None = None  # (T, n, 2) slot accelerations (exact), m/s^2
    center_acc_ne_mps2: np.ndarray | None = None  # (T, 2)


# -- ramps ----------------------------------------------------------------------------------------------------


def _ramp(tau: np.ndarray, duration: np.ndarray, rise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth trapezoid from 0 to 1 over ``duration`` (broadcasting arrays): its rate rises along a smoothstep over
    ``rise`` (0 < rise <= duration / 2), stays constant, falls likewise; value, rate and acceleration. Rate and
    acceleration are 0 at both ends, both continuous; with ``rise = duration / 2`` the peak acceleration is
    6 / duration^2. Zero duration: a step at 0."""
    moving = duration > 0
    span = np.where(moving, duration, 1.0)
    up = np.where(moving, rise, 0.5)
    level = 1.0 / (span - up)

    def parts(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.minimum(np.maximum(t / up, 0.0), 1.0)
        integral = np.where(t >= up, t - 0.5 * up, up * x * x * x * (1.0 - 0.5 * x))
        return integral, x * x * (3.0 - 2.0 * x), np.where((t > 0) & (t < up), 6.0 * x * (1.0 - x) / up, 0.0)

    i1, s1, d1 = parts(tau)
    i2, s2, d2 = parts(tau - (span - up))
    inside = moving & (tau > 0) & (tau < span)
    value = np.where(inside, level * (i1 - i2), np.where(tau >= np.where(moving, span, 0.0), 1.0, 0.0))
    return value, np.where(inside, level * (s1 - s2), 0.0), np.where(inside, level * (d1 - d2), 0.0)


def _ramp_one(tau: float, duration: float, rise: float) -> tuple[float, float, float]:
    """``_ramp``'s value, rate and acceleration at one time, in scalar arithmetic (same operations, same
    results)."""
    if duration <= 0:
        return (1.0 if tau >= 0 else 0.0), 0.0, 0.0
    if tau <= 0:
        return 0.0, 0.0, 0.0
    if tau >= duration:
        return 1.0, 0.0, 0.0
    level = 1.0 / (duration - rise)
    x = min(max(tau / rise, 0.0), 1.0)
    i1 = tau - 0.5 * rise if tau >= rise else rise * x * x * x * (1.0 - 0.5 * x)
    s1 = x * x * (3.0 - 2.0 * x)
    d1 = 6.0 * x * (1.0 - x) / rise if tau < rise else 0.0
    t2 = tau - (duration - rise)
    x = min(max(t2 / rise, 0.0), 1.0)
    i2 = t2 - 0.5 * rise if t2 >= rise else rise * x * x * x * (1.0 - 0.5 * x)
    s2 = x * x * (3.0 - 2.0 * x)
    d2 = 6.0 * x * (1.0 - x) / rise if 0 < t2 < rise else 0.0
    return level * (i1 - i2), level * (s1 - s2), level * (d1 - d2)


@dataclass(frozen=True)
class _Blends:
    """K ramps ``w`` (``_ramp``: start (K,), duration (K,), rise (K,)) and what each adds times ``w``: frame
    rotation (K,), heading (K,) and frame offsets (K, n, 2)."""

    start_s: np.ndarray
    duration_s: np.ndarray
    rise_s: np.ndarray
    frame_turn_rad: np.ndarray
    heading_rad: np.ndarray
    body_m: np.ndarray
    _rows: tuple[tuple[float, float, float], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rows = zip(self.start_s.tolist(), self.duration_s.tolist(), self.rise_s.tolist(), strict=True)
        object.__setattr__(self, "_rows", tuple(rows))  # (start, duration, rise) per blend, Python scalars

    def weights(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ramp values and their first and second time derivatives, each (T, K)."""
        return _ramp(t_s[:, None] - self.start_s, self.duration_s, self.rise_s)

    def weights_at(self, t_s: float) -> tuple[list[float], list[float], list[float]]:
        """Ramp values and their first and second time derivatives at one time, each K floats: ``weights`` in
        scalar arithmetic, cheaper than numpy for one time."""
        values, rates, accels = [], [], []
        for start, duration, rise in self._rows:
            value, rate, accel = _ramp_one(t_s - start, duration, rise)
            values.append(value)
            rates.append(rate)
            accels.append(accel)
        return values, rates, accels


# -- the centre's path ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Path:
    """Piecewise centre motion over S segments sorted by start time: arclength ``sigma(tau) = c1 tau + c2 tau^2 +
    c3 tau^3 + c4 tau^4`` (tau from the segment's start) along a line ``p0 + unit sigma`` or an arc
    ``c + r (cos a, sin a)``, ``a = a0 + sign sigma / r``. A hold is a line with sigma = 0."""

    start_s: np.ndarray  # (S,)
    is_arc: np.ndarray  # (S,) bool
    p0_m: np.ndarray  # (S, 2)
    unit: np.ndarray  # (S, 2)
    arc_center_m: np.ndarray  # (S, 2)
    arc_radius_m: np.ndarray  # (S,)
    arc_angle0_rad: np.ndarray  # (S,)
    arc_sign: np.ndarray  # (S,) +1 counterclockwise in (north, east) coordinates, -1 the other way
    coeffs: np.ndarray  # (S, 4) c1..c4
    _start_list: list[float] = field(init=False, repr=False)
    _rows: tuple[tuple, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_start_list", self.start_s.tolist())
        columns = (self.start_s, self.is_arc, *self.p0_m.T, *self.unit.T, *self.arc_center_m.T, self.arc_radius_m,
                   self.arc_angle0_rad, self.arc_sign, *self.coeffs.T)  # fmt: skip
        object.__setattr__(self, "_rows", tuple(zip(*(c.tolist() for c in columns), strict=True)))

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre position, velocity and acceleration, each (T, 2)."""
        k = np.clip(np.searchsorted(self.start_s, t_s, side="right") - 1, 0, len(self.start_s) - 1)
        tau = np.maximum(t_s - self.start_s[k], 0.0)
        c1, c2, c3, c4 = self.coeffs[k].T
        sigma = tau * (c1 + tau * (c2 + tau * (c3 + tau * c4)))
        speed = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * 4.0 * c4))
        along = 2.0 * c2 + tau * (6.0 * c3 + tau * 12.0 * c4)
        radius = np.where(self.is_arc[k], self.arc_radius_m[k], 1.0)
        sign = self.arc_sign[k]
        angle = self.arc_angle0_rad[k] + sign * sigma / radius
        cos, sin = np.cos(angle), np.sin(angle)
        arc = self.is_arc[k][:, None]
        radial, tangent = np.stack([cos, sin], axis=-1), np.stack([-sin, cos], axis=-1)
        arc_pos = self.arc_center_m[k] + radius[:, None] * radial
        arc_vel = (sign * speed)[:, None] * tangent
        arc_acc = (sign * along)[:, None] * tangent - (speed * speed / radius)[:, None] * radial
        pos = np.where(arc, arc_pos, self.p0_m[k] + self.unit[k] * sigma[:, None])
        vel = np.where(arc, arc_vel, self.unit[k] * speed[:, None])
        acc = np.where(arc, arc_acc, self.unit[k] * along[:, None])
        return pos, vel, acc

    def at_one(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre position (m), velocity (m/s) and acceleration (m/s^2), each (2,) north/east, at one time:
        ``at`` in scalar arithmetic, cheaper than numpy for one time."""
        k = min(max(bisect.bisect_right(self._start_list, t_s) - 1, 0), len(self._rows) - 1)
        start, is_arc, p0_n, p0_e, u_n, u_e, c_n, c_e, radius, angle0, sign, c1, c2, c3, c4 = self._rows[k]
        tau = max(t_s - start, 0.0)
        sigma = tau * (c1 + tau * (c2 + tau * (c3 + tau * c4)))
        speed = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * 4.0 * c4))
        along = 2.0 * c2 + tau * (6.0 * c3 + tau * 12.0 * c4)
        if not is_arc:
            return (np.array([p0_n + u_n * sigma, p0_e + u_e * sigma]), np.array([u_n * speed, u_e * speed]),
                    np.array([u_n * along, u_e * along]))  # fmt: skip
        angle = angle0 + sign * sigma / radius
        cos, sin = math.cos(angle), math.sin(angle)
        v, a, inward = sign * speed, sign * along, speed * speed / radius
        return (np.array([c_n + radius * cos, c_e + radius * sin]), np.array([v * -sin, v * cos]),
                np.array([a * -sin - inward * cos, a * cos - inward * sin]))  # fmt: skip


@dataclass
class _Piece:
    """One geometric piece of a goto: a straight line or an arc, ``length_m`` long."""

    is_arc: bool
    start_m: np.ndarray  # (2,) where it starts
    unit: np.ndarray  # (2,) line direction (lines)
    center_m: np.ndarray  # (2,) arc centre (arcs)
    radius_m: float
    angle0_rad: float  # angle of the start about the centre (arcs)
    sign: float  # +1 / -1 (arcs)
    length_m: float
    turn_rad: float = 0.0  # heading change along the arc (arcs)
    entry: np.ndarray | None = None  # (2,) direction of travel at the start (default: ``unit``)
    exit: np.ndarray | None = None  # (2,) direction of travel at the end (default: ``unit``)

    def __post_init__(self) -> None:
        self.entry = self.unit if self.entry is None else self.entry
        self.exit = self.unit if self.exit is None else self.exit

    def point(self, sigma: float) -> tuple[np.ndarray, float]:
        """Position at arclength ``sigma`` from the piece's start, and the arc angle there (0 for lines)."""
        if not self.is_arc:
            return self.start_m + self.unit * sigma, 0.0
        angle = self.angle0_rad + self.sign * sigma / self.radius_m
        return self.center_m + self.radius_m * np.array([math.cos(angle), math.sin(angle)]), angle


@dataclass
class _Run:
    """Pieces flown without stopping; ``stop_turn_rad``: the face_path rotation on the spot after it (sharp
    corner), ``v_in``/``v_out``: speeds at its ends (planned), ``speed``: the goto's speed."""

    pieces: list[_Piece]
    speed: float
    face_path: bool
    stop_turn_rad: float = 0.0
    v_in: float = 0.0
    v_out: float = 0.0

    @property
    def length_m(self) -> float:
        return float(sum(p.length_m for p in self.pieces))


def _goto_runs(index: int, step: GotoStep, start: np.ndarray) -> list[_Run]:
    """The goto's geometry from ``start``: runs split at sharp corners. MissionError if an arc does not fit."""
    points = [np.asarray(start, dtype=float)]
    for wp in step.waypoints_ne_m:
        if np.linalg.norm(np.asarray(wp) - points[-1]) > 1e-9:
            points.append(np.asarray(wp, dtype=float))
    legs = [b - a for a, b in itertools.pairwise(points)]
    if not legs:
        return []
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
    zero = np.zeros(2)
    runs = [_Run([], step.speed_mps, step.face_path)]
    for k, (unit, length) in enumerate(zip(units, lengths, strict=True)):
        straight = max(length - cut[k] - cut[k + 1], 0.0)
        begin = points[k] + unit * cut[k]
        if straight > 1e-9:
            runs[-1].pieces.append(_Piece(False, begin, unit, zero, 0.0, 0.0, 0.0, straight))
        if k == len(turns):
            break
        turn = turns[k]
        if abs(turn) <= 1e-9:
            continue
        if step.corner_radius_m > 0:
            radius = step.corner_radius_m
            normal = np.sign(turn) * np.array([-unit[1], unit[0]])
            here = begin + unit * straight
            center = here + radius * normal
            angle0 = float(np.arctan2(*(here - center)[::-1]))
            # turning right (turn > 0, heading from north clockwise) is counterclockwise in (north, east)
            runs[-1].pieces.append(_Piece(True, here, zero, center, radius, angle0, float(np.sign(turn)),
                                          abs(turn) * radius, turn, unit, units[k + 1]))  # fmt: skip
        else:  # a sharp corner: stop there (turning on the spot when facing the path)
            runs[-1].stop_turn_rad = turn if step.face_path else 0.0
            runs.append(_Run([], step.speed_mps, step.face_path))
    return [r for r in runs if r.pieces or r.stop_turn_rad]


def _shift(coeffs: np.ndarray, tau0: float) -> np.ndarray:
    """c1..c4 of ``s(tau + tau0) - s(tau0)`` for ``s = c1 tau + ... + c4 tau^4``."""
    c = np.concatenate([[0.0], coeffs])  # c0..c4
    out = np.zeros(5)
    for k in range(5):  # binomial expansion
        for j in range(k, 5):
            out[k] += c[j] * math.comb(j, k) * tau0 ** (j - k)
    return out[1:]


def _poly(coeffs: np.ndarray, tau: float) -> float:
    c1, c2, c3, c4 = coeffs
    return tau * (c1 + tau * (c2 + tau * (c3 + tau * c4)))


def _speed_phases(run: _Run, accel: float) -> list[tuple[float, float, np.ndarray]]:
    """The run's speed profile: (duration, arclength at start, c1..c4) per phase: ramp from ``v_in`` to the peak
    speed, cruise, ramp to ``v_out``; the speed follows a smoothstep on a ramp (peak acceleration ``accel``)."""
    length, v_in, v_out = run.length_m, run.v_in, run.v_out
    peak = min(run.speed, math.sqrt(max((length * accel / 0.75 + v_in**2 + v_out**2) / 2.0, 0.0)))
    peak = max(peak, v_in, v_out)
    phases: list[tuple[float, float, np.ndarray]] = []
    s = 0.0
    up = 0.75 * abs(peak**2 - v_in**2) / accel
    down = 0.75 * abs(peak**2 - v_out**2) / accel
    cruise = max(length - up - down, 0.0)
    for v_a, v_b, dist in ((v_in, peak, up), (peak, peak, cruise), (peak, v_out, down)):
        if dist <= 1e-12:
            continue
        if v_a == v_b:
            duration, coeffs = dist / v_a, np.array([v_a, 0.0, 0.0, 0.0])
        else:
            duration = 1.5 * abs(v_b - v_a) / accel
            dv = v_b - v_a
            coeffs = np.array([v_a, 0.0, dv / duration**2, -dv / (2.0 * duration**3)])
        phases.append((duration, s, coeffs))
        s += dist
    return phases


def _time_at(coeffs: np.ndarray, duration: float, target: float) -> float:
    """Time in [0, duration] at which ``_poly(coeffs, tau)`` (increasing) reaches ``target``."""
    lo, hi = 0.0, duration
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _poly(coeffs, mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _rotation_rise(radius_m: float, turn_rad: float, duration_s: float, accel: float) -> float:
    """Rise time of a ``duration_s`` rotation by ``turn_rad`` (``_ramp``) keeping a slot ``radius_m`` from the
    centre under ``accel`` (as short as that allows, at most half the duration)."""
    half = 0.5 * duration_s
    if radius_m <= 0 or abs(turn_rad) <= 0:
        return half

    def peak(rise: float) -> float:
        rate = abs(turn_rad) / (duration_s - rise)
        return radius_m * math.hypot(1.5 * rate / rise, rate * rate)

    if peak(half) > accel:
        return half
    lo, hi = 1e-6 * duration_s, half
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if peak(mid) <= accel else (mid, hi)
    return hi


@functools.lru_cache(maxsize=16)
def _leg_profiles(legs: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples over a 1-s change of ``legs`` legs in equal shares (``_change_peak_accel``): (3, legs, X) value,
    rate and acceleration of each leg's ramp, and (3, X) of the whole change's ramp."""
    x = np.linspace(0.0, 1.0, 481)
    share = 1.0 / max(legs, 1)
    each = np.array([_ramp(x - k * share, np.array(share), np.array(0.5 * share)) for k in range(legs)])
    whole = np.array(_ramp(x, np.array(1.0), np.array(0.5)))
    return np.moveaxis(each, 0, 1) if legs else np.zeros((3, 0, len(x))), whole


def _change_peak_accel(start: np.ndarray, waypoints: list[np.ndarray], turn_rad: float) -> float:
    """Largest slot acceleration (frame-relative, m/s^2) of a change lasting 1 s: legs through ``waypoints`` in
    equal shares, each a ``_ramp`` with rise = half its share; the frame turns by ``turn_rad`` along one
    ``_ramp`` over the whole. Everything scales with the duration: a change of duration T peaks at this / T^2."""
    each, whole = _leg_profiles(len(waypoints))
    deltas = np.diff(np.array([start, *waypoints]), axis=0) if waypoints else np.zeros((0, *start.shape))
    q = start + np.einsum("kx,knd->xnd", each[0], deltas)
    dq = np.einsum("kx,knd->xnd", each[1], deltas)
    ddq = np.einsum("kx,knd->xnd", each[2], deltas)
    rate, acc = (turn_rad * whole[1])[:, None, None], (turn_rad * whole[2])[:, None, None]
    accel = ddq + 2.0 * rate * dq @ _J.T + acc * q @ _J.T - rate**2 * q
    return float(np.sqrt(np.einsum("xnd,xnd->xn", accel, accel).max(initial=0.0))) * 1.01  # sampling margin


def _valid_permutations(nominal: np.ndarray, leaders: tuple[int, ...], cost: np.ndarray) -> list[np.ndarray]:
    """Every assignment putting the leaders on spanning nominal points, cheapest first (small n only)."""
    n = len(nominal)
    perms = np.array(list(itertools.permutations(range(n))))
    total = cost[np.arange(n), perms].sum(axis=1)
    return [p for p in perms[np.argsort(total, kind="stable")] if leaders_span(nominal, leaders, p)]


@functools.lru_cache(maxsize=64)
def _base_formation(shape: str, n: int, spacing_m: float) -> Formation:
    """``make_formation`` in nominal order (immutable: shared between references)."""
    return make_formation(shape, n, spacing_m)


@dataclass
class _ChangePlan:
    perm: np.ndarray
    goal: np.ndarray  # (n, 2) frame offsets after the change, fleet order
    waypoints: list[np.ndarray]  # (n, 2) frame offsets at the end of each leg (the last is ``goal``)
    rotation: float
    closest: float
    duration: float
    cost: float


class _Builder:
    """Walks the steps once, collecting path segments, blends, formations and step times."""

    def __init__(self, plan: FlightPlan, steps: tuple[Step, ...], start_center_ne_m: np.ndarray,
                 start_positions_ne_m: np.ndarray | None) -> None:  # fmt: skip
        self.plan, self.steps = plan, steps
        self.n = len(plan.fleet)
        self.accel = plan.limits.max_accel_mps2 * REFERENCE_ACCEL_FRACTION
        # changes keep the slots apart by the minimum separation plus the margin for estimate errors
        self.min_sep = plan.limits.min_separation_m + plan.limits.estimate_margin_m
        self.leaders = plan.leader_indices
        self.start_positions = start_positions_ne_m
        self.t = 0.0
        self.pos = np.asarray(start_center_ne_m, dtype=float)
        self.segments: list[tuple] = []
        self.blends: list[tuple[float, float, float, float, float, np.ndarray]] = []
        self.formations: list[Formation] = []
        self.assignments: list[SlotAssignment] = []
        self.formation_start_s: list[float] = []
        self.step_start_s: list[float] = []
        self.step_end_s: list[float] = []
        self.heading = 0.0  # target heading (yaw)
        self.phi = 0.0  # target frame rotation
        self.q: np.ndarray | None = None  # (n, 2) target frame offsets, fleet order
        self.perm: np.ndarray | None = None
        self.base_q = np.zeros((self.n, 2))
        self.base_heading = 0.0
        self.change_end = 0.0
        self.change_radius = 0.0  # largest slot distance from the centre during the latest change
        self.max_speed = 0.0
        self.runs: dict[int, list[_Run]] = {}  # per goto step: its runs (``plan_gotos``)

    # -- pieces of the timeline -------------------------------------------------------------------------------

    def formation(self, shape: str, spacing_m: float) -> Formation:
        return _base_formation(shape, self.n, spacing_m)

    def hold(self, duration_s: float) -> None:
        zero = np.zeros(2)
        self.segments.append((self.t, False, self.pos.copy(), zero, zero, 0.0, 0.0, 0.0, np.zeros(4)))
        self.t += max(duration_s, 0.0)

    def blend(self, start: float, duration: float, rise: float, frame_turn: float, heading_turn: float,
              body: np.ndarray | None) -> None:  # fmt: skip
        body = np.zeros((self.n, 2)) if body is None else body
        self.blends.append((start, duration, min(rise, 0.5 * duration), frame_turn, heading_turn, body))

    # -- formation steps --------------------------------------------------------------------------------------

    def run_formation(self, index: int, step: FormationStep) -> None:
        spacing = float(step.spacing_m if step.spacing_m is not None else self.plan.spacing_m)
        base = self.formation(step.shape, spacing)
        heading = float(np.radians(step.heading_deg)) if step.heading_deg is not None else self.heading
        if self.q is None:  # the first formation is in force from mission time 0
            self._first_formation(index, step, base, spacing, heading)
            return
        turn = float((heading - self.heading + np.pi) % (2 * np.pi) - np.pi)
        duration = step.transition_s if step.transition_s is not None else self.plan.limits.transition_s
        plan = self._plan_change(base, turn, float(duration))
        start = max(self.t, self.change_end)
        if plan.rotation or turn:
            self.blend(start, plan.duration, 0.5 * plan.duration, plan.rotation, turn, None)
        share = plan.duration / max(len(plan.waypoints), 1)
        previous = self.q
        phases = []
        for k, target in enumerate(plan.waypoints):
            self.blend(start + k * share, share, 0.5 * share, 0.0, 0.0, target - previous)
            phases.append(np.flatnonzero(np.linalg.norm(target - previous, axis=1) > 1e-12))
            previous = target
        self.change_radius = float(max(np.linalg.norm(w, axis=1).max() for w in [self.q, *plan.waypoints]))
        self.q, self.perm = plan.goal, plan.perm
        self.heading += turn
        self.phi += plan.rotation
        self.change_end = start + plan.duration
        formation = permute_formation(base, plan.perm, self.leaders)
        self._record(index, step, formation, spacing, plan.perm, start, self.change_end,
                     phases, plan.rotation, plan.closest)  # fmt: skip
        if step.wait:
            self.hold(self.change_end - self.t)

    def _first_formation(self, index: int, step: FormationStep, base: Formation, spacing: float,
                         heading: float) -> None:  # fmt: skip
        slots = base.body_slots_m @ rotation_ne(heading).T
        if self.start_positions is None:
            perm = np.arange(self.n)  # fleet order = slot order (FormationError if the leaders do not span)
        else:
            start = np.asarray(self.start_positions, dtype=float) - self.pos
            perm = assign_slots(start, slots, nominal=base.nominal, leaders=self.leaders)
        formation = permute_formation(base, perm, self.leaders)
        self.q = self.base_q = slots[perm]
        self.perm = perm
        self.heading = self.base_heading = heading
        self._record(index, step, formation, spacing, perm, 0.0, 0.0, [], 0.0, float("inf"))

    def _record(self, index: int, step: FormationStep, formation: Formation, spacing: float, perm: np.ndarray,
                start: float, end: float, phases: list[np.ndarray], rotation: float, closest: float) -> None:
        self.formations.append(formation)
        self.formation_start_s.append(start)
        self.assignments.append(SlotAssignment(
            step_index=index, shape=step.shape, spacing_m=spacing, heading_rad=self.heading,
            slot_of_vehicle=tuple(int(s) for s in perm), formation=formation, start_s=start, end_s=end,
            phases=tuple(tuple(int(v) for v in g) for g in phases), rotation_rad=rotation, closest_m=closest,
            clear=closest >= self.min_sep,
        ))  # fmt: skip

    def _plan_change(self, base: Formation, turn: float, transition_s: float) -> _ChangePlan:
        """The change from the slots in force to ``base`` turned by ``turn``, for a frame that turns with the
        heading (the shape changes as if the heading stayed) and for one that stays (straight lines in the NE
        frame): the cheapest valid assignment on ``plan_path``'s path and, when that path comes too close, for
        few vehicles also the cheapest other valid assignment whose straight lines are clear. The clear plan of
        shortest duration wins (then the cheaper, then the turning frame); if none is clear, the one coming
        closest to it."""
        start = self.q
        plans: list[_ChangePlan] = []
        for rotation in dict.fromkeys([turn, 0.0]):  # the turning frame first
            goals = base.body_slots_m @ rotation_ne(self.heading + turn - self.phi - rotation).T
            cost = squared_distances(start, goals)
            perm = assign_slots(start, goals, nominal=base.nominal, leaders=self.leaders, prefer=self.perm)
            path, closest = plan_path(start, goals[perm], self.min_sep)
            trials = [(perm, path, closest)]
            if closest < self.min_sep and self.n <= _ALTERNATIVES_MAX_N:
                for other in _valid_permutations(base.nominal, self.leaders, cost):
                    gap = closest_approach(start, goals[other])[0]
                    if gap >= self.min_sep:
                        trials.append((other, [goals[other]], gap))
                        break
            for p, path, closest in trials:
                peak = _change_peak_accel(start, path, rotation) if path or rotation else 0.0
                duration = max(transition_s, math.sqrt(peak / self.accel))
                plans.append(_ChangePlan(p, goals[p], path, rotation, closest, duration,
                                         float(cost[np.arange(self.n), p].sum())))  # fmt: skip
        clear = [p for p in plans if p.closest >= self.min_sep]
        if clear:
            return min(clear, key=lambda p: (round(p.duration, 6), p.cost))
        return max(plans, key=lambda p: p.closest)

    # -- gotos ------------------------------------------------------------------------------------------------

    def plan_gotos(self, first: int) -> None:
        """Geometry of every goto and the speeds at the joints of runs (two passes: what the accelerations
        allow forward and backward); consecutive gotos join without stopping when they continue straight on
        (``first``: the first formation step, flown at time 0, does not stand between them)."""
        pos = self.pos.copy()
        chain: list[_Run] = []
        joined: list[bool] = []  # whether chain[k] flows into chain[k + 1]
        previous_goto = None  # index into chain of the last run of the latest goto, if it may still be joined
        for index, step in enumerate(self.steps):
            if isinstance(step, GotoStep):
                runs = _goto_runs(index, step, pos)
                self.runs[index] = runs
                if not runs:
                    continue
                head = runs[0].pieces[0] if runs[0].pieces else None
                if previous_goto is not None and head is not None:
                    last = chain[-1]
                    if (last.pieces and not last.stop_turn_rad
                            and float(last.pieces[-1].exit @ head.entry) > 1.0 - 1e-12):  # fmt: skip
                        joined[-1] = True
                chain.extend(runs)
                joined.extend(False for _ in runs)
                pos = np.asarray(step.waypoints_ne_m[-1], dtype=float)
                previous_goto = len(chain) - 1
                self.max_speed = max(self.max_speed, step.speed_mps)
            elif not (isinstance(step, FormationStep) and (not step.wait or index == first)):
                previous_goto = None  # a hold, a waiting change or a vehicle action: stop before it
        a = self.accel
        joints = [min(chain[k].speed, chain[k + 1].speed) if joined[k] else 0.0 for k in range(len(chain) - 1)]
        v = 0.0
        for k in range(len(chain) - 1):  # forward: what each run can accelerate to
            v = joints[k] = min(joints[k], math.sqrt(v * v + chain[k].length_m * a / 0.75))
        v = 0.0
        for k in range(len(chain) - 1, 0, -1):  # backward: what each run can brake from
            v = joints[k - 1] = min(joints[k - 1], math.sqrt(v * v + chain[k].length_m * a / 0.75))
        for k, run in enumerate(chain):
            run.v_in = joints[k - 1] if k > 0 else 0.0
            run.v_out = joints[k] if k < len(joints) else 0.0

    def run_goto(self, index: int) -> None:
        for run in self.runs.get(index, []):
            self.fly(run)
            if run.stop_turn_rad:
                self.turn_on_the_spot(run.stop_turn_rad)

    def fly(self, run: _Run) -> None:
        """Segments of one run (its speed phases cut at the piece boundaries), and the face_path rotations of its
        arcs."""
        phases = _speed_phases(run, self.accel)
        if not phases:
            return
        t0 = self.t
        bounds = np.cumsum([0.0] + [p.length_m for p in run.pieces]).tolist()
        phase_starts = [s for _, s, _ in phases]
        phase_t0 = np.cumsum([0.0] + [d for d, _, _ in phases]).tolist()

        def locate(s: float) -> tuple[int, float]:
            """Speed phase and time into it at which the run reaches arclength ``s``."""
            k = max(bisect.bisect_right(phase_starts, s + 1e-12) - 1, 0)
            duration, s0, coeffs = phases[k]
            return k, (_time_at(coeffs, duration, s - s0) if s > s0 + 1e-12 else 0.0)

        def time_of(s: float) -> float:
            k, tau = locate(s)
            return t0 + phase_t0[k] + tau

        cuts = sorted(set(bounds) | set(phase_starts))
        for s_a, s_b in itertools.pairwise(cuts):
            if s_b - s_a <= 1e-9:
                continue
            j = min(max(bisect.bisect_right(bounds, 0.5 * (s_a + s_b)) - 1, 0), len(run.pieces) - 1)
            piece = run.pieces[j]
            k, tau = locate(s_a)
            here, angle = piece.point(s_a - bounds[j])
            self.segments.append((t0 + phase_t0[k] + tau, piece.is_arc, here, piece.unit, piece.center_m,
                                  piece.radius_m, angle, piece.sign, _shift(phases[k][2], tau)))  # fmt: skip
        self.pos = run.pieces[-1].point(run.pieces[-1].length_m)[0]
        self.t = t0 + phase_t0[-1]
        for j, piece in enumerate(run.pieces):  # face_path: turn with each arc
            if piece.is_arc and run.face_path:
                begin = time_of(bounds[j])
                end = self.t if j == len(run.pieces) - 1 else time_of(bounds[j + 1])
                duration = end - begin
                rise = _rotation_rise(self.radius(begin), piece.turn_rad, duration, self.accel)
                self.blend(begin, duration, rise, piece.turn_rad, piece.turn_rad, None)
                self.heading += piece.turn_rad
                self.phi += piece.turn_rad

    def radius(self, t_s: float) -> float:
        """Largest distance of a slot from the centre from mission time ``t_s`` on (the latest change's largest
        while it runs)."""
        now = float(np.linalg.norm(self.q, axis=1).max())
        return max(now, self.change_radius) if t_s < self.change_end else now

    def turn_on_the_spot(self, turn: float) -> None:
        """face_path at a sharp corner: the centre stopped, the formation turns (within the acceleration)."""
        start = np.asarray(self.q)
        peak = _change_peak_accel(start, [], turn)
        duration = math.sqrt(peak / self.accel)
        self.blend(self.t, duration, 0.5 * duration, turn, turn, None)
        self.heading += turn
        self.phi += turn
        self.hold(duration)


def _step_text(step: Step, altitude_m: float) -> str:
    if isinstance(step, TakeoffStep):
        return f"takeoff to {step.altitude_m or altitude_m:g} m"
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
        cols = list(zip(*builder.segments, strict=True))
        self._path = _Path(
            start_s=np.array(cols[0], dtype=float),
            is_arc=np.array(cols[1], dtype=bool),
            p0_m=np.array(cols[2], dtype=float),
            unit=np.array(cols[3], dtype=float),
            arc_center_m=np.array(cols[4], dtype=float),
            arc_radius_m=np.array(cols[5], dtype=float),
            arc_angle0_rad=np.array(cols[6], dtype=float),
            arc_sign=np.array(cols[7], dtype=float),
            coeffs=np.array(cols[8], dtype=float).reshape(-1, 4),
        )
        n = builder.n
        blends = builder.blends or [(0.0, 0.0, 0.0, 0.0, 0.0, np.zeros((n, 2)))]
        columns = list(zip(*blends, strict=True))
        self._blends = _Blends(*(np.array(c, dtype=float) for c in columns))
        self._deltas = self._blends.body_m.reshape(len(blends), 2 * n)  # (K, 2n)
        self._base_q = np.asarray(builder.base_q, dtype=float).copy()
        self._base_heading = float(builder.base_heading)
        self.formations: tuple[Formation, ...] = tuple(builder.formations)
        """Formations in force, in order, permuted to fleet order (``ReferenceSamples.formation_index``)."""
        self.assignments: tuple[SlotAssignment, ...] = tuple(builder.assignments)
        """One per formation in force (same order as ``formations``): slot of each vehicle, stress, how the change
        is flown."""
        self._formation_start_s = np.array(builder.formation_start_s)
        self._formation_start_list: list[float] = list(builder.formation_start_s)
        self.step_start_s: tuple[float, ...] = tuple(builder.step_start_s)
        """Mission time at which each step starts, seconds."""
        self.step_end_s: tuple[float, ...] = tuple(builder.step_end_s)
        """Mission time at which each step ends (equal to its start for takeoff, land, rtl), seconds."""
        self.step_texts: tuple[str, ...] = tuple(_step_text(s, builder.plan.altitude_m) for s in builder.steps)
        """Human text of each step."""
        self.duration_s: float = float(builder.t)
        """Mission time at which the last step ends, seconds."""
        self.accel_mps2: float = float(builder.accel)
        """Acceleration the reference's ramps are sized for (``REFERENCE_ACCEL_FRACTION`` x max_accel_mps2)."""
        self._max_speed = float(builder.max_speed)
        self._last_formation_ne: tuple | None = None  # ``_formation_ne``'s latest ((values, rates), result)
        self.step_start_speed_mps: tuple[float, ...] = tuple(
            float(np.linalg.norm(self.at(t).slots_vel_ne_mps, axis=1).max()) for t in self.step_start_s)
        """Fastest slot speed when each step starts (0 when the reference is at rest there; a goto that continues
        the previous one starts at speed: holding mission time there would stop the slots at once), m/s."""

    @classmethod
    def from_plan(
        cls,
        plan: FlightPlan,
        start_center_ne_m: np.ndarray | None = None,
        *,
        start_positions_ne_m: np.ndarray | None = None,
        steps: tuple[Step, ...] | None = None,
    ) -> Reference:
        """Build the reference; ``start_center_ne_m`` (2,) overrides ``plan.start_center_ne_m``, ``steps`` the
        plan's steps (a manual formation of the same fleet and limits).

        ``start_positions_ne_m`` (n, 2): where the vehicles are (fleet order, NE metres) when the first formation
        takes over: they are assigned to its slots by minimum cost (``core.assignment``). Default: the fleet
        order is the slot order. Every later change is assigned from the slots in force (``assignments``).

        Raises FormationError (a shape the fleet cannot fly, leaders that cannot span the plane) or MissionError
        (a corner radius that does not fit, no formation step).
        """
        steps = plan.steps if steps is None else steps
        if not any(isinstance(s, FormationStep) for s in steps):
            raise MissionError("the mission has no formation step", field="steps",
                               expected="a formation step (e.g. '- formation: square')")
        start = plan.start_center_ne_m if start_center_ne_m is None else start_center_ne_m
        positions = None
        if start_positions_ne_m is not None:
            positions = np.asarray(start_positions_ne_m, dtype=float).reshape(len(plan.fleet), 2)
        builder = _Builder(plan, steps, np.asarray(start, dtype=float), positions)
        first = next(i for i, s in enumerate(steps) if isinstance(s, FormationStep))
        builder.plan_gotos(first)
        builder.run_formation(first, steps[first])  # in force from time 0
        for index, step in enumerate(steps):
            builder.step_start_s.append(float(builder.t))
            if isinstance(step, FormationStep) and index != first:
                builder.run_formation(index, step)
            elif isinstance(step, GotoStep):
                builder.run_goto(index)
            elif isinstance(step, HoldStep):
                builder.hold(step.duration_s)
            builder.step_end_s.append(float(builder.t))
        builder.hold(0.0)  # the centre stays at the end of the last leg
        return cls(builder)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return self.formations[0].n

    def assignment_at(self, t_s: float) -> SlotAssignment:
        """The assignment of the formation in force at mission time ``t_s``."""
        return self.assignments[self._formation_at(float(t_s))]

    def _formation_at(self, t: float) -> int:
        return max(bisect.bisect_right(self._formation_start_list, t) - 1, 0)

    def sample(self, times_s: np.ndarray) -> ReferenceSamples:
        """The reference at every time of ``times_s`` (T,), vectorised."""
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        center, center_vel, center_acc = self._path.at(t)
        value, rate, accel = self._blends.weights(t)
        heading = self._base_heading + value @ self._blends.heading_rad
        phi = value @ self._blends.frame_turn_rad
        phi_rate = (rate @ self._blends.frame_turn_rad)[:, None, None]
        phi_acc = (accel @ self._blends.frame_turn_rad)[:, None, None]
        shape = (len(t), self.n, 2)
        q = self._base_q + (value @ self._deltas).reshape(shape)
        q_rate = (rate @ self._deltas).reshape(shape)
        q_acc = (accel @ self._deltas).reshape(shape)
        rot = np.moveaxis(rotation_ne(phi), -1, 0)  # (T, 2, 2)
        slots = np.einsum("tij,tnj->tni", rot, q) + center[:, None, :]
        # d/dt R(phi) q = R (q' + phi' J q); d2/dt2 = R (q'' + 2 phi' J q' + phi'' J q - phi'^2 q)
        frame_vel = q_rate + phi_rate * q @ _J.T
        frame_acc = q_acc + 2.0 * phi_rate * q_rate @ _J.T + phi_acc * q @ _J.T - phi_rate**2 * q
        slots_vel = np.einsum("tij,tnj->tni", rot, frame_vel) + center_vel[:, None, :]
        slots_acc = np.einsum("tij,tnj->tni", rot, frame_acc) + center_acc[:, None, :]
        starts = np.array(self.step_start_s)
        return ReferenceSamples(
            t_s=t,
            slots_ne_m=slots,
            slots_vel_ne_mps=slots_vel,
            center_ne_m=center,
            center_vel_ne_mps=center_vel,
            heading_rad=heading,
            formation_index=np.maximum(np.searchsorted(self._formation_start_s, t, side="right") - 1, 0),
            step_index=np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1),
            slots_acc_ne_mps2=slots_acc,
            center_acc_ne_mps2=center_acc,
        )

    def at(self, t_s: float) -> ReferenceSample:
        """The reference at mission time ``t_s`` (one control tick): ``sample([t_s])``'s values (to rounding),
        by a single-time path (scalar arithmetic and a few small products: tens of microseconds, not hundreds)."""
        t = float(t_s)
        center, center_vel, center_acc = self._path.at_one(t)
        body_ne, body_vel_ne, body_acc_ne, heading = self._formation_ne(*self._blends.weights_at(t))
        step = min(max(bisect.bisect_right(self.step_start_s, t) - 1, 0), len(self.step_start_s) - 1)
        index = self._formation_at(t)
        return ReferenceSample(
            t_s=t,
            slots_ne_m=body_ne + center,
            slots_vel_ne_mps=body_vel_ne + center_vel,
            center_ne_m=center,
            center_vel_ne_mps=center_vel,
            heading_rad=heading,
            formation=self.formations[index],
            step_index=step,
            step_text=self.step_texts[step],
            done=t >= self.duration_s,
            formation_index=index,
            slots_acc_ne_mps2=body_acc_ne + center_acc,
            center_acc_ne_mps2=center_acc,
        )

    def _formation_ne(self, values: list[float], rates: list[float],
                      accels: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:  # fmt: skip
        """Slots about the centre (n, 2) NE metres, their velocities (n, 2) m/s, accelerations (n, 2) m/s^2 and
        the heading (radians) for blend ramp values, rates and accelerations (``_Blends.weights_at``). The last
        result is kept: between blends the ramps stay put and a tick only moves the centre."""
        key = (values, rates, accels)
        last = self._last_formation_ne
        if last is not None and last[0] == key:
            return last[1]
        weights = np.array([values, rates, accels])  # (3, K)
        heading = self._base_heading + float(weights[0] @ self._blends.heading_rad)
        phi, phi_rate, phi_acc = (weights @ self._blends.frame_turn_rad).tolist()
        frame = (weights @ self._deltas).reshape(3, self.n, 2)  # q, q', q'' (q without its base yet)
        frame[0] += self._base_q
        if phi_rate or phi_acc:
            # d/dt R(phi) q = R (q' + phi' J q); d2/dt2 R(phi) q = R (q'' + 2 phi' J q' + phi'' J q - phi'^2 q)
            turned = frame[:2] @ _J.T
            frame[2] += (2.0 * phi_rate) * turned[1] + phi_acc * turned[0] - (phi_rate * phi_rate) * frame[0]
            frame[1] += phi_rate * turned[0]
        c, s = math.cos(phi), math.sin(phi)
        ne = frame @ np.array([[c, s], [-s, c]])  # rotation_ne(phi).T: frame rows (n, 2) -> NE rows
        result = ne[0], ne[1], ne[2], heading
        self._last_formation_ne = key, result
        return result

    def path_ne_m(self, step_m: float = 5.0) -> np.ndarray:
        """The planned path of the formation centre, (k, 2) points about ``step_m`` apart or closer."""
        speed = max(self._max_speed, 1e-3)
        times = np.linspace(0.0, self.duration_s, max(2, int(self.duration_s * speed / step_m) + 2))
        return self._path.at(times)[0]
