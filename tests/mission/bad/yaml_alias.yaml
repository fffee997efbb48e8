# Broken on purpose (a YAML alias: no alias bombs). expect-field: -
# expect-says: aliases (*name) are not allowed
name: bad-example
limits: &same {max_speed_mps: 4}
simulation: *same  # <-- here
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps: [takeoff, {formation: square}, land]
