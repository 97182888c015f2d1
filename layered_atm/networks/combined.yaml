# Combined network (paper Fig. 6, Tables VI-VII): 18 corridors, entries A=T0, B=T4, C=T6,
# exits L=T16, R=T17, routes R1-R8. Aircraft i takes route i mod 8 by default.
name: combined
goal_offset_km: 0.667
corridors:
  - {id: T0, entry: [-3.500, 6.000], exit: [-3.239, 4.696], width_km: 0.3}
  - {id: T1, entry: [-3.267, 4.311], exit: [-3.733, 2.989], width_km: 0.3}
  - {id: T2, entry: [-3.617, 2.719], exit: [-2.183, 2.081], width_km: 0.3}
  - {id: T3, entry: [-1.804, 1.961], exit: [-1.196, 1.839], width_km: 0.3}
  - {id: T4, entry: [-0.500, 4.500], exit: [-0.964, 1.997], width_km: 0.3}
  - {id: T5, entry: [-0.849, 1.669], exit: [0.349, 0.631], width_km: 0.3}
  - {id: T6, entry: [2.200, 5.000], exit: [1.811, 3.971], width_km: 0.3}
  - {id: T7, entry: [1.758, 3.585], exit: [1.828, 2.788], width_km: 0.3}
  - {id: T8, entry: [1.596, 3.646], exit: [1.016, 3.094], width_km: 0.3}
  - {id: T9, entry: [1.701, 2.451], exit: [1.121, 1.899], width_km: 0.3}
  - {id: T10, entry: [0.889, 2.757], exit: [0.959, 1.960], width_km: 0.3}
  - {id: T11, entry: [0.906, 1.574], exit: [0.571, 0.687], width_km: 0.3}
  - {id: T12, entry: [0.406, 0.324], exit: [-0.206, -0.824], width_km: 0.3}
  - {id: T13, entry: [-0.300, -1.200], exit: [-0.300, -2.300], width_km: 0.3}
  - {id: T14, entry: [-0.454, -2.628], exit: [-1.346, -3.372], width_km: 0.3}
  - {id: T15, entry: [-0.141, -2.622], exit: [0.841, -3.378], width_km: 0.3}
  - {id: T16, entry: [-1.500, -3.700], exit: [-1.500, -4.500], width_km: 0.3}
  - {id: T17, entry: [1.000, -3.700], exit: [1.000, -4.500], width_km: 0.3}
routes:
  - {name: R1, corridors: [T0, T1, T2, T3, T5, T12, T13, T14, T16]}
  - {name: R2, corridors: [T0, T1, T2, T3, T5, T12, T13, T15, T17]}
  - {name: R3, corridors: [T4, T5, T12, T13, T14, T16]}
  - {name: R4, corridors: [T4, T5, T12, T13, T15, T17]}
  - {name: R5, corridors: [T6, T7, T9, T11, T12, T13, T14, T16]}
  - {name: R6, corridors: [T6, T7, T9, T11, T12, T13, T15, T17]}
  - {name: R7, corridors: [T6, T8, T10, T11, T12, T13, T14, T16]}
  - {name: R8, corridors: [T6, T8, T10, T11, T12, T13, T15, T17]}
