# Four vehicles abreast (5 m apart) sweep two 12 m lanes of a field, lawnmower style, then land.
# The line keeps its heading: it slides sideways (along itself) between the lanes. About 30 s.
name: survey-line
description: line abreast, two survey lanes, 4 vehicles
altitude_m: 5
spacing_m: 5
rate_hz: 20
start_center_ne_m: [0, -7.5]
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
sim:
  start_offsets_ne_m: [[0, 0], [0, -15], [0, -5], [0, -10]]  # the line's slots around start_center_ne_m
steps:
  - takeoff
  - formation: line
  - goto: {waypoints_ne_m: [[12, -7.5], [12, 12.5], [0, 12.5]], speed_mps: 3, corner_radius_m: 5}
  - hold: 2
  - land
