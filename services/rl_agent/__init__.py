"""RL agent: Sarsa(λ) and Q(λ) with eligibility traces that steer the game's difficulty.

Modules: ``tiles.py`` (tile coding with hashing), ``agent.py`` (Sarsa(λ), Watkins's
Q(λ), traces, ε-greedy/softmax, persistence), ``mountain_car.py`` (the book's check),
``env.py`` (the virtual subject playing the ball game as a difficulty environment) with
its ``spaces.py``, ``calibration.py`` (the subject's own performance target),
``policies.py`` (the tuned presets and task rewards), ``decider.py`` (one period's
move, for the service and ``evaluate-loop``), ``pretrain.py`` (``mimics rl-train``),
``settings.py`` (the service's settings, without the shell), ``service.py`` (the
remote shell).
"""
