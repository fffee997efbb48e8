# Broken on purpose (leaders on a line: vehicles 1, 2 and 5 are the 9-square's top row). expect-field: steps[1].formation.shape
# expect-says: affinely span
name: bad-example
offline_only: true  # fleet order = slot order (no emulator layout to assign from)
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542"}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
  - {system_id: 5, connection: "udpin://127.0.0.1:14544", role: leader}
  - {system_id: 6, connection: "udpin://127.0.0.1:14545"}
  - {system_id: 7, connection: "udpin://127.0.0.1:14546"}
  - {system_id: 8, connection: "udpin://127.0.0.1:14547"}
  - {system_id: 9, connection: "udpin://127.0.0.1:14548"}
steps:
  - takeoff
  - formation: square  # <-- here
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
