# Two one-way corridors 0.3 km apart, flown in opposite directions.
name: parallel_opposite
goal_offset_km: 0.667
corridors:
  - {id: E, entry: [-2.0, 0.15], exit: [2.0, 0.15]}
  - {id: W, entry: [2.0, -0.15], exit: [-2.0, -0.15]}
routes:
  - [E]
  - [W]
