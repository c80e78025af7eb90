"""The effort task's agent, training and evaluation (on :class:`~.gait_env.GaitEffortEnv`).

The learner is the project's Sarsa(λ) (:class:`~services.rl_agent.agent.LambdaAgent`, replacing
traces, ε-greedy) over a tile coding (:class:`~services.rl_agent.tiles.TileCoder`, 8 tilings)
of the environment's observation (:data:`~.gait_env.GAIT_OBSERVATION_NAMES`); five actions
(:data:`~.gait_env.ACTIONS`). No new RL algorithm: only the preset (:data:`EFFORT_PRESET`).
:func:`agent_task_kind` tells an effort agent's file from a difficulty agent's by its shape, so
the service refuses the wrong one (``mimics rl-train --task effort`` writes the former:
``services/offline/gait_effort.py: effort_train_main``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.rl_agent.agent import AgentSettings, LambdaAgent
from services.rl_agent.gait_env import ACTIONS, GAIT_OBSERVATION_NAMES, GaitEffortEnv
from services.rl_agent.tiles import TileCoder

__all__ = [
    "EFFORT_MODEL",
    "EFFORT_PRESET",
    "EFFORT_TILES",
    "agent_task_kind",
    "check_agent_task",
    "make_effort_agent",
    "run_session",
    "train_effort",
]

#: the packaged effort agent, the service's default (``mimics rl-train --task effort -o
#: services/rl_agent/models/effort.npz``: the defaults, 100 sessions on 30 chronic walkers,
#: seeds 1000-1029)
EFFORT_MODEL = Path(__file__).parent / "models" / "effort.npz"
#: tiles per observation dimension: effort, share, hr_in_band, headroom, speed, guidance, time
EFFORT_TILES: tuple[int, ...] = (4, 1, 2, 4, 4, 4, 1)
#: the agent settings (ours: see services/rl_agent/README.md, "Effort-driven RL")
EFFORT_PRESET: dict[str, Any] = {
    "algorithm": "sarsa",
    "trace": "replacing",
    "lam": 0.8,
    "alpha": 0.05,
    "gamma": 0.8,
    "policy": "egreedy",
    "epsilon": 0.1,
    "initial_q": 10.0,  # optimistic: above a session's returns (r ≈ 1-2, γ 0.8)
}


def make_effort_agent(seed: int = 0, **overrides: Any) -> LambdaAgent:
    """A fresh Sarsa(λ) agent for the effort task (``overrides``: AgentSettings fields)."""
    from services.rl_agent.gait_env import _OBS_HIGH, _OBS_LOW

    coder = TileCoder(_OBS_LOW, _OBS_HIGH, EFFORT_TILES, n_tilings=8, table_size=2**16, seed=seed)
    return LambdaAgent(len(ACTIONS), coder, AgentSettings(**{**EFFORT_PRESET, **overrides}), seed)


def agent_task_kind(agent: LambdaAgent) -> str:
    """``"effort"`` for an agent of the effort task (five actions over the seven
    :data:`~.gait_env.GAIT_OBSERVATION_NAMES`), else ``"difficulty"`` (three actions: easier,
    same, harder). Read from the agent's shape, so files saved before the effort task count."""
    n_dims = getattr(agent.features, "n_dims", None)
    if agent.n_actions == len(ACTIONS) and n_dims == len(GAIT_OBSERVATION_NAMES):
        return "effort"
    return "difficulty"


def check_agent_task(agent: LambdaAgent, task: str, path: str) -> None:
    """ValueError (one line, naming ``path``) when ``agent`` is not an agent of ``task``."""
    kind = agent_task_kind(agent)
    want = "effort" if task == "effort" else "difficulty"
    if kind == want:
        return
    if want == "effort":
        raise ValueError(
            f"{path} is a difficulty agent ({agent.n_actions} actions), not an effort agent: "
            "train one with `mimics rl-train --task effort`"
        )
    raise ValueError(
        f"{path} is an effort agent (gait speed and guidance), not a {task!r} difficulty agent"
    )


Policy = Callable[[np.ndarray, dict[str, Any]], int]


def run_session(
    env: GaitEffortEnv,
    seed: int,
    *,
    agent: LambdaAgent | None = None,
    learn: bool = False,
    policy: Policy | None = None,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One session; the agent (greedy unless ``learn``) or ``policy`` (default: hold).

    Returns the per-decision ``latent`` and ``measured`` effort, ``share``, ``in_band``
    (1 − the window's share of seconds outside the band), ``shielded``, ``guidance``,
    ``speed``, ``reward`` lists, and the walker's ``impairment``.
    """
    obs, info = env.reset(seed=seed, options=options)
    keys = ("latent", "measured", "share", "in_band", "shielded", "guidance", "speed", "reward")
    out: dict[str, Any] = {k: [] for k in keys}
    out["impairment"] = info["impairment"]
    if agent is not None:
        agent.learning = learn
        a = agent.start(obs) if learn else agent.act(obs, greedy=True)
    else:
        a = policy(obs, info) if policy is not None else 0
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(a)
        done = term or trunc
        for k, v in (("latent", info["latent_effort"]), ("measured", info["effort"]),
                     ("share", info["share"]), ("in_band", 1.0 - info["out_share"]),
                     ("shielded", float(info["shielded"])), ("guidance", info["guidance"]),
                     ("speed", info["speed_kmh"]), ("reward", r)):  # fmt: skip
            out[k].append(v)
        if agent is not None:
            if learn:
                nxt = agent.step(r, obs, done=done)
                a = 0 if nxt is None else nxt
            elif not done:
                a = agent.act(obs, greedy=True)
        elif not done:
            a = policy(obs, info) if policy is not None else 0
    return out


def train_effort(
    env: GaitEffortEnv, agent: LambdaAgent, seeds: Sequence[int],
    progress: Callable[[int, dict[str, Any]], None] | None = None,
) -> LambdaAgent:  # fmt: skip
    """Train ``agent`` for one session per seed (a walker of ``env``'s population each)."""
    for i, s in enumerate(seeds):
        res = run_session(env, int(s), agent=agent, learn=True)
        if progress is not None:
            progress(i, res)
    agent.learning = False
    return agent
