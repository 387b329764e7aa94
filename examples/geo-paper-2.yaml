# paper-2 on the map: the grid's origin ~0.9 km from ArduPilot SITL's home (CMAC), turned 30 degrees,
# the two sensors given by their GPS positions. `planner fly examples/geo-paper-2.yaml --twin`
# ferries from home to the start cell first; `planner plan ... --out FILE.plan` opens in QGroundControl.
name: geo-paper-2
grid_size: 11
cell_size_m: 100
height_m: 100
start: [0, 5]
final: [10, 5]
tau: 16
geo:
  origin: [-35.3605, 149.1680]   # the centre of cell (0, 0)
  altitude_m: 584
  heading_deg: 30                # +y points 30 degrees east of true north
nodes:
  - position: [-35.3536978, 149.1754230]  # snaps to cell [2, 10]
    battery_quanta: 5
  - position: [-35.3562578, 149.1811009]  # snaps to cell [8, 10]
    battery_quanta: 5
