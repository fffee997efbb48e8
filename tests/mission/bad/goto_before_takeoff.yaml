# Broken on purpose (goto before takeoff). expect-field: steps[1].goto
# expect-says: a takeoff step before it
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps:
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}  # <-- here
  - land
