# Broken on purpose (obstacle radii). expect-field: obstacles[0]
# expect-says: influence > collision
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
obstacles:
  - {north_m: 50, east_m: 50, collision_radius_m: 5, influence_radius_m: 3}  # <-- here
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
