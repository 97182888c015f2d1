# Route R2 enters at B, a corridor that route R1 flies through (loads with a warning).
name: feeder
corridors:
  - {id: A, entry: [0.0, 0.0], exit: [1.0, 0.0]}
  - {id: B, entry: [4.0, 1.0], exit: [6.0, 1.0]}
  - {id: C, entry: [10.0, 0.0], exit: [25.0, 0.0], width_km: 0.1}
routes:
  - [A, B, C]
  - [B, C]
