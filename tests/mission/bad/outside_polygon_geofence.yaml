# Broken on purpose (path leaves a polygon geofence). expect-field: steps[2].goto.waypoints_ne_m
# expect-says: inside the geofence
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
geofence: {polygon_ned_m: [[-10, -10], [-10, 10], [12, 10], [12, -10]]}
steps:
  - takeoff
  - formation: square
  - goto:
      waypoints_ne_m: [[20, 0]]  # <-- here
      speed_mps: 3
  - land
