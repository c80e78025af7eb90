"""GaitEffortEnv (services/rl_agent/gait_env.py) against the gymnasium environment contract.

The checks of ``test_difficulty_env.py``, for the gait effort task built by
``services/offline/gait_effort.py`` (the simulated Lokomat and the study's heart-rate
model), on a short session; then gymnasium's own ``check_env`` through the same thin adapter.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from services.offline.gait_effort import make_gait_effort_env, walker_population
from services.rl_agent.gait_env import (
    ACTIONS,
    GAIT_OBSERVATION_NAMES,
    GaitEffortEnv,
    GaitEnvSettings,
)
from services.rl_agent.spaces import Box, Discrete

SHORT = GaitEnvSettings(n_decisions=3, decision_s=10.0)
WALKERS = walker_population(2, 4242)


def make_env(settings: GaitEnvSettings = SHORT) -> GaitEffortEnv:
    return make_gait_effort_env(WALKERS, settings)


def rollout(env: GaitEffortEnv, seed: int, actions: list[int]) -> list[tuple[object, ...]]:
    obs, _ = env.reset(seed=seed)
    out: list[tuple[object, ...]] = [(obs.tobytes(),)]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs.tobytes(), reward, terminated, truncated, info["applied"], info["hr_bpm"]))
    return out


def test_spaces_are_set_in_init() -> None:
    env = make_env()
    assert isinstance(env.observation_space, Box)
    assert env.observation_space.shape == (len(GAIT_OBSERVATION_NAMES),)
    assert env.observation_space.dtype == np.float32
    assert isinstance(env.action_space, Discrete) and env.action_space.n == len(ACTIONS)
    rng = np.random.default_rng(0)
    for _ in range(10):
        assert env.observation_space.contains(env.observation_space.sample(rng))


def test_reset_and_step_contract() -> None:
    """reset → (obs in space, dict); each step → the five-tuple; truncated at the end; then
    step refuses until reset."""
    env = make_env()
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert isinstance(info, dict) and "latent_effort" in info and "band" in info
    lo, hi = env.reward_range
    flags = []
    for a in (4, 1, 0):
        obs, reward, terminated, truncated, info = env.step(a)
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and math.isfinite(reward) and lo <= reward <= hi
        assert type(terminated) is bool and type(truncated) is bool
        flags.append((terminated, truncated))
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.raises(RuntimeError):
        env.step(0)


def test_step_before_reset_raises() -> None:
    with pytest.raises(RuntimeError):
        make_env().step(0)


def test_same_seed_same_episode_other_seed_differs() -> None:
    actions = [4, 1, 0]
    a = rollout(make_env(), 11, actions)
    assert a == rollout(make_env(), 11, actions)
    assert a != rollout(make_env(), 12, actions)


@pytest.mark.parametrize("action", [5, -1, 1.0, True, "1", None, np.array([1])])
def test_invalid_action_raises(action: object) -> None:
    env = make_env()
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)  # type: ignore[arg-type]


def test_actions_go_through_the_robot_within_bounds() -> None:
    """guidance− lowers the guidance setpoint by one step, never below 0; a start far from
    the warm-up's 0.7 is reached in several commands (the robot's ±0.2 step limit)."""
    env = make_env(GaitEnvSettings(n_decisions=3, decision_s=10.0, shield=False,
                                   guidance_step=0.2))  # fmt: skip
    _, info = env.reset(seed=0, options={"walker": 0, "guidance": 0.3})
    assert info["guidance"] == pytest.approx(0.3)
    g = [env.step(1)[4]["guidance"] for _ in range(3)]
    assert g == pytest.approx([0.1, 0.0, 0.0])
    env.reset(seed=0, options={"walker": 0})
    assert env.step(np.int64(4))[4]["speed_kmh"] == pytest.approx(1.8)


def test_reset_options_are_checked() -> None:
    env = make_env()
    with pytest.raises(ValueError):
        env.reset(options={"level": 2})
    with pytest.raises(ValueError):
        env.reset(options={"walker": 7})


class _GymAdapter(gymnasium.Env):  # type: ignore[type-arg]
    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, env: GaitEffortEnv) -> None:
        self.env = env
        space = env.observation_space
        self.observation_space = gymnasium.spaces.Box(space.low, space.high, dtype=space.dtype)
        self.action_space = gymnasium.spaces.Discrete(env.action_space.n)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        result = self.env.reset(seed=seed, options=options)
        self._np_random = self.env.np_random
        return result

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.env.step(action)


def test_gymnasium_env_checker_passes() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(_GymAdapter(make_env()), skip_render_check=True)
    assert [str(w.message) for w in caught] == []
