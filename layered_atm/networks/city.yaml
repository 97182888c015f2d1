# A city-scale lattice sized for 10,000 aircraft (layered_atm.city): 12 x 12 streets 5 km
# apart, 8 one-way lanes each (4 each way, 0.25 km apart), a junction with merges, splits
# and crossings wherever two streets cross; 2,496 corridors, 192 entry points, every lane
# straight through and turning once at each crossing street (2,496 routes). With queue
# spawn 10,000 aircraft queue about 52 deep (62 km) behind the 192 entry points.
name: city
generator:
  kind: lattice
  rows: 12
  cols: 12
  lanes: 8
  lane_spacing_km: 0.25
  width_km: 0.2
  block_km: 5.0
  gap_km: 0.5
  edge_km: 3.0
  turns: true
