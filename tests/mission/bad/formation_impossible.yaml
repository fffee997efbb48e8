# Broken on purpose (formation impossible). expect-field: steps[1].formation.shape
# expect-says: square number
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
  - {system_id: 5, connection: "udpin://127.0.0.1:14544"}
steps:
  - takeoff
  - formation: square  # <-- here
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
