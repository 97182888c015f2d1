# Single corridor (paper Table I, training network). The geometry below is nominal:
# with `randomized: true` the simulator draws length, orientation, spawn queue and
# initial headings/speeds per episode from EnvConfig.single.
name: single
randomized: true
goal_offset_km: 1.25
corridors:
  - {id: C0, entry: [0.0, 0.0], exit: [1.6, 0.0], width_km: 0.2}
routes:
  - [C0]
