# Broken on purpose (start offsets for the emulator). expect-field: sim.start_offsets_ne_m
# expect-says: one (north_m, east_m) per fleet entry
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
sim:
  start_offsets_ne_m: [[0, 0], [0, 4], [0, 8]]  # <-- here
steps:
  - takeoff
  - formation: square
  - land
