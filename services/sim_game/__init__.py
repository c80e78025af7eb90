"""The simulated ball-catching game: a real WebSocket client of the scenario bridge, or
(``mode = "scripted"``) a game that plays its own protocol without one."""
