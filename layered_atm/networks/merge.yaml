# Merge (paper Fig. 3, Table III): two entry corridors merge into one downstream corridor.
name: merge
goal_offset_km: 0.667
corridors:
  - {id: T0, entry: [-1.179, 1.179], exit: [-0.118, 0.118], width_km: 0.3}
  - {id: T1, entry: [1.179, 1.179], exit: [0.118, 0.118], width_km: 0.3}
  - {id: T2, entry: [0.000, -0.167], exit: [0.000, -2.167], width_km: 0.3}
routes:
  - [T0, T2]
  - [T1, T2]
