"""The recommended agents for :class:`~services.rl_agent.env.DifficultyEnv`.

:func:`make_difficulty_agent` builds a Sarsa(λ) agent (replacing traces,
ε-greedy) over a tile coding of the environment's observation
(:data:`~services.rl_agent.env.OBSERVATION_NAMES`: ``perf``, ``scl_err_us``,
``difficulty``, ``time``, ``answer``) on its box (:data:`TILE_LOW` ..
:data:`TILE_HIGH`), 8 tilings. What to tile finely depends on what the reward asks
for, so there are three presets (``task``); the tiles are given per dimension in
that order:

``"preference"`` (the default before ``"band"``: reward on the subject's answer and, half as
much, on the performance rescaled to the subject's own target; ``calibrate``,
``answer_weight = 1``, ``perf_weight = 0.5``)
    tiles ``(4, 1, 1, 1, 3)``: a quarter of the (rescaled) performance range and
    each answer; difficulty, SCL error and time coarse. With the performance
    rescaled to each subject's target, one feedback law serves every subject, so
    the levels are *not* memorised (they differ from person to person, and a
    population prior that memorised them was the worst choice for an impaired
    subject). ``initial_q = -2``, ``gamma = 0.5``: the answer after the next
    interval says at once whether the move was right. Chosen in
    ``DifficultyEnv`` with the evaluate-loop protocol (six 2-min intervals, start
    level 4, 200 pre-training sessions on 20 other subjects of the population,
    30 test subjects per population, in band from the third interval on): 0.87
    and 0.89 for two pre-training seeds (``services/rl_agent/README.md`` gives
    the alternatives, measured on a 4-D prototype of this observation: 0.75-0.86
    for ``gamma = 0.3``, 0.75-0.78 with ``perf_weight = 1``, 0.43-0.52 for the
    ``"performance"`` preset on the rescaled performance, 0.84 for a hand-written
    threshold law on it).
``"performance"`` (reward on performance only, ``scl_weight = 0``)
    tiles ``(3, 1, 9, 1, 1)``: a third of the performance range, one level of a
    1..10 game; SCL error and time are tiled coarsely (one tile: the 8 offset
    tilings still split them in two, so they can matter a little without
    splitting what is learnt). The difficulty is kept fine so that the agent
    memorises *which levels* suit this subject, which averages out the noisy
    per-interval performance (7–11 balls an interval). ``initial_q = -5``, about
    the return of a mediocre level (r ≈ -1, γ = 0.8): with an optimistic 0 the
    greedy policy kept walking into never-visited levels.
``"scl"`` (reward on the SCL reference, ``perf_weight = 0``)
    tiles ``(1, 8, 1, 1, 1)``: 1 µS of SCL error; the rest coarse. A reference that
    changes makes the level→value map change, so the agent learns a feedback law
    on the error alone. ``initial_q = 0`` (optimistic): here the pessimistic value
    left large errors, seldom visited, without a learnt response.

Common settings (:data:`DEFAULTS`), tuned on the low/mid/high-skill subjects and
the SCL-reference steps of ``tests/unit/test_rl_env.py``:

- ``gamma`` 0.8: an action shows in the next interval's reward; a horizon of a
  few decisions covers a climb of several levels (0.9 learnt slower, 0.6 was
  less reliable);
- ``lam`` 0.8, replacing traces: credit reaches the few decisions of a climb;
- ``alpha`` 0.03 per active feature (about a quarter of the error per update
  over the 8 tilings): the reward is noisy (a handful of balls an interval), and
  0.1 let the last few intervals decide, so the greedy policy dithered between
  neighbouring levels (the high-skill subject fell to 0.4-0.6 in the band on some
  seeds; 0.03: at least 0.82 over 10 seeds);
- ``epsilon`` 0.1.

Budget that works (seeded tests): 600 decisions (30 sessions of 20) for the
performance band, 900 (20 sessions of 45) for the SCL reference.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from services.rl_agent.agent import AgentSettings, LambdaAgent
from services.rl_agent.tiles import TileCoder

__all__ = [
    "BAND_TILE_HIGH",
    "BAND_TILE_LOW",
    "DEFAULTS",
    "ONLINE_LEARNING",
    "PRESETS",
    "TASKS",
    "TASK_REWARDS",
    "TILE_HIGH",
    "TILE_LOW",
    "Task",
    "make_difficulty_agent",
]

Task = Literal["band", "preference", "performance", "scl"]
TASKS: tuple[str, ...] = ("band", "preference", "performance", "scl")

N_TILINGS = 8
TABLE_SIZE = 8192
#: The tile coder's box over (perf, scl_err_us, difficulty, time, answer): the observation
#: box of :class:`~services.rl_agent.env.EnvSettings` with its default ``scl_clip_us``.
TILE_LOW = np.array([0.0, -4.0, 0.0, 0.0, 0.0])
TILE_HIGH = np.array([1.0, 4.0, 1.0, 1.0, 1.0])
#: The band task's box over (band_level, band_sd, p_in_band, time, answer): its
#: observation box (:data:`~services.rl_agent.env.BAND_OBSERVATION_NAMES`).
BAND_TILE_LOW = np.zeros(5)
BAND_TILE_HIGH = np.ones(5)

#: The agent settings common to both presets.
DEFAULTS: dict[str, Any] = {
    "algorithm": "sarsa",
    "trace": "replacing",
    "lam": 0.8,
    "alpha": 0.03,
    "gamma": 0.8,
    "policy": "egreedy",
    "epsilon": 0.1,
}

#: Per task: tiles per dimension of (perf, scl_err_us, difficulty, time, answer),
#: ``initial_q`` and any other setting that differs from :data:`DEFAULTS`.
PRESETS: dict[str, dict[str, Any]] = {
    "band": {"tiles_per_dim": (6, 2, 2, 1, 3), "initial_q": 0.0, "gamma": 0.5},
    "preference": {"tiles_per_dim": (4, 1, 1, 1, 3), "initial_q": -2.0, "gamma": 0.5},
    "performance": {"tiles_per_dim": (3, 1, 9, 1, 1), "initial_q": -5.0},
    "scl": {"tiles_per_dim": (1, 8, 1, 1, 1), "initial_q": 0.0},
}

#: Whether a task's agent keeps learning online, within a session, by default. ``band``
#: does not: what differs between people is in its band estimate, not in its policy over
#: that estimate, and six online Sarsa updates with ε-greedy exploration cost it on the
#: family's training models (binary answers, starts 2/4/6, 45 sessions each; prior of
#: 1000 sessions): 90.6 → 90.6 % (subacute), 90.0 → 69.4 % (chronic), 89.4 → 89.4 %
#: (healthy) of periods 3-6 in band, frozen → learning.
#: ``effort`` (the gait task, ``effort_task.py``) does not either, by default: its policy comes
#: from offline training (``mimics rl-train --task effort``), used greedily.
ONLINE_LEARNING: dict[str, bool] = {
    "band": False, "preference": True, "performance": True, "scl": True, "effort": False,
}  # fmt: skip

#: The reward settings each task is meant for (``EnvSettings``/``RlSettings`` fields).
#: Task "scl" needs an explicit ``scl_weight`` (its scale is the user's; RlSettings refuses 0).
#: ``feedback`` and ``max_step`` are the task's own (not overridable in RlSettings).
TASK_REWARDS: dict[str, dict[str, Any]] = {
    "band": {
        "perf_weight": 0.0,
        "scl_weight": 0.0,
        "answer_weight": 0.0,
        "calibrate": False,
        "feedback": "band",
        "max_step": 2,
        "verdicts": True,
    },
    "preference": {"perf_weight": 0.5, "scl_weight": 0.0, "answer_weight": 1.0, "calibrate": True},
    "performance": {
        "perf_weight": 1.0,
        "scl_weight": 0.0,
        "answer_weight": 0.0,
        "calibrate": False,
    },
    "scl": {"perf_weight": 0.0, "scl_weight": 0.0, "answer_weight": 0.0, "calibrate": False},
}


def make_difficulty_agent(
    seed: int = 0,
    *,
    task: Task = "performance",
    tiles_per_dim: tuple[int, ...] | None = None,
    **overrides: Any,
) -> LambdaAgent:
    """A fresh Sarsa(λ) agent for :class:`~services.rl_agent.env.DifficultyEnv`.

    Parameters
    ----------
    seed : int
        Seeds the agent's exploration (and the tile coder's hashing, unused here:
        the tables are dense).
    task : {"band", "preference", "performance", "scl"}
        The preset (see the module docstring): keep the subject in the band their
        answers place (the agent's own band estimate), keep them optimally
        challenged by their answers and performance, keep performance in the band,
        or make the SCL follow a reference.
    tiles_per_dim : tuple of int, optional
        Replaces the preset's tiling.
    **overrides
        Any :class:`~services.rl_agent.agent.AgentSettings` field.

    Returns
    -------
    LambdaAgent
        Three actions (0 easier, 1 same, 2 harder).
    """
    try:
        preset = dict(PRESETS[task])
    except KeyError:
        raise ValueError(f"task must be one of {sorted(PRESETS)}, got {task!r}") from None
    preset_tiles = preset.pop("tiles_per_dim")
    tiles = preset_tiles if tiles_per_dim is None else tiles_per_dim
    low, high = (BAND_TILE_LOW, BAND_TILE_HIGH) if task == "band" else (TILE_LOW, TILE_HIGH)
    coder = TileCoder(low, high, tiles, n_tilings=N_TILINGS, table_size=TABLE_SIZE, seed=seed)
    settings = AgentSettings(**{**DEFAULTS, **preset, **overrides})
    return LambdaAgent(3, coder, settings, seed)
