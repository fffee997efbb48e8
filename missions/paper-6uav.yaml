# Zhang et al., Mathematics 2024, 12, 954, Section 6.1.1 (Figs. 8-10): six UAVs, leaders 1-3, three obstacles.
#
# Axes: the paper's (x, y) are (east, north): its formation advances along +y, so north_m = y, east_m = x, and
# every plot (east across, north up) looks like the paper's figures. Table 2 starts and Table 3 obstacles below are
# the paper's numbers with the two coordinates swapped accordingly.
#
# Choices where the paper is silent:
# - Leader path: north from east = 175 m with a gentle slalom (arcs of radius 2000 m) to east = 225 m past obstacle
#   2 and back to 175 m past obstacle 3, which keeps the leaders > 300 m from every obstacle while the outer
#   followers (4 on the left, 6 on the right of the triangle's base) pass through the influence bands (Table 3
#   radii, collision radius r_i = 200 m from Table 4), each with room to give way without squeezing its neighbour
#   (the base is 500 m wide, the gap between the collision circles of obstacles 2 and 3 is 500 m: on a straight
#   path the APF pushes vehicle 4 or 6 below 200 m from vehicle 5). Then the line from t = 178 s (the reference
#   starts from rest, so 2.25 s later than the paper's 176 s) and from t = 232 s a 180-degree right turn (arc
#   radius 2400 m, the line facing its path, vehicle 6 on the inside and vehicle 4 on the outside, as in the
#   paper's Figure 9 description), then straight south to the target (7550, 4975).
# - The line keeps the triangle's left-right order (vehicles 4, 2, 1, 5, 3, 6 from left to right; distances from
#   vehicle 1: 250, 500, 500, 250, 1000 m): the triangle-to-line blend keeps every two slots >= 216.5 m apart.
# - dt = 0.01 s, mass 1 kg (the control is an acceleration), a_max 30 m/s^2, vehicle-vehicle safety net from 50 m.
# - The simulation stops when the formation centre passes the target at 45 m/s (duration_s): with the paper's
#   follower minimum speed of 8 m/s, followers cannot hover once the leaders stop. The last leg goes on 101.25 m
#   beyond the target, the distance the reference needs to brake from 45 m/s (0.75 v^2 / a with a = 15 m/s^2,
#   half of max_accel_mps2), so the centre is still at full speed there.
name: paper-6uav
description: "Zhang et al. 2024, Section 6.1.1: six UAVs, triangle -> line -> 180-degree turn, three obstacles"
offline_only: true              # the paper's scenario, beyond what PX4 flies: simulate only (fly refuses it)
altitude_m: 10
spacing_m: 250
rate_hz: 20
start_center_ne_m: [-700, 175]        # about the middle of the Table 2 starts: formed by t = 60 s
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
  duration_s: 446.52        # the centre passes the target (7550, 4975) at 45 m/s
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
  - goto:                                                          # 7920 m from rest at 45 m/s: ends at t = 178 s
      waypoints_ne_m: [[2300, 175], [3300, 225], [3900, 225], [4900, 175], [7220, 175]]
      speed_mps: 45
      corner_radius_m: 2000
  - formation: {shape: line, transition_s: 20, wait: false}
  - goto: {waypoints_ne_m: [[9650, 175]], speed_mps: 45}          # 2430 m without stopping: ends at t = 232 s
  - goto:                                                          # on without stopping: the turn, the target
      waypoints_ne_m: [[12050, 175], [12050, 4975], [7448.75, 4975]]
      speed_mps: 45
      corner_radius_m: 2400
      face_path: true
  - land
