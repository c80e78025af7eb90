"""The simulated games: the ball-catching game (its own virtual player) and the gait game
(played by the gait robot's walker), real WebSocket clients of the scenario bridge, or
(``mode = "scripted"``, balls only) a game that plays its own protocol without one."""
