# A user's own field: 15 x 15 cells of 80 m, 4 sensors, 60 slots (issue 11).
name: field-15x15
grid_size: 15
cell_size_m: 80.0
height_m: 100.0
start: [0, 7]
final: [14, 7]
tau: 60
nodes:
  - {cell: [3, 13], battery_quanta: 30}
  - {cell: [7, 2], battery_quanta: 30}
  - {cell: [11, 12], battery_quanta: 30}
  - {cell: [13, 1], battery_quanta: 30}
