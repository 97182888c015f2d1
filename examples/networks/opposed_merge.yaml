# Two streams meeting almost head-on (150 deg) at one junction, onto one trunk.
name: opposed_merge
corridors:
  - {id: A, entry: [-2.5, 0.7], exit: [-0.2, 0.1]}
  - {id: B, entry: [2.5, 0.7], exit: [0.2, 0.1]}
  - {id: T, entry: [0.0, -0.2], exit: [0.0, -3.0]}
routes:
  - [A, T]
  - [B, T]
