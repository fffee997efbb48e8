# The README's main demo: four quadcopters take off, fly a square, switch to a triangle past an obstacle,
# then a line abreast, and land. Short on purpose (the tests fly it in real time): about 40 s.
name: demo
description: square -> triangle past an obstacle -> line, 4 vehicles, 5 m spacing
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
  max_accel_mps2: 3
  min_separation_m: 1.5
  transition_s: 6
  separation_influence_m: 3
obstacles:
  - {north_m: 12, east_m: 8, collision_radius_m: 1, influence_radius_m: 3}
sim:
  start_offsets_ne_m: [[0, 0], [0, 5], [-5, 0], [-5, 5]]  # the square's slots around start_center_ne_m
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[6, 2.5]], speed_mps: 2}
  - formation: {shape: triangle, heading_deg: 90}
  - goto: {waypoints_ne_m: [[20, 2.5]], speed_mps: 2}
  - formation: {shape: line, heading_deg: 0}
  - hold: 8
  - land
