# Broken on purpose (hold without duration). expect-field: steps[2].hold.duration_s
# expect-says: a number
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps:
  - takeoff
  - formation: square
  - hold: soon  # <-- here
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
