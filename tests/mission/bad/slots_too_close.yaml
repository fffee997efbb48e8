# Broken on purpose (a change to 1-m spacing with 2 m minimum separation). expect-field: steps[2].formation
# expect-says: limits.min_separation_m
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
sim:
  start_offsets_ne_m: [[2.5, -2.5], [2.5, 2.5], [-2.5, -2.5], [-2.5, 2.5]]
steps:
  - takeoff
  - formation: square
  - formation: {shape: square, spacing_m: 1}  # <-- here
  - land
