"""Scenario bridge: the only service that talks to the game (WebSocket, PROTOCOL.md).

Modules: ``session.py`` (the experiment protocol: rest, task periods, preference
questions, random moves in ``protocol`` mode), ``arbitration.py`` (the active
controller, level bounds, at most 2 levels per decision, the deadline hold),
``service.py`` (the shell: WebSocket server + zenoh). The frames of the game's wire
are :mod:`common.game_protocol` (the simulated game speaks them too).
"""
