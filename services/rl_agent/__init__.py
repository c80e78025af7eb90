"""RL agent: Sarsa(λ) and Q(λ) with eligibility traces that steer the game's difficulty.

Modules: ``tiles.py`` (tile coding with hashing), ``agent.py`` (Sarsa(λ), Watkins's
Q(λ), traces, ε-greedy/softmax, persistence), ``mountain_car.py`` (the book's check),
``env.py`` (the virtual subject playing the ball game as a difficulty environment),
``service.py`` (the remote shell).
"""
