"""DifficultyEnv (services/rl_agent/env.py) against the gymnasium environment contract.

Our environment has gymnasium's API without depending on it at runtime (its spaces are
:mod:`services.rl_agent.spaces`). The contract is checked by hand here, then by
gymnasium's own ``check_env`` (gymnasium is a test-only dependency) through a thin
adapter that only translates the spaces: the checker insists on ``gymnasium.Env`` and
``gymnasium.spaces``, everything else it calls is our code. Every check runs for the
compact feedback and for the band task's (its own observation, binary answers).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from common.sim import SubjectParams
from services.rl_agent.env import DifficultyEnv, EnvSettings
from services.rl_agent.spaces import Box, Discrete

#: a short session keeps every rollout in milliseconds
SHORT = EnvSettings(levels=(1, 7), n_decisions=4, answer_weight=1.0)
#: the band task with the study's binary question
BAND = EnvSettings(
    levels=(1, 7), n_decisions=4, feedback="band", max_step=2, answer_options=("harder", "easier")
)
#: the band task as the RL service runs it: the estimator's verdicts read too (simulated)
VERDICTS = EnvSettings(
    levels=(1, 7), n_decisions=4, feedback="band", max_step=2, answer_options=("harder", "easier"),
    verdicts=True,
)
PARAMS = SubjectParams.sample("healthy", seed=7, levels=(1, 7), subject="conformance")


@pytest.fixture(params=["compact", "band", "band+verdicts"])
def settings(request: pytest.FixtureRequest) -> EnvSettings:
    return {"compact": SHORT, "band": BAND, "band+verdicts": VERDICTS}[request.param]


def make_env(settings: EnvSettings = SHORT) -> DifficultyEnv:
    return DifficultyEnv(PARAMS, settings)


def rollout(env: DifficultyEnv, seed: int, actions: list[int]) -> list[tuple[object, ...]]:
    """Reset with ``seed``, play ``actions``; every observation, reward, flag and answer."""
    obs, _ = env.reset(seed=seed)
    out: list[tuple[object, ...]] = [(obs.tobytes(),)]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs.tobytes(), reward, terminated, truncated, info["answer"], info["placed"]))
    return out


def test_spaces_are_set_in_init_and_describe_obs_and_actions(settings: EnvSettings) -> None:
    """observation_space is a (5,) float32 Box and action_space Discrete(3), before reset."""
    env = make_env(settings)
    assert isinstance(env.observation_space, Box)
    assert env.observation_space.shape == (5,) and env.observation_space.dtype == np.float32
    assert isinstance(env.action_space, Discrete) and env.action_space.n == 3
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert env.action_space.contains(env.action_space.sample(rng))
        assert env.observation_space.contains(env.observation_space.sample(rng))
    assert not env.observation_space.contains(np.zeros(4, dtype=np.float32))
    assert not env.observation_space.contains(np.full(5, np.nan, dtype=np.float32))
    assert not env.observation_space.contains(env.observation_space.high + 1.0)


def test_reset_returns_obs_in_space_and_info(settings: EnvSettings) -> None:
    """reset(seed=) returns (obs, info): a float32 obs inside observation_space and a dict."""
    env = make_env(settings)
    result = env.reset(seed=0)
    assert isinstance(result, tuple) and len(result) == 2
    obs, info = result
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert isinstance(info, dict) and "latent" in info


def test_step_returns_the_five_tuple_with_obs_in_space(settings: EnvSettings) -> None:
    """Every step returns (obs in space, finite float reward in range, bool, bool, dict)."""
    env = make_env(settings)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    lo, hi = env.reward_range
    for _ in range(settings.n_decisions):
        result = env.step(env.action_space.sample(rng))
        assert len(result) == 5
        obs, reward, terminated, truncated, info = result
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and math.isfinite(reward) and lo <= reward <= hi
        assert type(terminated) is bool and type(truncated) is bool
        assert not terminated
        assert isinstance(info, dict)
        assert info["answer"] in settings.answer_options


def test_same_seed_gives_the_same_episode_another_seed_differs(settings: EnvSettings) -> None:
    """Same seed → identical observations, rewards and answers; another seed differs."""
    actions = [2, 2, 1, 0]
    a = rollout(make_env(settings), 123, actions)
    b = rollout(make_env(settings), 123, actions)
    c = rollout(make_env(settings), 124, actions)
    assert a == b
    assert a != c


def test_truncated_after_the_session_then_step_refuses_until_reset(settings: EnvSettings) -> None:
    """truncated turns True on the last decision; stepping on raises; reset starts anew.

    gymnasium leaves a step after the end undefined and asks for a reset: we refuse it.
    """
    env = make_env(settings)
    env.reset(seed=0)
    flags = [env.step(1)[2:4] for _ in range(settings.n_decisions)]
    assert flags == [(False, False)] * (settings.n_decisions - 1) + [(False, True)]
    with pytest.raises(RuntimeError):
        env.step(1)
    env.reset()
    assert env.step(1)[3] is False


def test_step_before_reset_raises(settings: EnvSettings) -> None:
    with pytest.raises(RuntimeError):
        make_env(settings).step(1)


@pytest.mark.parametrize("action", [3, -1, 1.0, True, "1", None, np.array([1])])
def test_invalid_action_raises_value_error(action: object, settings: EnvSettings) -> None:
    """Anything but the integers 0, 1, 2 is refused with ValueError."""
    env = make_env(settings)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)  # type: ignore[arg-type]


def test_numpy_integer_actions_are_accepted(settings: EnvSettings) -> None:
    """numpy integers (as agents and gymnasium's spaces produce) are valid actions."""
    env = make_env(settings)
    env.reset(seed=0, options={"start_level": 4})
    assert env.step(np.int64(2))[4]["difficulty"] == 5
    down = (3, 4) if settings.feedback == "band" else (4,)  # the estimate may size it to two
    assert env.step(np.array(0))[4]["difficulty"] in down


def test_reset_options_are_checked(settings: EnvSettings) -> None:
    env = make_env(settings)
    obs, _ = env.reset(seed=0, options={"start_level": 1})
    if settings.feedback == "band":  # the lowest level, three below a new person's band
        assert obs[0] == pytest.approx(0.0)
    else:
        assert obs[2] == 0.0  # the lowest level, normalised
    with pytest.raises(ValueError):
        env.reset(options={"speed": 2})
    with pytest.raises(ValueError):
        env.reset(options={"start_level": 0})


class _GymAdapter(gymnasium.Env):  # type: ignore[type-arg]
    """DifficultyEnv with gymnasium's spaces; reset, step and the generator are its own."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, env: DifficultyEnv) -> None:
        self.env = env
        space = env.observation_space
        self.observation_space = gymnasium.spaces.Box(space.low, space.high, dtype=space.dtype)
        self.action_space = gymnasium.spaces.Discrete(env.action_space.n)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        result = self.env.reset(seed=seed, options=options)
        # the checker inspects the generator the environment draws from: ours
        self._np_random = self.env.np_random
        return result

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.env.step(action)


def test_gymnasium_env_checker_passes(settings: EnvSettings) -> None:
    """gymnasium's check_env finds nothing to fault, warnings included."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(_GymAdapter(make_env(settings)), skip_render_check=True)
    assert [str(w.message) for w in caught] == []
