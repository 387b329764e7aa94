"""Flights over MAVLink: where the grid lies on the map and the mission a plan becomes (`plan`),
and the online planner flying it slot by slot with the twin validating each slot (`fly`)."""
