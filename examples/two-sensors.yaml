# A scenario of your own: two sensors in a 6 x 6 grid of 50 m cells. `planner solve examples/two-sensors.yaml`
name: two-sensors
grid_size: 6
cell_size_m: 50
height_m: 60
start: [0, 0]
final: [5, 0]
tau: 12
initial_aoi: 1
radio:
  packet_bits: 2.0e6
  bandwidth_hz: 1.0e6
  noise_dbm: -100
  beta0: 1.0e-6
  quantum_mj: 0.5
nodes:
  - cell: [1, 4]
    battery_quanta: 8
    aoi_max: 20
    weight: 0.7
  - cell: [4, 3]
    battery_quanta: 8
    aoi_max: 20
    weight: 0.3
