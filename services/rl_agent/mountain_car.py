"""Mountain Car (Sutton & Barto, 2nd ed., Example 10.1 and Figure 12.10): the agent's check.

Pure numpy; our own dynamics (product code does not import gymnasium; the unit
tests compare with it step for step).

Definitions
-----------
Dynamics (``MountainCar``)
    State ``(x, v)``; actions ``a ∈ {0, 1, 2}`` (full reverse, zero, full forward
    throttle). ``v ← clip(v + ((a − 1)·0.001 + cos(3x)·(−0.0025)), −0.07, 0.07)``,
    ``x ← clip(x + v, −1.2, 0.6)``; at ``x = −1.2`` with ``v < 0``, ``v ← 0``. The
    episode ends when ``x ≥ 0.5`` (and ``v ≥ 0``, which then always holds). Reward
    −1 per step. Reset: ``x ~ U(−0.6, −0.4)``, ``v = 0``. The operations and their
    order are gymnasium's ``MountainCarEnv`` (upper clip 0.6, never reached
    without ending first), so the two agree bit for bit from the same state.
The run (``mountain_car_run``)
    Sarsa(λ), replacing traces, ``γ = 1``, ``ε = 0``, zero initial weights
    (optimism: the returns are negative), 8 tilings of 8×8 tiles over
    ``x ∈ [−1.2, 0.5]``, ``v ∈ [−0.07, 0.07]``, step size ``alpha_times_tilings/8``
    per feature. An episode longer than ``max_steps`` is cut (its length counts as
    ``max_steps``). Returns the steps of each episode. The book's Figure 12.10
    plots their mean over the first 50 episodes, averaged over 100 runs, against
    α for several λ. At α·8 = 1, seeds 0–9, this code gives 179 ± 4 (SD over runs)
    at λ = 0.9 and 234 ± 4 at λ = 0; driving gymnasium's ``MountainCarEnv`` instead
    (its own start states and float32 observations) 190 ± 10 and 237 ± 5; seeds
    10–39 give 190 ± 11 (ours) and 187 ± 10 (gymnasium) at λ = 0.9.
``env``
    Any object with ``reset() -> obs`` and ``step(action) -> (obs, reward, done)``
    (the tests pass gymnasium's environment); by default :class:`MountainCar`
    seeded with ``[seed, 1]``, a stream apart from the agent's (seeded ``seed``).
``mimics rl-bench mountain-car``
    ``--lam``, ``--alpha`` (α·8), ``--episodes`` (N), ``--seeds`` (runs, seeds
    ``--seed0 …``); prints the mean and SD over runs of each run's mean steps per
    episode over its N episodes (``--json``: one object, with the per-seed values).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from common.argparsing import RaisingParser
from services.rl_agent.agent import AgentSettings, LambdaAgent
from services.rl_agent.cli_args import add_rl_bench_arguments
from services.rl_agent.tiles import TileCoder

__all__ = [
    "MountainCar",
    "add_rl_bench_arguments",
    "mountain_car_agent",
    "mountain_car_run",
    "rl_bench_main",
]

MIN_POSITION, MAX_POSITION, GOAL_POSITION = -1.2, 0.6, 0.5
MAX_SPEED = 0.07
FORCE, GRAVITY = 0.001, 0.0025
N_TILINGS, TILES = 8, 8


class Episodic(Protocol):
    """An episodic environment as the run drives it."""

    def reset(self) -> Any: ...

    def step(self, action: int) -> tuple[Any, float, bool]: ...


class MountainCar:
    """The Mountain Car task; ``state`` is ``(x, v)`` as Python floats."""

    def __init__(self, seed: int | Sequence[int] = 0) -> None:
        self._rng = np.random.default_rng(seed)
        self.state = (0.0, 0.0)

    def reset(self) -> tuple[float, float]:
        self.state = (float(self._rng.uniform(-0.6, -0.4)), 0.0)
        return self.state

    def step(self, action: int) -> tuple[tuple[float, float], float, bool]:
        """``(state, −1, terminated)`` after one step of throttle ``action``."""
        if action not in (0, 1, 2):
            raise ValueError(f"action must be 0, 1 or 2, got {action!r}")
        x, v = self.state
        # one sum added to v, as gymnasium's `velocity += a + b` does: the same rounding
        v += (action - 1) * FORCE + math.cos(3 * x) * (-GRAVITY)
        v = min(max(v, -MAX_SPEED), MAX_SPEED)
        x += v
        x = min(max(x, MIN_POSITION), MAX_POSITION)
        if x == MIN_POSITION and v < 0:
            v = 0.0
        self.state = (x, v)
        return self.state, -1.0, x >= GOAL_POSITION and v >= 0.0


def mountain_car_agent(lam: float, alpha_times_tilings: float, seed: int) -> LambdaAgent:
    """The book's agent for Figure 12.10 (see the module docstring)."""
    coder = TileCoder(
        [MIN_POSITION, -MAX_SPEED], [GOAL_POSITION, MAX_SPEED], TILES, n_tilings=N_TILINGS
    )
    settings = AgentSettings(
        algorithm="sarsa",
        trace="replacing",
        lam=lam,
        alpha=alpha_times_tilings / N_TILINGS,
        gamma=1.0,
        policy="egreedy",
        epsilon=0.0,
        initial_q=0.0,
    )
    return LambdaAgent(3, coder, settings, seed=seed)


