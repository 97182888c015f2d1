# Three streams merging onto one trunk.
name: fan_in
goal_offset_km: 0.667
corridors:
  - {id: L, entry: [-1.5, 1.5], exit: [-0.1, 0.1]}
  - {id: M, entry: [0.0, 2.0], exit: [0.0, 0.15]}
  - {id: R, entry: [1.5, 1.5], exit: [0.1, 0.1]}
  - {id: T, entry: [0.0, -0.2], exit: [0.0, -2.5]}
routes:
  - [L, T]
  - [M, T]
  - [R, T]
