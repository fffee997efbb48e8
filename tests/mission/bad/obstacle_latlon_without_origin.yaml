# Broken on purpose (obstacle latlon without origin). expect-field: obstacles[0].lat_deg
# expect-says: origin:
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
obstacles:
  - {lat_deg: 47.4, lon_deg: 8.5, collision_radius_m: 2, influence_radius_m: 5}  # <-- here
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
