# One route of four short corridors (0.3-0.5 km) with 45-degree turns between them.
name: short_legs
goal_offset_km: 0.5
corridors:
  - {id: A, entry: [0.0, 0.0], exit: [0.4, 0.0]}
  - {id: B, entry: [0.6, 0.1], exit: [0.9, 0.4]}
  - {id: C, entry: [1.0, 0.6], exit: [1.0, 1.0]}
  - {id: D, entry: [0.9, 1.2], exit: [0.5, 1.5]}
routes:
  - [A, B, C, D]
