"""A mission's settings as core objects: control parameters, vehicle model and law gains, obstacles and geofence in
the common frame."""

from __future__ import annotations

import numpy as np

from groundstation.core import ControlParams, GeodeticOrigin, Geofence, Obstacles, geodetic_to_ned
from groundstation.core.vehicle_model import VehicleModel
from groundstation.core.velocity_law import VelocityGains, design_gains
from groundstation.errors import MissionError
from groundstation.mission.schema import Mission


def geodetic_origin(mission: Mission) -> GeodeticOrigin | None:
    """The mission's origin, or None when it is to be the first vehicle's home."""
    o = mission.origin
    return None if o is None else GeodeticOrigin(o.lat_deg, o.lon_deg, o.alt_m)


def control_params(mission: Mission, mass_kg: float = 1.0, **overrides: float | str | bool) -> ControlParams:
    """``core.ControlParams`` from the mission's gains and limits; ``overrides`` replace fields (e.g. zeta1=0)."""
    g, lim = mission.gains, mission.limits
    fields = {
        "kp": g.kp, "kv": g.kv, "leader_kp": g.leader_kp, "leader_kv": g.leader_kv, "beta1": g.beta1,
        "zeta1": g.zeta1, "eta1": g.eta1, "rotation_rule": g.rotation_rule, "mass_kg": mass_kg,
        "v_min_mps": lim.min_speed_mps, "v_max_mps": lim.max_speed_mps, "leader_speed_mps": lim.max_speed_mps,
        "a_max_mps2": lim.max_accel_mps2, "separation_enabled": g.separation_gain > 0,
        "separation_min_m": lim.min_separation_m,
        "separation_influence_m": lim.separation_influence_m,  # None: core's default multiple of the minimum
        "separation_gain": g.separation_gain,
    }
    return ControlParams(**{**fields, **overrides})


def obstacles_ne(mission: Mission, origin: GeodeticOrigin | None = None) -> Obstacles:
    """The obstacles in the common frame; lat/lon ones are placed around ``origin`` (default: the mission's)."""
    origin = origin or geodetic_origin(mission)
    centers = []
    for o in mission.obstacles:
        if o.north_m is not None and o.east_m is not None:
            centers.append((o.north_m, o.east_m))
        else:
            if origin is None:
                raise MissionError("an obstacle in lat/lon needs an origin", field="origin",
                                   expected="origin: {lat_deg, lon_deg, alt_m}")
            centers.append(tuple(geodetic_to_ned(o.lat_deg, o.lon_deg, origin.alt_m, origin)[:2]))
    return Obstacles(
        np.array(centers, dtype=float).reshape(-1, 2),
        np.array([o.collision_radius_m for o in mission.obstacles], dtype=float),
        np.array([o.influence_radius_m for o in mission.obstacles], dtype=float),
    )


def sim_start_ne_m(mission: Mission) -> np.ndarray:
    """Where ``--sim`` and the lockstep simulator start the vehicles, (n, 2) NE metres in the mission frame: the
    emulator puts vehicle i at the ``sim`` home plus its layout offset (``start_offsets_ne_m``, else a row east
    ``start_spacing_m`` apart); without a mission origin the frame's origin is vehicle 0's home."""
    sim = mission.sim
    offsets = np.array(sim.start_offsets_ne_m or [(0.0, i * sim.start_spacing_m) for i in range(len(mission.fleet))],
                       dtype=float).reshape(-1, 2)
    origin = geodetic_origin(mission)
    if origin is None:
        return offsets - offsets[0]
    home = sim.home or mission.origin
    assert home is not None
    return offsets + geodetic_to_ned(home.lat_deg, home.lon_deg, home.alt_m, origin)[:2]


def geofence(mission: Mission) -> Geofence | None:
    """The mission's geofence with the altitude limits, or None."""
    f = mission.geofence
    if f is None:
        return None
    lim = mission.limits
    polygon = None if f.polygon_ned_m is None else np.asarray(f.polygon_ned_m, dtype=float)
    return Geofence(polygon_ne_m=polygon, radius_m=f.circle_radius_m, min_alt_m=lim.min_altitude_m,
                    max_alt_m=lim.max_altitude_m)


def vehicle_model(mission: Mission) -> VehicleModel:
    """The station's model of the vehicles' velocity response, from the mission's ``vehicle:`` section (the
    model's latency is the round trip: command up, telemetry down)."""
    v = mission.vehicle
    return VehicleModel(vel_p_acc=v.vel_p_acc, vel_i_acc=v.vel_i_acc, vel_d_acc=v.vel_d_acc,
                        drag_per_s=v.drag_per_s, attitude_lag_s=v.attitude_lag_s, dead_time_s=v.dead_time_s,
                        max_accel_mps2=v.max_accel_mps2, latency_s=2 * v.latency_s)  # fmt: skip


def law_gains(mission: Mission, model: VehicleModel) -> VelocityGains:
    """The live law's gains for this model (whose response includes the dead time and the link round trip; the
    loop adds half a tick); the feed-forward previews the dead time and the uplink latency."""
    v = mission.vehicle
    return design_gains(
        model.frequency_response,
        vel_p_acc=v.vel_p_acc, vel_i_acc=v.vel_i_acc, vel_d_acc=v.vel_d_acc, drag_per_s=v.drag_per_s,
        preview_s=v.dead_time_s + v.latency_s, loop_delay_s=0.5 / mission.rate_hz, telemetry_delay_s=v.latency_s,
        phase_margin_deg=v.phase_margin_deg,
    )  # fmt: skip
