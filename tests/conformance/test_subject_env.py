"""SubjectEnv against the gymnasium environment contract (without gymnasium installed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import SubjectLatent
from common.sim import Box, Discrete, SubjectEnv, SubjectParams

SHORT = {"n_periods": 4, "period_s": 20.0, "dt": 0.2}


def rollout(env: SubjectEnv, seed: int, actions: list[int]) -> list[tuple[object, ...]]:
    """Reset with ``seed``, play ``actions``, return every (obs, reward, flags, answer)."""
    obs, info = env.reset(seed=seed)
    out: list[tuple[object, ...]] = [(obs.tobytes(), info["params"])]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs.tobytes(), reward, terminated, truncated, info["answer"]))
    return out


def test_spaces_are_set_in_init_and_describe_obs_and_actions() -> None:
    """observation_space is a (7,) float32 Box and action_space Discrete(3), before reset."""
    env = SubjectEnv(levels=(2, 8))
    assert isinstance(env.observation_space, Box)
    assert env.observation_space.shape == (7,)
    assert env.observation_space.low[5] == 2 and env.observation_space.high[5] == 8
    assert isinstance(env.action_space, Discrete) and env.action_space.n == 3
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert env.action_space.contains(env.action_space.sample(rng))
        assert env.observation_space.contains(env.observation_space.sample(rng))
    assert not env.observation_space.contains(np.zeros(6, dtype=np.float32))
    assert not env.observation_space.contains(np.full(7, np.nan, dtype=np.float32))


def test_reset_returns_obs_in_space_and_info() -> None:
    """reset() returns (obs, info) with a float32 obs inside observation_space."""
    env = SubjectEnv(**SHORT)
    obs, info = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert obs[5] == env.levels[0]
    assert isinstance(info, dict)
    assert isinstance(info["params"], SubjectParams)
    assert isinstance(info["latent"], SubjectLatent)


def test_step_returns_the_five_tuple_with_obs_in_space() -> None:
    """Every step returns (obs in space, float reward, bool, bool, dict) over random actions."""
    env = SubjectEnv(population="subacute_stroke", **SHORT)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(SHORT["n_periods"]):
        result = env.step(env.action_space.sample(rng))
        assert len(result) == 5
        obs, reward, terminated, truncated, info = result
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and math.isfinite(reward)
        assert reward <= env.reward_range[1]
        assert type(terminated) is bool and type(truncated) is bool
        assert not terminated
        assert isinstance(info, dict)
        assert info["answer"] in ("harder", "easier", "same")
        assert 0 <= info["caught"] <= info["balls"] and 0 <= info["placed"] <= info["caught"]
        assert obs[0] == pytest.approx(info["caught"] / info["balls"])
        assert obs[5] == info["difficulty"]


def test_actions_move_the_difficulty_by_one_within_the_levels() -> None:
    """Action 2 raises, 0 lowers, 1 keeps the level; the level never leaves the range."""
    env = SubjectEnv(levels=(1, 3), n_periods=8, period_s=2.0)
    env.reset(seed=0)
    levels = [env.step(a)[4]["difficulty"] for a in (2, 2, 2, 1, 0, 0, 0, 1)]
    assert levels == [2, 3, 3, 3, 2, 1, 1, 1]


def test_same_seed_gives_the_same_episode() -> None:
    """Same seed → identical observations, rewards and answers; another seed differs."""
    actions = [2, 2, 1, 0]
    a = rollout(SubjectEnv(**SHORT), 123, actions)
    b = rollout(SubjectEnv(**SHORT), 123, actions)
    c = rollout(SubjectEnv(**SHORT), 124, actions)
    assert a == b
    assert a != c


def test_truncated_after_the_configured_periods_then_step_refuses() -> None:
    """truncated is False until the n-th period, True on it; stepping further raises."""
    env = SubjectEnv(n_periods=3, period_s=5.0)
    env.reset(seed=0)
    flags = [env.step(1)[3] for _ in range(3)]
    assert flags == [False, False, True]
    with pytest.raises(RuntimeError):
        env.step(1)
    env.reset()
    assert env.step(1)[3] is False


def test_default_episode_is_ten_periods_of_a_minute() -> None:
    """By default an episode is 10 periods of 60 simulated seconds at dt 0.1 s."""
    env = SubjectEnv()
    assert (env.n_periods, env.period_s, env.dt, env.steps_per_period) == (10, 60.0, 0.1, 600)
    env.reset(seed=0)
    for _ in range(10):
        *_, truncated, info = env.step(1)
    assert truncated
    assert info["latent"].sim_time_s == pytest.approx(600.0)


@pytest.mark.parametrize("action", [3, -1, 1.0, True, "1", None, np.array([1])])
def test_invalid_action_raises_value_error(action: object) -> None:
    """Anything but the integers 0, 1, 2 is refused with ValueError."""
    env = SubjectEnv(**SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)  # type: ignore[arg-type]


def test_numpy_integer_actions_are_accepted() -> None:
    """numpy integers (as agents produce) are valid actions."""
    env = SubjectEnv(**SHORT)
    env.reset(seed=0)
    assert env.step(np.int64(2))[4]["difficulty"] == 2
    assert env.step(np.array(0))[4]["difficulty"] == 1


def test_step_before_reset_raises() -> None:
    """step() before reset() raises RuntimeError."""
    with pytest.raises(RuntimeError):
        SubjectEnv(**SHORT).step(1)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"population": "elderly"},
        {"levels": (5, 1)},
        {"n_periods": 0},
        {"period_s": -1.0},
        {"dt": 0.0},
        {"period_s": 0.01, "dt": 0.1},
        {"start_level": 11},
        {"ball_interval_s": 0.0},
    ],
)
def test_bad_configuration_raises_value_error(kwargs: dict[str, object]) -> None:
    """Unknown population, bad levels, periods, steps or start level raise ValueError."""
    with pytest.raises(ValueError):
        SubjectEnv(**kwargs)  # type: ignore[arg-type]


def test_reset_options_fix_subject_and_start_level() -> None:
    """options={"params", "start_level"} choose the subject and first level; unknown ones raise."""
    params = SubjectParams.sample("chronic_stroke", seed=5)
    env = SubjectEnv(**SHORT)
    obs, info = env.reset(seed=0, options={"params": params, "start_level": 4})
    assert info["params"] == params and obs[5] == 4
    assert env.step(1)[4]["difficulty"] == 4
    with pytest.raises(ValueError):
        env.reset(options={"speed": 2})
    with pytest.raises(ValueError):
        env.reset(options={"start_level": 0})


def test_following_the_answers_earns_more_than_a_fixed_extreme() -> None:
    """The reward is sensible: a policy that does what the subject asks beats always-easiest
    and always-hardest."""
    code = {"easier": 0, "same": 1, "harder": 2}

    def episode(policy: str, seed: int) -> float:
        env = SubjectEnv(population="healthy", n_periods=10, period_s=30.0, dt=0.2)
        env.reset(seed=seed, options={"start_level": 5})
        total, action = 0.0, 1
        for _ in range(env.n_periods):
            _, reward, _, _, info = env.step(action)
            total += reward
            action = {"follow": code[info["answer"]], "easiest": 0, "hardest": 2}[policy]
        return total

    for seed in range(2):
        follow = episode("follow", seed)
        assert follow > episode("easiest", seed)
        assert follow > episode("hardest", seed)
