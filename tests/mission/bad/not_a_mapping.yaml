# Broken on purpose (not a mapping). expect-field: -
# expect-says: a mission is a mapping
- takeoff  # <-- here
- land
