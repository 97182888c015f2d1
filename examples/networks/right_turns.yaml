# One route with two 90-degree turns through 0.42 km junction gaps.
name: right_turns
goal_offset_km: 0.667
corridors:
  - {id: A, entry: [0.0, 0.0], exit: [2.0, 0.0]}
  - {id: B, entry: [2.3, 0.3], exit: [2.3, 2.3]}
  - {id: C, entry: [2.0, 2.6], exit: [0.0, 2.6]}
routes:
  - [A, B, C]
