# Broken on purpose (one port, two spellings: vehicles sharing a radio give the same connection).
# expect-field: fleet[3].connection
# expect-says: the same connection for vehicles sharing a port
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://0.0.0.0:14542"}  # <-- here
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
