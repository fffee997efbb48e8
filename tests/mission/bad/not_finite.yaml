# Broken on purpose (NaN). expect-field: altitude_m
# expect-says: a finite number
name: bad-example
altitude_m: .nan  # <-- here
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps: [takeoff, {formation: square}, land]
