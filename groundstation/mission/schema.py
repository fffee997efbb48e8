"""Mission file schema (pydantic v2): what a mission YAML may say, with units in every field name.

Every model refuses unknown keys (listing the allowed ones) and documents each field with the docstring under
it; ``missions/README.md`` is the reference for mission writers. Positions are (north, east) metres in the common
local NED frame around the mission origin; altitudes are metres up, above the mission's ``altitude_reference``
(each vehicle's own home by default).

Steps are written as a bare name (``takeoff``, ``land``, ``rtl``), a one-key mapping with a scalar
(``formation: square``, ``hold: 5``, ``takeoff: 10``) or a one-key mapping with options
(``goto: {waypoints_ne_m: [[0, 20]], speed_mps: 3}``); they validate into the ``*Step`` models below, each with
a ``kind``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    SecretStr,
    Tag,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from groundstation.core import ROTATION_RULES, SHAPES, ControlParams
from groundstation.core.formation import Role
from groundstation.errors import LinkError
from groundstation.link.urls import parse_connection

MAX_DISTANCE_M = 20_000.0
"""Largest |north| or |east| of any position, and largest distance or radius, metres."""
MAX_DURATION_S = 3600.0
"""Longest hold, transition or simulated time, seconds."""
MAX_MISSION_S = 7200.0
"""Longest whole mission (the reference's duration), seconds."""
MAX_ALTITUDE_M = 500.0
"""Highest altitude limit above the origin, metres."""
MAX_VEHICLES = 32
MAX_OBSTACLES = 64
MAX_STEPS = 100
MAX_POINTS = 200
"""Most waypoints in one goto, vertices in a geofence polygon."""
PX4_MAX_SPEED_MPS = 20.0
"""Largest horizontal speed PX4 flies (the upper end of MPC_XY_VEL_MAX), m/s: ``check`` refuses a faster plan
unless the mission is ``offline_only``."""
MAX_NAME_CHARS = 64


def _not_bool(value: Any) -> Any:
    """YAML's true/false is not a number (pydantic would read it as 1/0)."""
    if isinstance(value, bool):
        raise PydanticCustomError("bool_number", "invalid value {value}", {"value": value, "expected": "a number"})
    return value


Real = Annotated[float, BeforeValidator(_not_bool)]
"""A finite number (no true/false; NaN and inf are refused by every model's ``allow_inf_nan=False``)."""
Int = Annotated[int, Field(strict=True)]
"""A whole number written as one (no true/false, no 1.0, no text)."""
Coord = Annotated[Real, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)]
PointNE = tuple[Coord, Coord]
"""A (north_m, east_m) pair in the common frame."""

Shape = Literal[SHAPES]  # type: ignore[valid-type]

_CORE = ControlParams()  # the control core's defaults: the one place of the gains' and limits' default values


