# Broken on purpose (true is not a system id). expect-field: fleet[0].system_id
# expect-says: a whole number
name: bad-example
fleet:
  - {system_id: true, connection: "udpin://127.0.0.1:14540", role: leader}  # <-- here
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps: [takeoff, {formation: square}, land]
