# Zhang et al., Mathematics 2024, 12, 954, Section 6.1.1 (Figs. 8-10): six UAVs, leaders 1-3, three obstacles.
#
# Axes: the paper's (x, y) are (east, north): its formation advances along +y, so north_m = y, east_m = x, and
# every plot (east across, north up) looks like the paper's figures. Table 2 starts and Table 3 obstacles below are
# the paper's numbers with the two coordinates swapped accordingly.
#
# Choices where the paper is silent:
# - Leader path: straight north along east = 230 m, which keeps the leaders > 300 m from every obstacle while the
#   outer followers (4 on the left, 6 on the right of the triangle's base) pass through the influence bands
#   (Table 3 radii, collision radius r_i = 200 m from Table 4); then the line at t = 176 s, and from t = 230 s a
#   180-degree left turn (arc radius 2400 m, the line facing its path, vehicle 6 on the inside and vehicle 4 on the
#   outside), then straight south to the target.
# - dt = 0.01 s, mass 1 kg (the control is an acceleration), a_max 30 m/s^2, vehicle-vehicle safety net from 50 m.
# - The simulation stops when the formation centre reaches the target (settle_s: 0): with the paper's follower
#   minimum speed of 8 m/s, followers cannot hover once the leaders stop.
name: paper-6uav
description: "Zhang et al. 2024, Section 6.1.1: six UAVs, triangle -> line -> 180-degree turn, three obstacles"
altitude_m: 10
spacing_m: 250
rate_hz: 20
start_center_ne_m: [-700, 230]        # about the middle of the Table 2 starts: formed by t = 60 s
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543", role: follower}
  - {system_id: 5, connection: "udpin://127.0.0.1:14544", role: follower}
  - {system_id: 6, connection: "udpin://127.0.0.1:14545", role: follower}
gains: {kp: 0.5, kv: 2.0, beta1: 30, zeta1: 0.05}           # Table 4
limits:
  max_speed_mps: 62          # Table 4: follower v_max (leaders share it so that they can catch up with their slots)
  min_speed_mps: 8           # Table 4: follower v_min
  max_accel_mps2: 30
  min_separation_m: 50
  separation_influence_m: 150
  obstacle_margin_m: 50
  transition_s: 20
obstacles:                                                  # Table 3, (x, y) -> (east_m, north_m)
  - {north_m: 2000, east_m: 700, collision_radius_m: 200, influence_radius_m: 300}
  - {north_m: 3600, east_m: -250, collision_radius_m: 200, influence_radius_m: 250}
  - {north_m: 5200, east_m: 650, collision_radius_m: 200, influence_radius_m: 250}
simulation:
  dt_s: 0.01
  mass_kg: 1.0
  settle_s: 0
  target_tolerance_m: 10
  initial_positions_ne_m:                                   # Table 2, (x, y) -> (north_m, east_m) = (y, x)
    - [0, 200]
    - [-200, -900]
    - [-500, 200]
    - [-1500, -100]
    - [-1250, 800]
    - [-750, 1000]
steps:
  - takeoff
  - formation: triangle
  - goto: {waypoints_ne_m: [[7220, 230]], speed_mps: 45}          # 7920 m at 45 m/s: ends at t = 176 s
  - formation: {shape: line, transition_s: 20, wait: false}
  - goto: {waypoints_ne_m: [[9650, 230]], speed_mps: 45}          # 2430 m: ends at t = 230 s
  - goto:                                                          # the 180-degree turn, then to the target
      waypoints_ne_m: [[12050, 230], [12050, -4570], [7550, -4570]]
      speed_mps: 45
      corner_radius_m: 2400
      face_path: true
  - land
