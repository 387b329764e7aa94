# A realistic field: 30 x 30 cells of 50 m (1.5 km a side), 8 sensors, 150 slots (issue 11).
name: field-30x30
grid_size: 30
cell_size_m: 50.0
height_m: 100.0
start: [0, 15]
final: [29, 15]
tau: 150
nodes:
  - {cell: [4, 26], battery_quanta: 40}
  - {cell: [6, 4], battery_quanta: 40}
  - {cell: [12, 18], battery_quanta: 40}
  - {cell: [15, 28], battery_quanta: 40}
  - {cell: [17, 8], battery_quanta: 40}
  - {cell: [22, 22], battery_quanta: 40}
  - {cell: [25, 3], battery_quanta: 40}
  - {cell: [28, 27], battery_quanta: 40}
