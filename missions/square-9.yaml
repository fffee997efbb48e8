# Nine quadcopters in a 3 x 3 square (5 m apart) fly 15 m north and back, then land: the formation tests' case
# of a larger fleet (issue 9 case 1: a follower held in the middle of the square is an obstacle to the others).
# About 40 s.
name: square-9
description: 3 x 3 square, 9 vehicles, 5 m spacing, 15 m north and back
altitude_m: 5
spacing_m: 5
rate_hz: 20
start_center_ne_m: [-5, 5]
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
  - {system_id: 5, connection: "udpin://127.0.0.1:14544"}
  - {system_id: 6, connection: "udpin://127.0.0.1:14545"}
  - {system_id: 7, connection: "udpin://127.0.0.1:14546"}
  - {system_id: 8, connection: "udpin://127.0.0.1:14547"}
  - {system_id: 9, connection: "udpin://127.0.0.1:14548"}
gains: {kp: 2.0, kv: 3.0, leader_kp: 1.5, leader_kv: 2.5, rotation_rule: clockwise}
limits:
  max_speed_mps: 4
  max_accel_mps2: 3
  min_separation_m: 1.5
  separation_influence_m: 3
sim:
  # the square's slots: corners first (1-4), then 5 north middle, 6 west middle, 7 centre, 8 east middle,
  # 9 south middle
  start_offsets_ne_m: [[0, 0], [0, 10], [-10, 0], [-10, 10], [0, 5], [-5, 0], [-5, 5], [-5, 10], [-10, 5]]
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[10, 5], [-5, 5]], speed_mps: 2}
  - hold: 2
  - land
