# Double merge (paper Fig. 4, Table IV): two sequential merges, 5 corridors.
name: double_merge
goal_offset_km: 0.667
corridors:
  - {id: T0, entry: [-2.314, 1.799], exit: [-0.944, 1.189]}
  - {id: T1, entry: [-0.617, 2.779], exit: [-0.774, 1.287]}
  - {id: T2, entry: [-0.708, 0.977], exit: [-0.083, -0.106]}
  - {id: T3, entry: [0.833, 1.193], exit: [0.083, -0.106]}
  - {id: T4, entry: [0.000, -0.417], exit: [0.000, -1.917]}
routes:
  - [T0, T2, T4]
  - [T1, T2, T4]
  - [T3, T4]
