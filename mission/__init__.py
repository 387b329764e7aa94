"""The MAVLink ground side: grid cells on the map, mission items and files, the mission protocol,
and vehicle control over one link. Knows nothing of learning; imports nothing from `planner`.

`geo` (cells <-> lat/lon), `items` (mission commands, records, `build_mission`), `wpl` (QGC WPL 110
files), `channel` (what the protocol runs over), `protocol` (upload, download, clear), `control`
(`GroundLink`: heartbeat, telemetry, commands), `relay` (a lossy UDP relay for trying links).
"""
