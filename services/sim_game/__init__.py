"""The simulated ball-catching game: a real WebSocket client of the scenario bridge."""
