# Broken on purpose (faster than PX4 flies). expect-field: limits.max_speed_mps
# expect-says: MPC_XY_VEL_MAX
name: bad-example
limits:
  max_speed_mps: 25  # <-- here
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps: [takeoff, {formation: square}, land]
