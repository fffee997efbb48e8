# Broken on purpose (the emulator starts two vehicles 0.5 m apart). expect-field: sim.start_offsets_ne_m
# expect-says: start 0.50 m apart
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
sim:
  start_offsets_ne_m: [[0, 0], [0, 5], [-5, 0], [-5, 0.5]]  # <-- here
steps: [takeoff, {formation: square}, land]
