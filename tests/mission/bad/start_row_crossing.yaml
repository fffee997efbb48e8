# Broken on purpose (a line assembled from the emulator's default start row: two paths cross).
# expect-field: steps[1].formation
# expect-says: on the way from their start positions to the first formation
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps:
  - takeoff
  - formation: line  # <-- here
  - land
