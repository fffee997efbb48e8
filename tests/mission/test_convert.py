"""A mission's settings as core objects: obstacles placed by lat/lon, control parameters, geofence."""

from __future__ import annotations

import pytest

from groundstation.core import ROTATION_RULES, ControlParams
from groundstation.errors import MissionErrors
from groundstation.mission.convert import control_params, geofence, obstacles_ne
from groundstation.mission.loader import parse_mission

MISSION = """
name: convert
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
gains: {kp: 0.7, zeta1: 0.1, rotation_rule: counterclockwise}
limits: {max_speed_mps: 4, min_separation_m: 1.5, max_altitude_m: 30}
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
obstacles:
  - {north_m: -30, east_m: 5, collision_radius_m: 2, influence_radius_m: 6}
  - {lat_deg: 47.398642, lon_deg: 8.545594, collision_radius_m: 3, influence_radius_m: 8}
geofence: {circle_radius_m: 200}
steps: [takeoff, {formation: square}, land]
"""


def test_lat_lon_obstacles_land_in_the_common_frame_around_the_origin() -> None:
    obstacles = obstacles_ne(parse_mission(MISSION))
    assert obstacles.centers_ne_m[0] == pytest.approx([-30.0, 5.0])
    assert obstacles.centers_ne_m[1] == pytest.approx([100.1, 0.0], abs=0.2)  # 0.0009 deg of latitude north
    assert list(obstacles.collision_radius_m) == [2.0, 3.0]


def test_control_params_carry_the_gains_limits_and_overrides() -> None:
    mission = parse_mission(MISSION)
    params = control_params(mission, mass_kg=2.0, zeta1=0.0)
    assert (params.kp, params.zeta1, params.rotation_rule, params.mass_kg) == (0.7, 0.0, "counterclockwise", 2.0)
    assert (params.v_max_mps, params.separation_min_m, params.separation_influence_m) == (4.0, 1.5, 4.5)


def test_geofence_has_the_altitude_limits() -> None:
    fence = geofence(parse_mission(MISSION))
    assert fence is not None and fence.radius_m == 200.0 and fence.max_alt_m == 30.0
    assert fence.min_alt_m == 2.0  # the default limits.min_altitude_m


def test_a_mission_without_rotation_rule_loads_checks_and_builds_the_core_default() -> None:
    text = MISSION.replace(", rotation_rule: counterclockwise", "")
    assert "rotation_rule" not in text
    mission = parse_mission(text)  # validates and runs the semantic checks
    assert mission.gains.rotation_rule == ControlParams().rotation_rule == "clockwise"
    assert control_params(mission).rotation_rule == "clockwise"


def test_rotation_rule_accepts_exactly_the_core_rules() -> None:
    for rule in ROTATION_RULES:
        assert control_params(parse_mission(MISSION.replace("counterclockwise", rule))).rotation_rule == rule
    with pytest.raises(MissionErrors, match="rotation_rule"):
        parse_mission(MISSION.replace("counterclockwise", "combined"))
