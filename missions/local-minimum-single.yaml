# Zhang et al. 2024, Section 6.1.2 / Fig. 4a, 11: the APF local minimum in front of one obstacle.
#
# Three leaders hold a 20-m square; the follower (vehicle 4) starts 60 m south of its slot with an obstacle
# exactly on the straight line between them. Without the rotational force (`groundstation simulate --no-rotation`,
# or zeta1: 0) the leaders' pull and the obstacle's push cancel on that line and the follower stalls in front of
# the obstacle; with it (zeta1 = 0.05) the follower slides around the obstacle and reaches its slot.
# This trap is a saddle: it holds only while the follower is exactly on the line (here it is, to the last bit);
# local-minimum-double.yaml is the stable kind.
name: local-minimum-single
description: "Section 6.1.2: a follower trapped in front of an obstacle escapes with the rotational force"
offline_only: true              # the paper's scenario, beyond what PX4 flies: simulate only (fly refuses it)
altitude_m: 10
spacing_m: 20
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543", role: follower}
gains: {kp: 0.5, kv: 2.0, beta1: 30, zeta1: 0.05, rotation_rule: clockwise}
# max_accel_mps2 10: the follower's pull toward its slot (kp x stress 0.41 x ~40 m = ~8 m/s^2) is not clipped, so
# it keeps its damping; clipped at 3 m/s^2 the follower bounces back and forth in front of the trap instead.
limits: {max_speed_mps: 5, max_accel_mps2: 10, min_separation_m: 2}
obstacles:
  - {north_m: -40, east_m: 10, collision_radius_m: 5, influence_radius_m: 15}
simulation:
  dt_s: 0.02
  duration_s: 120
  target_tolerance_m: 0.5
  initial_positions_ne_m: [[10, -10], [10, 10], [-10, -10], [-70, 10]]   # follower 60 m south of its slot
steps:
  - takeoff
  - formation: square            # slots (10, -10), (10, 10), (-10, -10), (-10, 10) around the origin
  - hold: 120
  - land
