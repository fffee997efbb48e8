# Broken on purpose (lost before stale). expect-field: limits.lost_after_s
# expect-says: lost_after_s > stale_after_s
name: bad-example
fleet:
  - {system_id: 1, connection: "udpin://127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udpin://127.0.0.1:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
limits:
  stale_after_s: 2
  lost_after_s: 1  # <-- here
steps:
  - takeoff
  - formation: square
  - goto: {waypoints_ne_m: [[20, 0]], speed_mps: 3}
  - land
