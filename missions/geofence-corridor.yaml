# A square of four vehicles flies up a 16 m wide fenced corridor past a pillar and lands at the far end.
# The station holds any vehicle that would cross the fence (polygon) or leave the 2-15 m altitude band.
name: geofence-corridor
description: square through a fenced corridor past a pillar, 4 vehicles
altitude_m: 5
spacing_m: 5
rate_hz: 20
start_center_ne_m: [-2.5, 2.5]
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
gains: {kp: 2.0, kv: 3.0, leader_kp: 1.5, leader_kv: 2.5, rotation_rule: clockwise}
limits:
  max_speed_mps: 4
  min_separation_m: 1.5
  separation_influence_m: 3
  min_altitude_m: 2
  max_altitude_m: 15
geofence:
  polygon_ned_m: [[-10, -5.5], [30, -5.5], [30, 10.5], [-10, 10.5]]
obstacles:
  - {north_m: 12, east_m: 7, collision_radius_m: 0.5, influence_radius_m: 2.5}
sim:
  start_offsets_ne_m: [[0, 0], [0, 5], [-5, 0], [-5, 5]]  # the square's slots around start_center_ne_m
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 2.5]], speed_mps: 3}
  - hold: 2
  - land
