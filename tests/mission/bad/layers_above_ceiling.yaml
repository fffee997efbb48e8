# Broken on purpose (four vehicles 2 m apart take off in four layers, the top one above the ceiling).
# expect-field: sim.start_offsets_ne_m
# expect-says: take off in 4 layers
name: bad-example
altitude_m: 5
limits: {max_altitude_m: 10}
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
sim:
  start_offsets_ne_m: [[0, 0], [0, 2], [2, 0], [2, 2]]  # <-- here
steps: [takeoff, {formation: square}, land]
