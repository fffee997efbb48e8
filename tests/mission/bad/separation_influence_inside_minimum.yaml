# Broken on purpose (separation influence inside the minimum). expect-field: limits.separation_influence_m
# expect-says: separation_influence_m > min_separation_m
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
limits:
  min_separation_m: 4
  separation_influence_m: 3  # <-- here
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
