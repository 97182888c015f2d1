# Split and merge (paper Fig. 5, Table V): split into two branches that merge again.
name: split_merge
goal_offset_km: 0.667
corridors:
  - {id: T0, entry: [0.000, 2.083], exit: [0.000, 1.083], width_km: 0.3}
  - {id: T1, entry: [-0.042, 0.928], exit: [-0.542, 0.062], width_km: 0.3}
  - {id: T2, entry: [0.042, 0.928], exit: [0.542, 0.062], width_km: 0.3}
  - {id: T3, entry: [-0.510, -0.015], exit: [-0.031, -1.170], width_km: 0.3}
  - {id: T4, entry: [0.510, -0.015], exit: [0.031, -1.170], width_km: 0.3}
  - {id: T5, entry: [0.000, -1.253], exit: [0.000, -2.253], width_km: 0.3}
routes:
  - [T0, T1, T3, T5]
  - [T0, T2, T4, T5]