class StrictModel(BaseModel):
    """Base of every mission model: frozen, unknown keys refused with the list of allowed keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _refuse_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            unknown = [str(k) for k in data if k not in cls.model_fields]
            if unknown:
                raise PydanticCustomError(
                    "unknown_key",
                    "unknown key {keys}",
                    {"keys": ", ".join(repr(k) for k in unknown), "key": unknown[0], "expected": allowed_keys(cls)},
                )
        return data


def allowed_keys(model: type[BaseModel]) -> str:
    """The keys a mapping of ``model`` accepts, for error messages."""
    return "one of: " + ", ".join(k for k, f in model.model_fields.items() if not f.exclude)


class GeoPoint(StrictModel):
    """A geodetic position (WGS-84)."""

    lat_deg: Real = Field(ge=-90, le=90)
    """Latitude, degrees north."""
    lon_deg: Real = Field(ge=-180, le=180)
    """Longitude, degrees east."""
    alt_m: Real = Field(0.0, ge=-500, le=9000)
    """Altitude above mean sea level, metres."""


class Vehicle(StrictModel):
    """One vehicle of the fleet; the fleet's order is the formation's slot order."""

    system_id: Int = Field(ge=1, le=254)
    """MAVLink system id of the vehicle (PX4 SITL instance i has i + 1)."""
    connection: str
    """Where to reach it: ``udpin://127.0.0.1:14540`` (also ``udpin:127.0.0.1:14540``, ``udpout://host:port``,
    ``tcpin://ip:port``, ``tcpout://host:port``, ``serial:///dev/ttyUSB0:57600``); vehicles on one radio or
    router give the same connection (told apart by system id); stored in the MAVSDK 4 spelling."""
    role: Role = Role.FOLLOWER
    """``leader`` (follows the mission's reference directly) or ``follower`` (kept in shape by the stress matrix)."""

    @field_validator("connection")
    @classmethod
    def _normalise_connection(cls, text: str) -> str:
        try:
            return parse_connection(text).mavsdk_url
        except LinkError as exc:
            raise PydanticCustomError("connection", "{reason}", {"reason": str(exc)}) from exc


class Gains(StrictModel):
    """Control gains of the formation law (Zhang et al. 2024, Eqs. 4, 8, 10; ``core.ControlParams``)."""

    kp: Real = Field(_CORE.kp, gt=0, le=25)
    """Follower position gain k_p on stress-weighted slot errors, 1/s^2."""
    kv: Real = Field(_CORE.kv, gt=0, le=25)
    """Follower velocity gain k_v on stress-weighted slot velocity errors, 1/s."""
    leader_kp: Real = Field(_CORE.leader_kp, gt=0, le=25)
    """Leader position gain toward its slot, 1/s^2 (the paper has no leader law)."""
    leader_kv: Real = Field(_CORE.leader_kv, gt=0, le=25)
    """Leader velocity gain toward its slot velocity, 1/s."""
    beta1: Real = Field(_CORE.beta1, ge=0, le=1000)
    """Obstacle repulsion gain beta_1, m/s^2 per unit mass: |F| = beta_1 (1/s - 1)^2 across the influence band."""
    zeta1: Real = Field(_CORE.zeta1, ge=0, le=10)
    """Rotational force gain zeta_1: |F_rot| = zeta_1 |F_rep| (0 switches the rotational force off)."""
    eta1: Real = Field(_CORE.eta1, gt=0, le=10)
    """Rotational force range: active within eta_1 times the influence radius."""
    rotation_rule: Literal[ROTATION_RULES] = _CORE.rotation_rule  # type: ignore[valid-type]
    """How the rotational force picks its turning side (``core.apf``): ``clockwise``, ``counterclockwise`` (every
    obstacle turns the vehicle the same way: escapes overlapping obstacles) or ``paper`` (toward the target's side)."""
    separation_gain: Real = Field(_CORE.separation_gain, ge=0, le=1000)
    """Gain of the vehicle-vehicle repulsion safety net, m/s^2 per unit mass (0 switches it off)."""


class VehicleResponse(StrictModel):
    """How the vehicles follow a horizontal velocity setpoint: PX4's velocity loop on the airframe
    (``core.vehicle_model``); the live law's gains and the safety filter's predictions are derived from it.
    Defaults: PX4 SIH quadcopter, stock parameters (fitted to PX4 SITL, ``tests/data/px4_sitl/fit.json``)."""

    vel_p_acc: Real = Field(1.8, gt=0, le=20)
    """PX4 MPC_XY_VEL_P_ACC: velocity error -> acceleration, (m/s^2) per (m/s)."""
    vel_i_acc: Real = Field(0.4, ge=0, le=20)
    """PX4 MPC_XY_VEL_I_ACC: integral gain, (m/s^2) per m."""
    vel_d_acc: Real = Field(0.2, ge=0, le=5)
    """PX4 MPC_XY_VEL_D_ACC: derivative gain, (m/s^2) per (m/s^2)."""
    drag_per_s: Real = Field(0.93, ge=0, le=10)
    """Linear horizontal drag of the airframe, 1/s (SIH: SIH_KDV / SIH_MASS ~ 1)."""
    attitude_lag_s: Real = Field(0.2, ge=0, le=2)
    """Time constant of the attitude loop (acceleration lag), seconds."""
    dead_time_s: Real = Field(0.045, ge=0, le=1)
    """Dead time from setpoint to response, seconds."""
    max_accel_mps2: Real = Field(9.3, gt=0, le=20)
    """Largest horizontal acceleration the vehicle can produce (tilt limit), m/s^2."""
    latency_s: Real = Field(0.05, ge=0, le=1)
    """One-way link latency assumed by the gain design and the safety filter, seconds."""
    phase_margin_deg: Real = Field(55.0, ge=20, le=75)
    """Phase margin the position-loop gains are designed for, degrees."""


class Limits(StrictModel):
    """Safety limits; the station and the simulator enforce them, ``check`` tests the plan against them."""

    max_speed_mps: Real = Field(_CORE.v_max_mps, gt=0, le=100)
    """Largest horizontal speed commanded to any vehicle, m/s."""
    min_speed_mps: Real = Field(_CORE.v_min_mps, ge=0, le=100)
    """Smallest speed of a moving follower, m/s (the paper's v_min; 0 = none)."""
    max_accel_mps2: Real = Field(_CORE.a_max_mps2, gt=0, le=50)
    """Largest horizontal acceleration commanded, m/s^2."""
    min_separation_m: Real = Field(_CORE.separation_min_m, gt=0, le=100)
    """Smallest allowed horizontal distance between two vehicles, metres (the separation force is unbounded there)."""
    estimate_margin_m: Real = Field(1.5, ge=0, le=20)
    """Distance the safety filter and the formation changes keep beyond ``min_separation_m`` and every collision
    radius, for position-estimate errors (PX4 SITL's EKF position strays up to ~0.5 m per axis from the truth, so
    two vehicles' relative error reaches ~1 m), metres."""
    separation_influence_m: Real | None = Field(None, gt=0, le=500)
    """Distance below which two vehicles repel each other, metres; default: 3 x ``min_separation_m``."""
    land_drift_m: Real = Field(1.25, ge=0, le=20)
    """How far PX4's AUTO.LAND may carry a vehicle from its land point while it descends (its estimate error and
    position loop; the safety filter does not act there), metres; default: the p95 over 80 landings on the
    emulator's PX4 response (20 Monte Carlo trials: p50 0.65 m, p95 1.19 m, worst 1.83 m). Vehicles whose land
    points are closer than ``min_separation_m + estimate_margin_m + 2 land_drift_m`` land one after the other."""
    takeoff_drift_m: Real = Field(1.25, ge=0, le=20)
    """How far PX4's take-off (AUTO.TAKEOFF, then its hold until the formation starts; the station steers neither)
    may carry a vehicle from its home, metres: PX4 holds its *estimated* position with a P loop (MPC_XY_P) over a
    velocity loop that flies the EKF's velocity, so the EKF's slowly varying velocity error (0.15-0.29 m/s RMS in
    SITL) moves the truth by that error over MPC_XY_P plus the position error. Default: the p99 over 200 take-offs
    on the emulator's PX4 response (``python bench/takeoff_drift.py --seeds 50``: p50 0.50 m, p95 1.03 m, p99
    1.22 m, worst 1.37 m). Vehicles take off only from homes ``min_separation_m + 2 takeoff_drift_m`` apart."""
    obstacle_margin_m: Real = Field(1.0, ge=0, le=100)
    """Extra clearance the leaders' planned path keeps outside every collision radius, metres."""
    min_altitude_m: Real = Field(2.0, ge=0, le=MAX_ALTITUDE_M)
    """Lowest formation altitude (above the mission's ``altitude_reference``), metres."""
    max_altitude_m: Real = Field(50.0, gt=0, le=MAX_ALTITUDE_M)
    """Highest formation altitude (above the mission's ``altitude_reference``), metres."""
    stale_after_s: Real = Field(1.0, gt=0, le=10)
    """Telemetry older than this marks a vehicle stale, seconds; telemetry frozen this long in the air (position
    and velocity unchanged beyond PX4's hover noise while it keeps arriving) marks it lost."""
    lost_after_s: Real = Field(3.0, gt=0, le=60)
    """Telemetry older than this marks a vehicle lost, seconds."""
    low_battery_pct: Real = Field(20.0, ge=0, le=100)
    """Battery level that triggers the low-battery failsafe, percent."""
    transition_s: Real = Field(5.0, ge=0, le=MAX_DURATION_S)
    """Default duration of a formation change (shape, spacing or heading), seconds."""
    settle_error_m: Real = Field(0.5, gt=0, le=50)
    """A goto or a formation change starts only once every vehicle is this close to its slot, metres."""
    settle_timeout_s: Real = Field(20.0, gt=0, le=600)
    """Longest wait for the formation to settle before a step starts anyway (with an event), seconds."""
    no_operator_after_s: Real = Field(60.0, gt=0, le=3600)
    """Under ``serve`` (and the TUI, its client): how long airborne vehicles hold with no operator attached (the
    last client quit, crashed or lost its terminal) before they all land or return, seconds."""
    no_operator_action: Literal["land", "rtl"] = "land"
    """What airborne vehicles do after ``no_operator_after_s`` without an operator: land where they are, or RTL."""
    land_after_failure_s: Real | None = Field(60.0, ge=0, le=3600)
    """After a mission that failed or was aborted, ``fly`` holds every vehicle in the air, then lands them after
    this many seconds (null: they hold until an operator acts, e.g. ``groundstation land MISSION``), seconds."""


class ObstacleSpec(StrictModel):
    """A vertical cylinder, placed by (north_m, east_m) or by (lat_deg, lon_deg); not both."""

    north_m: Real | None = Field(None, ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)
    """Centre, metres north of the origin."""
    east_m: Real | None = Field(None, ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)
    """Centre, metres east of the origin."""
    lat_deg: Real | None = Field(None, ge=-90, le=90)
    """Centre latitude, degrees (converted around the mission origin)."""
    lon_deg: Real | None = Field(None, ge=-180, le=180)
    """Centre longitude, degrees."""
    collision_radius_m: Real = Field(gt=0, le=MAX_DISTANCE_M)
    """Radius no vehicle may enter, metres (the paper's r_m)."""
    influence_radius_m: Real = Field(gt=0, le=MAX_DISTANCE_M)
    """Radius within which the obstacle repels, metres (the paper's R_m); larger than the collision radius."""

    @model_validator(mode="after")
    def _one_placement(self) -> ObstacleSpec:
        local = self.north_m is not None and self.east_m is not None
        geo = self.lat_deg is not None and self.lon_deg is not None
        partial = [self.north_m, self.east_m, self.lat_deg, self.lon_deg].count(None) not in (2,)
        if local == geo or partial:
            raise PydanticCustomError(
                "obstacle_placement", "give the centre once", {"expected": "north_m + east_m, or lat_deg + lon_deg"}
            )
        if self.influence_radius_m <= self.collision_radius_m:
            raise PydanticCustomError(
                "obstacle_radii",
                "influence_radius_m ({r}) must exceed collision_radius_m ({c})",
                {"r": self.influence_radius_m, "c": self.collision_radius_m, "expected": "influence > collision"},
            )
        return self


class Geofence(StrictModel):
    """Horizontal fence around the origin: a polygon or a circle (altitude bounds are in ``limits``)."""

    polygon_ned_m: list[PointNE] | None = Field(None, min_length=3, max_length=MAX_POINTS)
    """Vertices (north_m, east_m) of a simple polygon, in order."""
    circle_radius_m: Real | None = Field(None, gt=0, le=MAX_DISTANCE_M)
    """Radius of a circle centred on the origin, metres."""

    @model_validator(mode="after")
    def _one_kind(self) -> Geofence:
        if (self.polygon_ned_m is None) == (self.circle_radius_m is None):
            raise PydanticCustomError("geofence_kind", "give one fence", {"expected": "polygon_ned_m or circle_radius_m"})
        return self


class Signing(StrictModel):
    """MAVLink 2 message signing on every link: the station signs what it sends and refuses unsigned frames; the
    vehicles must hold the same key. Give exactly one of ``key`` and ``key_file``; the key is never logged."""

    key: SecretStr | None = None
    """The 32-byte key as 64 hexadecimal digits (prefer ``key_file``: a mission file is easily shared)."""
    key_file: str | None = None
    """A file holding the key as 64 hexadecimal digits (a path relative to the working directory)."""

    @model_validator(mode="after")
    def _one_valid_key(self) -> Signing:
        if (self.key is None) == (self.key_file is None):
            raise PydanticCustomError("signing", "give exactly one of key and key_file")
        self.key_bytes()
        return self

    def key_bytes(self) -> bytes:
        """The 32-byte key (read from ``key_file`` each time); PydanticCustomError saying what is wrong."""
        if self.key_file is not None:
            try:
                text = Path(self.key_file).read_text(encoding="ascii", errors="replace")
            except OSError as exc:
                raise PydanticCustomError(
                    "signing", "cannot read key_file {path}: {reason}", {"path": self.key_file, "reason": exc.strerror}
                ) from None
            where = f"key_file {self.key_file}"
        else:
            assert self.key is not None
            text, where = self.key.get_secret_value(), "key"
        try:
            key = bytes.fromhex(text.strip())
        except ValueError:
            key = b""
        if len(key) != 32:  # the message never contains the key itself
            raise PydanticCustomError("signing", "{where}: expected 64 hexadecimal digits", {"where": where})
        return key


class SimSetup(StrictModel):
    """What ``--sim`` gives the emulator (sim_stub)."""

    home: GeoPoint | None = None
    """Home of the first vehicle; default: the mission origin, else PX4 SITL's default home."""
    start_offsets_ne_m: list[PointNE] | None = Field(None, max_length=MAX_VEHICLES)
    """Start of each vehicle relative to ``home`` (north_m, east_m), one per fleet entry; default: a row."""
    start_spacing_m: Real = Field(6.0, gt=0, le=1000)
    """Spacing of the default row of start positions (eastwards), metres (6: the default square and triangle
    assemble from it at the default minimum separation plus estimate margin)."""


class Simulation(StrictModel):
    """Settings of the offline (pure numpy) simulation, ``groundstation simulate``."""

    dt_s: Real = Field(0.05, gt=0, le=1)
    """Integration step, seconds."""
    duration_s: Real | None = Field(None, gt=0, le=MAX_DURATION_S)
    """Simulated time, seconds; default: the mission's reference duration plus ``settle_s``."""
    settle_s: Real = Field(30.0, ge=0, le=MAX_DURATION_S)
    """Time simulated after the reference ends, when ``duration_s`` is not given, seconds."""
    mass_kg: Real = Field(1.0, gt=0, le=100)
    """Mass of each vehicle m_i, kg: the control force is divided by it (Eq. 13)."""
    initial_positions_ne_m: list[PointNE] | None = Field(None, max_length=MAX_VEHICLES)
    """Start of each vehicle (north_m, east_m), one per fleet entry; default: its slot at mission time 0."""
    target_tolerance_m: Real = Field(1.0, gt=0, le=1000)
    """A vehicle has reached the target once within this distance of its final slot, metres."""


class TakeoffStep(StrictModel):
    """Arm, take off and climb to the formation altitude."""

    kind: Literal["takeoff"] = Field("takeoff", exclude=True)
    """Step kind (set from the step's key)."""
    altitude_m: Real | None = Field(None, gt=0, le=MAX_ALTITUDE_M)
    """Climb to this altitude (above the mission's ``altitude_reference``), metres; default: its ``altitude_m``."""


class FormationStep(StrictModel):
    """Change the formation's shape, spacing or heading, blending the slots smoothly over ``transition_s``."""

    kind: Literal["formation"] = Field("formation", exclude=True)
    """Step kind (set from the step's key)."""
    shape: Shape
    """``square``, ``triangle`` or ``line``."""
    spacing_m: Real | None = Field(None, gt=0, le=1000)
    """Nominal spacing, metres; default: the mission's ``spacing_m``."""
    heading_deg: Real | None = Field(None, ge=-360, le=360)
    """Formation heading, degrees clockwise from north; turns the shorter way; default: unchanged (0 at start)."""
    transition_s: Real | None = Field(None, ge=0, le=MAX_DURATION_S)
    """Duration of the blend, seconds; default: ``limits.transition_s``."""
    wait: bool = True
    """Wait for the blend to finish before the next step; false = the next step starts at once."""


class GotoStep(StrictModel):
    """Move the formation centre along straight legs through the waypoints, starting where it is."""

    kind: Literal["goto"] = Field("goto", exclude=True)
    """Step kind (set from the step's key)."""
    waypoints_ne_m: list[PointNE] = Field(min_length=1, max_length=MAX_POINTS)
    """Points (north_m, east_m) the formation centre passes through, in order."""
    speed_mps: Real = Field(gt=0, le=100)
    """Speed of the formation centre along the path, m/s."""
    corner_radius_m: Real = Field(0.0, ge=0, le=MAX_DISTANCE_M)
    """Round each corner between two legs with an arc of this radius, metres (0 = sharp corners)."""
    face_path: bool = False
    """Turn the formation with the path, keeping its attitude relative to the direction of travel."""


class HoldStep(StrictModel):
    """Keep the formation where it is."""

    kind: Literal["hold"] = Field("hold", exclude=True)
    """Step kind (set from the step's key)."""
    duration_s: Real = Field(ge=0, le=MAX_DURATION_S)
    """How long, seconds."""


class LandStep(StrictModel):
    """Land every vehicle where it is."""

    kind: Literal["land"] = Field("land", exclude=True)
    """Step kind (set from the step's key)."""


class RtlStep(StrictModel):
    """Return to the launch point and land: the formation flies back over where its vehicles took off and lands
    there in waves (PX4's own RTL, every vehicle straight to its home at one altitude, only if the formation is not
    flying)."""

    kind: Literal["rtl"] = Field("rtl", exclude=True)
    """Step kind (set from the step's key)."""


STEP_MODELS: dict[str, type[StrictModel]] = {
    "takeoff": TakeoffStep,
    "formation": FormationStep,
    "goto": GotoStep,
    "hold": HoldStep,
    "land": LandStep,
    "rtl": RtlStep,
}
_SCALAR_FIELD = {"takeoff": "altitude_m", "formation": "shape", "hold": "duration_s"}
_STEP_NAMES = "one of: " + ", ".join(STEP_MODELS)


def _normalise_step(raw: Any) -> Any:
    """``"land"`` / ``{hold: 5}`` / ``{goto: {...}}`` -> a mapping with ``kind`` for the tagged union."""
    if isinstance(raw, str):
        kind, body = raw, None
    elif isinstance(raw, dict) and len(raw) == 1:
        ((kind, body),) = raw.items()
    else:
        raise PydanticCustomError(
            "step_form", "a step is a name or a mapping with exactly one key", {"expected": _STEP_NAMES}
        )
    if kind not in STEP_MODELS:
        raise PydanticCustomError("unknown_step", "unknown step '{kind}'", {"kind": kind, "expected": _STEP_NAMES})
    if body is None:
        body = {}
    elif not isinstance(body, dict):
        if kind not in _SCALAR_FIELD:
            model = STEP_MODELS[kind]
            if len(model.model_fields) == 1:  # only ``kind``
                raise PydanticCustomError("step_value", "{kind} takes no value", {"kind": kind,
                                                                                   "expected": f"just '{kind}'"})
            raise PydanticCustomError("step_value", "{kind} takes a mapping of options",
                                      {"kind": kind, "expected": allowed_keys(model)})
        body = {_SCALAR_FIELD[kind]: body}
    return {"kind": kind, **body}


Step = Annotated[
    Union[tuple(Annotated[model, Tag(kind)] for kind, model in STEP_MODELS.items())],  # noqa: UP007
    Discriminator(lambda v: v.get("kind") if isinstance(v, dict) else getattr(v, "kind", None)),
    BeforeValidator(_normalise_step),
]
"""One mission step: TakeoffStep | FormationStep | GotoStep | HoldStep | LandStep | RtlStep."""


class Mission(StrictModel):
    """A whole mission file."""

    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS, pattern=r"^[A-Za-z0-9][A-Za-z0-9 ._-]*$")
    """Short name, shown in the TUI and the logs."""
    description: str = Field("", max_length=2000)
    """Free text for the operator (printable text and line breaks)."""
    offline_only: bool = False
    """The mission is beyond what PX4 flies (e.g. the paper's 45 m/s at a 250-m scale): ``simulate`` (without
    ``--vehicles``) flies it, ``check`` skips the flight checks (PX4's speed, the vehicle's acceleration, the
    emulator's start layout) and says so, ``fly``, ``tui`` and ``simulate --vehicles`` refuse it."""
    origin: GeoPoint | None = None
    """Shared origin of the common NED frame; default: the first vehicle's home."""
    altitude_m: Real = Field(10.0, gt=0, le=MAX_ALTITUDE_M)
    """Formation flight altitude, metres, up positive, above ``altitude_reference``."""
    altitude_reference: Literal["home", "origin"] = "home"
    """What every altitude of the mission (``altitude_m``, take-off altitudes, ``limits`` min/max altitude) is
    measured from: ``home``, each vehicle's own home (the ground it took off from, as PX4 flies its take-off, hold
    and return: the safe default on uneven ground and with GPS altitudes that scatter by metres), or ``origin``,
    the shared origin of the common frame (one flat formation; a vehicle on higher ground flies lower above it)."""
    spacing_m: Real = Field(5.0, gt=0, le=1000)
    """Nominal formation spacing, metres."""
    rate_hz: Real = Field(20.0, ge=5, le=50)
    """Control loop rate, Hz (5 to 50)."""
    start_center_ne_m: PointNE = (0.0, 0.0)
    """Formation centre (north_m, east_m) when the mission starts; the first goto leg starts here."""
    fleet: list[Vehicle] = Field(min_length=1, max_length=MAX_VEHICLES)
    """The vehicles, in formation slot order; at least three leaders that span the plane."""
    gains: Gains = Gains()
    """Control gains."""
    vehicle: VehicleResponse = VehicleResponse()
    """How the vehicles respond to velocity setpoints (default: PX4 SIH)."""
    limits: Limits = Limits()
    """Safety limits."""
    obstacles: list[ObstacleSpec] = Field([], max_length=MAX_OBSTACLES)
    """Vertical cylinders to avoid."""
    geofence: Geofence | None = None
    """Horizontal fence the whole planned path must stay inside; default: none."""
    signing: Signing | None = None
    """MAVLink 2 signing of every link (``key_file`` or ``key``); default: unsigned links."""
    sim: SimSetup = SimSetup()
    """Emulator set-up used by ``--sim``."""
    simulation: Simulation = Simulation()
    """Offline simulation settings."""
    steps: list[Step] = Field(min_length=1, max_length=MAX_STEPS)
    """What to do, in order."""

    @field_validator("description")
    @classmethod
    def _printable(cls, text: str) -> str:
        if not all(c.isprintable() or c in "\n\t" for c in text):
            raise PydanticCustomError("printable", "contains control characters", {"expected": "printable text"})
        return text

    @property
    def leader_indices(self) -> tuple[int, ...]:
        """Slots (0-based fleet indices) of the leaders."""
        return tuple(i for i, v in enumerate(self.fleet) if v.role is Role.LEADER)