def mountain_car_run(
    lam: float,
    alpha_times_tilings: float,
    episodes: int,
    seed: int,
    *,
    max_steps: int = 10_000,
    env: Episodic | None = None,
) -> list[int]:
    """Steps of each of ``episodes`` episodes of Sarsa(λ) on Mountain Car (``env``: ours)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    agent = mountain_car_agent(lam, alpha_times_tilings, seed)
    if env is None:
        env = MountainCar([seed, 1])  # its own stream, apart from the agent's tie-breaking
    lengths = []
    for _ in range(episodes):
        action: int | None = agent.start(env.reset())
        n = 0
        while n < max_steps:
            obs, reward, done = env.step(action)  # type: ignore[arg-type]
            n += 1
            action = agent.step(reward, obs, done)
            if done:
                break
        lengths.append(n)
    return lengths


def rl_bench_main(argv: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``mimics rl-bench mountain-car``: mean ± SD over runs of the mean steps per episode.

    ``argv`` is the option list (default ``sys.argv[1:]``) or a parsed namespace (from
    :func:`add_rl_bench_arguments`). Progress goes to stderr, one line per run. Returns 0;
    bad arguments raise ValueError with a one-line message.
    """
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        parser = add_rl_bench_arguments(RaisingParser(prog="mimics rl-bench"))
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if not 0.0 <= args.lam <= 1.0:
        raise ValueError(f"--lam must be in [0, 1], got {args.lam}")
    if not (math.isfinite(args.alpha) and args.alpha > 0):
        raise ValueError(f"--alpha must be positive, got {args.alpha}")
    per_seed: list[float] = []
    total_steps = 0
    t0 = time.perf_counter()
    seeds = range(args.seed0, args.seed0 + args.seeds)
    for i, seed in enumerate(seeds):
        lengths = mountain_car_run(
            args.lam, args.alpha, args.episodes, seed, max_steps=args.max_steps
        )
        per_seed.append(float(np.mean(lengths)))
        total_steps += sum(lengths)
        print(
            f"rl-bench: run {i + 1}/{args.seeds} (seed {seed}): {per_seed[-1]:.1f} steps/episode",
            file=sys.stderr,
            flush=True,
        )
    elapsed = time.perf_counter() - t0
    values = np.asarray(per_seed)
    mean = float(values.mean())
    sd = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    result = {
        "problem": args.problem,
        "lam": args.lam,
        "alpha_times_tilings": args.alpha,
        "episodes": args.episodes,
        "seeds": list(seeds),
        "mean_steps": mean,
        "sd_steps": sd,
        "se_steps": sd / math.sqrt(len(values)),
        "per_seed_mean_steps": per_seed,
        "total_steps": total_steps,
        "seconds": elapsed,
        "steps_per_second": total_steps / elapsed if elapsed > 0 else None,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"Mountain Car, Sarsa(λ={args.lam:g}), α·8 = {args.alpha:g}: "
            f"{mean:.1f} ± {sd:.1f} (SD over {len(values)} runs; SE {result['se_steps']:.1f}) "
            f"steps/episode over the first {args.episodes} episodes "
            f"[{total_steps} steps, {total_steps / elapsed:,.0f} steps/s]"
        )
    return 0
