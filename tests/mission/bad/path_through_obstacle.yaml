# Broken on purpose (path through obstacle). expect-field: steps[2].goto.waypoints_ne_m
# expect-says: collision radius
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
obstacles:
  - {north_m: 12, east_m: 2, collision_radius_m: 2, influence_radius_m: 5}
steps:
  - takeoff
  - formation: square
  - goto:
      waypoints_ne_m: [[20, 0]]  # <-- here
      speed_mps: 3
  - land
