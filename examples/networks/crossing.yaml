# Two routes whose corridors cross at right angles (no junction): crossing traffic.
name: crossing
goal_offset_km: 0.667
corridors:
  - {id: W, entry: [-2.0, 0.0], exit: [2.0, 0.0]}
  - {id: S, entry: [0.0, -2.0], exit: [0.0, 2.0]}
routes:
  - [W]
  - [S]
