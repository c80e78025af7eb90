"""The RL agent: tile coding, Sarsa(λ) / Watkins's Q(λ), and the book's Mountain Car check.

gymnasium is a test-only reference here: its ``MountainCarEnv`` checks our dynamics step
for step, and drives the published Mountain Car figure a second time.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from gymnasium.envs.classic_control import MountainCarEnv

from services.rl_agent.agent import AgentSettings, LambdaAgent, softmax_probabilities
from services.rl_agent.mountain_car import (
    MountainCar,
    add_rl_bench_arguments,
    mountain_car_agent,
    mountain_car_run,
    rl_bench_main,
)
from services.rl_agent.tiles import TabularStates, TileCoder, features_from_spec

LOW, HIGH = [-1.2, -0.07], [0.5, 0.07]


def _coder(**kw: object) -> TileCoder:
    return TileCoder(LOW, HIGH, 8, **kw)  # type: ignore[arg-type]


# -- tile coder ---------------------------------------------------------------------------


@pytest.mark.parametrize("hashing", ["auto", "always"])
def test_tile_coder_gives_n_tilings_distinct_indices_in_range(hashing: str) -> None:
    coder = _coder(hashing=hashing)
    rng = np.random.default_rng(0)
    for x in rng.uniform(LOW, HIGH, size=(500, 2)):
        idx = coder.active(x)
        assert idx.shape == (8,) and idx.dtype == np.intp
        assert ((idx >= 0) & (idx < coder.n_features)).all()
        assert len(set(idx.tolist())) == 8  # one block per tiling
        assert idx.tolist() == coder.active_list(x)
    assert coder.n_features == 4096 and coder.n_active == 8
    assert coder.dense == (hashing == "auto")


def test_tile_coder_is_deterministic_and_seed_changes_only_hashing() -> None:
    x = [-0.3, 0.01]
    assert np.array_equal(_coder().active(x), _coder().active(x))
    assert np.array_equal(_coder(seed=5).active(x), _coder().active(x))  # dense ignores seed
    h0, h5 = _coder(hashing="always"), _coder(hashing="always", seed=5)
    assert np.array_equal(h0.active(x), _coder(hashing="always").active(x))
    assert not np.array_equal(h0.active(x), h5.active(x))


def _splitmix64(z: int) -> int:
    mask = 2**64 - 1
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    return z ^ (z >> 31)


@pytest.mark.parametrize("seed", [0, 9])
def test_tile_indices_follow_the_documented_definition(seed: int) -> None:
    """Coordinates, cell numbers, packing and the fixed (unsalted) hash, written out."""
    dense, hashed = _coder(seed=seed), _coder(hashing="always", seed=seed)
    low, high = np.asarray(LOW), np.asarray(HIGH)
    w = (high - low) / 8
    rng = np.random.default_rng(seed)
    for x in rng.uniform(low - 0.1, high + 0.1, size=(200, 2)):
        u = (np.clip(x, low, high) - low) * 8 / w
        want_dense, want_hashed = [], []
        for t in range(8):
            c = [(math.floor(u[i]) + (t * (2 * i + 1)) % 8) // 8 for i in range(2)]
            key = c[0] * 9 + c[1]
            want_dense.append(t * 81 + key)
            h = _splitmix64((key * 8 + t) ^ ((seed * 0x9E3779B97F4A7C15) % 2**64))
            want_hashed.append(t * 512 + h % 512)
        assert dense.active(x).tolist() == want_dense
        assert hashed.active(x).tolist() == want_hashed


@pytest.mark.parametrize("hashing", ["auto", "always"])
def test_neighbours_share_most_tiles_far_points_share_none(hashing: str) -> None:
    coder = _coder(hashing=hashing)
    width = (np.asarray(HIGH) - np.asarray(LOW)) / 8
    rng = np.random.default_rng(1)
    near, far = [], []
    for x in rng.uniform(LOW, HIGH, size=(400, 2)):
        a = set(coder.active(x).tolist())
        b = set(coder.active(x + np.array([0.05 * width[0], 0.0])).tolist())
        near.append(len(a & b))
        y = x.copy()
        y[1] = y[1] + 1.5 * width[1] if y[1] < 0 else y[1] - 1.5 * width[1]
        far.append(len(a & set(coder.active(y).tolist())))
    # a shift of 1/20 tile crosses a boundary in ~1 of 20 tilings
    assert np.mean(near) > 7.4
    if hashing == "auto":
        assert max(far) == 0  # more than a tile width apart: no tile in common
    else:
        assert np.mean(far) < 0.1  # only hash collisions (~8 / 512 per tiling)


def test_tilings_are_displaced_asymmetrically_by_1_and_3() -> None:
    """Walking along dimension i in steps of w/n, exactly one tiling changes tile at each
    step: the one with offset t·(2i+1) ≡ −k (mod n), i.e. t = −k (i = 0), t = −3k (i = 1)."""
    coder = _coder()
    width = (np.asarray(HIGH) - np.asarray(LOW)) / 8
    for dim, mult_inv in ((0, 1), (1, 3)):  # 3·3 ≡ 1 (mod 8)
        x = np.asarray(LOW) + width / 16  # half a unit of w/n in from the corner
        prev = coder.active(x)
        for k in range(1, 40):
            x = x.copy()
            x[dim] += width[dim] / 8
            now = coder.active(x)
            changed = np.flatnonzero(now != prev).tolist()
            assert changed == [(-mult_inv * k) % 8], (dim, k, changed)
            prev = now


def test_tile_coder_clips_to_the_box_and_rejects_nan() -> None:
    coder = _coder()
    assert np.array_equal(coder.active([5.0, 1.0]), coder.active(HIGH))
    assert np.array_equal(coder.active([-9.0, -math.inf]), coder.active(LOW))
    assert np.array_equal(coder.active([0.7, -0.01]), coder.active([0.5, -0.01]))
    with pytest.raises(ValueError, match="NaN"):
        coder.active([math.nan, 0.0])
    with pytest.raises(ValueError, match="2 value"):
        coder.active([0.0])
    line = TileCoder([0.0], [1.0], 4)
    assert np.array_equal(line.active(0.3), line.active([0.3]))
    assert np.array_equal(line.active(np.float64(0.3)), line.active(np.array([0.3])))
    with pytest.raises(ValueError):
        TileCoder([0.0], [0.0], 4)
    with pytest.raises(ValueError):
        TileCoder([0.0], [1.0], 4, n_tilings=8, table_size=4)


def test_tabular_states_and_specs() -> None:
    tab = TabularStates((3, 4))
    assert tab.n_features == 12 and tab.n_active == 1
    assert tab.active((1, 2)).tolist() == [6]
    assert TabularStates(5).active(4).tolist() == [4]
    for bad in ((3, 0), (1, 4), (0.5, 1)):
        with pytest.raises(ValueError):
            tab.active(bad)
    with pytest.raises(ValueError, match="NaN"):
        TabularStates(5).active(math.nan)
    coder = _coder(hashing="always", seed=3)
    again = features_from_spec(json.loads(json.dumps(coder.spec())))
    x = [0.1, -0.02]
    assert np.array_equal(again.active(x), coder.active(x))
    assert features_from_spec(tab.spec()).active((2, 3)).tolist() == [11]
    with pytest.raises(ValueError, match="kind"):
        features_from_spec({"kind": "rbf"})


# -- the agent against the book's pseudocode ------------------------------------------------


def _reference_run(
    agent: LambdaAgent, trajectory: list[tuple[object, int, float, object, int | None]]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The book's dense Sarsa(λ) / Q(λ) with binary features, fed the agent's own actions."""
    s = agent.settings
    w = np.full((agent.n_actions, agent.features.n_features), s.initial_q / agent.features.n_active)
    z = np.zeros_like(w)
    out = []
    for obs, a, r, obs2, a2 in trajectory:
        f = agent.features.active(obs)
        delta = r - w[a, f].sum()
        if s.trace == "replacing":
            z[a, f] = 1.0
        else:
            z[a, f] += 1.0
        if a2 is None:
            w += s.alpha * delta * z
            out.append((w.copy(), z.copy()))
            z[:] = 0.0
            continue
        q2 = w[:, agent.features.active(obs2)].sum(axis=1)
        delta += s.gamma * (q2[a2] if s.algorithm == "sarsa" else q2.max())
        w += s.alpha * delta * z
        if s.algorithm == "q" and q2[a2] < q2.max():
            z[:] = 0.0
        else:
            z *= s.gamma * s.lam
        out.append((w.copy(), z.copy()))
    return out


@pytest.mark.parametrize("algorithm", ["sarsa", "q"])
@pytest.mark.parametrize("trace", ["replacing", "accumulating"])
@pytest.mark.parametrize("coder", ["tabular", "tiles"])
def test_agent_matches_the_dense_pseudocode(algorithm: str, trace: str, coder: str) -> None:
    settings = AgentSettings(
        algorithm=algorithm,  # type: ignore[arg-type]
        trace=trace,  # type: ignore[arg-type]
        lam=0.8,
        alpha=0.05,
        gamma=0.95,
        epsilon=0.3,
        initial_q=0.5,
    )
    features = TabularStates(4) if coder == "tabular" else TileCoder([0.0], [1.0], 3, 4, 64)
    agent = LambdaAgent(3, features, settings, seed=7)
    rng = np.random.default_rng(3)

    def obs() -> object:
        return int(rng.integers(4)) if coder == "tabular" else [float(rng.uniform(-0.1, 1.1))]

    trajectory, mine = [], []
    s = obs()
    a = agent.start(s)
    for _ in range(600):
        s2, r, done = obs(), float(rng.normal()), bool(rng.random() < 0.05)
        a2 = agent.step(r, s2, done)
        trajectory.append((s, a, r, s2, a2))
        mine.append((agent.weights, agent.traces))
        if done:
            s2 = obs()
            a2 = agent.start(s2)
        s, a = s2, a2
    ref = _reference_run(agent, trajectory)
    for (w, z), (rw, rz) in zip(mine, ref, strict=True):
        np.testing.assert_allclose(w, rw, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(z, rz, rtol=1e-9, atol=1e-12)
    if algorithm == "q":
        # exploratory actions happened, and they cut the traces
        cuts = sum(
            1
            for (_, z), t in zip(mine, trajectory, strict=True)
            if t[4] is not None and not z.any()
        )
        assert cuts > 20


def test_trace_cutting_sarsa_versus_watkins() -> None:
    """Action 0 greedy everywhere; ε = 1 takes action 1 about half the time. After a
    non-greedy action Q(λ)'s traces are all zero, Sarsa(λ)'s only decayed."""
    for algorithm in ("sarsa", "q"):
        settings = AgentSettings(
            algorithm=algorithm,  # type: ignore[arg-type]
            lam=0.5,
            gamma=1.0,
            alpha=1e-6,  # small enough that action 0 stays greedy
            epsilon=1.0,
        )
        agent = LambdaAgent(2, TabularStates(3), settings, seed=1)
        agent.weights = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
        a = agent.start(0)
        seen_cut = seen_decay = 0
        for t in range(60):
            before = agent.traces
            s, s2 = t % 3, (t + 1) % 3
            before[a, s] = 1.0  # replacing: this step's trace
            a2 = agent.step(0.0, s2)
            assert a2 is not None
            if algorithm == "q" and a2 == 1:
                assert not agent.traces.any()
                seen_cut += 1
            else:
                np.testing.assert_allclose(agent.traces, 0.5 * before, rtol=1e-12)
                seen_decay += a2 == 1
            a = a2
        assert (seen_cut > 10) if algorithm == "q" else (seen_decay > 10)


@pytest.mark.parametrize(
    ("trace", "expected"),
    [
        ("replacing", [[0.5, 0.0], [0.5, 0.0], [0.25, 0.5], [0.5, 0.25]]),
        ("accumulating", [[0.5, 0.0], [0.75, 0.0], [0.375, 0.5], [0.6875, 0.25]]),
    ],
)
def test_accumulating_versus_replacing_traces(trace: str, expected: list[list[float]]) -> None:
    """States 0, 0, 1, 0, 0 with one action, γλ = 0.5: after each step's decay."""
    settings = AgentSettings(trace=trace, lam=0.5, gamma=1.0, alpha=0.1, epsilon=0.0)  # type: ignore[arg-type]
    agent = LambdaAgent(1, TabularStates(2), settings)
    agent.start(0)
    for s2, z in zip([0, 1, 0, 0], expected, strict=True):
        agent.step(-1.0, s2)
        assert agent.traces[0].tolist() == z  # binary fractions: exact


def test_softmax_probabilities_and_sampling() -> None:
    q = np.array([1.0, 2.0, 3.0])
    p = softmax_probabilities(q, 0.5)
    np.testing.assert_allclose(p, np.exp(q / 0.5) / np.exp(q / 0.5).sum(), rtol=1e-12)
    assert np.isfinite(softmax_probabilities(np.array([1000.0, 0.0]), 0.01)).all()
    settings = AgentSettings(policy="softmax", temperature=0.5)
    agent = LambdaAgent(3, TabularStates(1), settings, seed=2)
    agent.weights = q[:, None]
    np.testing.assert_allclose(agent.probabilities(0), p, rtol=1e-12)
    counts = np.bincount([agent.act(0) for _ in range(10_000)], minlength=3) / 10_000
    np.testing.assert_allclose(counts, p, atol=0.015)  # ~3 SE
    assert agent.act(0, greedy=True) == 2
    eg = LambdaAgent(3, TabularStates(1), AgentSettings(epsilon=0.3))
    eg.weights = np.array([[1.0], [1.0], [0.0]])
    np.testing.assert_allclose(eg.probabilities(0), [0.45, 0.45, 0.1])


def test_ties_are_broken_by_the_seeded_generator() -> None:
    agent = LambdaAgent(3, TabularStates(1), AgentSettings(epsilon=0.0), seed=4)
    picks = [agent.act(0) for _ in range(300)]
    assert set(picks) == {0, 1, 2}
    again = LambdaAgent(3, TabularStates(1), AgentSettings(epsilon=0.0), seed=4)
    assert [again.act(0) for _ in range(300)] == picks


def test_determinism_for_a_seed() -> None:
    a = mountain_car_run(0.9, 1.0, 3, seed=11)
    assert mountain_car_run(0.9, 1.0, 3, seed=11) == a
    assert mountain_car_run(0.9, 1.0, 3, seed=12) != a


def _trained_agent(episodes: int = 3, extra_steps: int = 40) -> tuple[LambdaAgent, MountainCar]:
    agent = LambdaAgent(
        3,
        mountain_car_agent(0.9, 1.0, seed=3).features,
        AgentSettings(lam=0.9, alpha=1.0 / 8, gamma=1.0, epsilon=0.2, initial_q=0.0),
        seed=3,
    )
    env = MountainCar(5)
    for _ in range(episodes):
        action = agent.start(env.reset())
        for _ in range(500):
            obs, r, done = env.step(action)  # type: ignore[arg-type]
            action = agent.step(r, obs, done)
            if done:
                break
    action = agent.start(env.reset())
    for _ in range(extra_steps):
        obs, r, _ = env.step(action)  # type: ignore[arg-type]
        action = agent.step(r, obs)
    return agent, env


def test_save_load_round_trip(tmp_path: Path) -> None:
    agent, env = _trained_agent()
    path = tmp_path / "agent.npz"
    agent.save(path, traces=True)
    loaded = LambdaAgent.load(path)
    assert loaded.settings == agent.settings and loaded.stats() == agent.stats()
    np.testing.assert_array_equal(loaded.weights, agent.weights)
    np.testing.assert_array_equal(loaded.traces, agent.traces)
    rng = np.random.default_rng(0)
    points = rng.uniform(LOW, HIGH, size=(50, 2))
    for x in points:
        np.testing.assert_array_equal(loaded.q(x), agent.q(x))
    assert [loaded.act(x) for x in points] == [agent.act(x) for x in points]  # ε = 0.2: rng
    # the episode continues identically in both
    twin = MountainCar(0)
    twin.state = env.state
    action = agent._action
    for _ in range(100):
        obs, r, done = env.step(action)  # type: ignore[arg-type]
        twin.step(action)  # type: ignore[arg-type]
        a1, a2 = agent.step(r, obs, done), loaded.step(r, obs, done)
        assert a1 == a2
        if done:
            break
        action = a1
    np.testing.assert_allclose(loaded.weights, agent.weights, rtol=0, atol=1e-12)
    # without traces: weights only, a loaded agent starts a new episode
    agent.save(path)
    plain = LambdaAgent.load(path)
    assert not plain.traces.any()
    np.testing.assert_array_equal(plain.weights, agent.weights)
    with pytest.raises(ValueError, match="start"):
        plain.step(-1.0, [0.0, 0.0])
    with np.load(path, allow_pickle=False) as npz:
        header = json.loads(str(npz["__header__"][()]))
    assert header["format"] == "mimics.rl_agent.agent" and header["version"] == 1
    header["version"] = 99
    np.savez(tmp_path / "v99.npz", __header__=np.array(json.dumps(header)), weights=agent.weights)
    with pytest.raises(ValueError, match="version"):
        LambdaAgent.load(tmp_path / "v99.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(ValueError, match="header"):
        LambdaAgent.load(tmp_path / "other.npz")


def test_learning_false_does_not_change_weights() -> None:
    agent, env = _trained_agent(episodes=1, extra_steps=0)
    agent.learning = False
    w, updates = agent.weights, agent.stats()["updates"]
    action = agent.start(env.reset())
    for _ in range(200):
        obs, r, done = env.step(action)  # type: ignore[arg-type]
        action = agent.step(r, obs, done)
        if done:
            break
    np.testing.assert_array_equal(agent.weights, w)
    assert agent.stats()["updates"] == updates and agent.stats()["steps"] > updates


def test_validation_stats_and_optimistic_start() -> None:
    coder = _coder()
    agent = LambdaAgent(
        3, coder, AgentSettings(initial_q=2.0, alpha=0.1 / 8, gamma=1.0, epsilon=0.0)
    )
    np.testing.assert_allclose(agent.q([-0.5, 0.0]), [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(agent.q([9.0, 9.0]), agent.q(HIGH))  # clipped to the box
    assert agent.stats() == {"steps": 0, "episodes": 0, "updates": 0, "mean_abs_delta": None}
    with pytest.raises(ValueError, match="start"):
        agent.step(0.0, [0.0, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        agent.start([math.nan, 0.0])
    agent.start([-0.5, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        agent.step(-1.0, [0.0, math.nan])
    with pytest.raises(ValueError, match="reward"):
        agent.step(math.nan, [0.0, 0.0])
    agent.step(-1.0, [-0.5, 0.001])  # δ = −1 + 2 − 2
    assert agent.stats()["mean_abs_delta"] == pytest.approx(1.0)
    for bad in (
        {"algorithm": "td"},
        {"trace": "dutch"},
        {"lam": 1.5},
        {"alpha": 0.0},
        {"gamma": -0.1},
        {"policy": "ucb"},
        {"epsilon": 2.0},
        {"temperature": 0.0},
        {"initial_q": math.inf},
    ):
        with pytest.raises(ValueError):
            AgentSettings(**bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        LambdaAgent(0, coder)


# -- Mountain Car --------------------------------------------------------------------------


def test_mountain_car_dynamics_equal_gymnasium() -> None:
    """Random throttle held for random stretches (so the car reaches both ends): the same
    positions, velocities and ends, bit for bit, from the same start states."""
    rng = np.random.default_rng(0)
    ours, gym = MountainCar(0), MountainCarEnv()
    gym.reset(seed=0)
    left_hits = goals = steps = 0
    for _ in range(30):
        ours.reset()
        gym.unwrapped.state = np.array(ours.state)
        done = False
        for _ in range(1500):
            if steps % int(rng.integers(1, 60)) == 0 or steps == 0:
                action = int(rng.integers(3))
            (x, v), _, done = ours.step(action)
            obs, reward, terminated, truncated, _ = gym.step(action)
            gx, gv = gym.unwrapped.state
            assert (x, v) == (float(gx), float(gv)), steps
            assert np.array_equal(obs, np.array([x, v], dtype=np.float32))
            assert (done, reward, truncated) == (terminated, -1.0, False)
            left_hits += x == -1.2
            steps += 1
            if done:
                goals += 1
                break
    assert left_hits > 0 and goals > 0  # both special cases were exercised
    with pytest.raises(ValueError):
        ours.step(3)


class _Gym:
    """gymnasium's MountainCarEnv without its 200-step TimeLimit, as the run drives it."""

    def __init__(self, seed: int) -> None:
        self.env = MountainCarEnv()
        self._seed: int | None = seed

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return obs

    def step(self, action: int) -> tuple[np.ndarray, float, bool]:
        obs, reward, terminated, _, _ = self.env.step(action)
        return obs, float(reward), terminated


SEEDS = range(10)
FIRST = 50
MARGIN = 25.0  # λ = 0 is this many steps per episode worse (measured: ~50)


@pytest.mark.parametrize("dynamics", ["ours", "gymnasium"])
def test_published_mountain_car_result(dynamics: str) -> None:
    """Sutton & Barto Figure 12.10: Sarsa(λ), replacing traces, 8 tilings of 8×8, ε = 0,
    α·8 = 1: steps per episode over the first 50 episodes ≈ 180–190 at λ = 0.9 (10 runs
    here, 4 on gymnasium's env, 100 in the book); one-step Sarsa (λ = 0) is clearly worse."""

    # gymnasium's env steps ~4x slower; its dynamics equal ours bit for bit (the test
    # above), so 4 runs on it check the same figure as 10 runs here
    seeds = SEEDS if dynamics == "ours" else SEEDS[:4]

    def figure(lam: float) -> np.ndarray:
        env = (lambda s: _Gym(s)) if dynamics == "gymnasium" else (lambda s: None)
        return np.array([np.mean(mountain_car_run(lam, 1.0, FIRST, s, env=env(s))) for s in seeds])

    lam9, lam0 = figure(0.9), figure(0.0)
    print(
        f"{dynamics}: λ=0.9 {lam9.mean():.1f} ± {lam9.std(ddof=1):.1f}, "
        f"λ=0 {lam0.mean():.1f} ± {lam0.std(ddof=1):.1f} (mean ± SD over {len(seeds)} runs)"
    )
    assert 165.0 <= lam9.mean() <= 215.0
    assert lam0.mean() >= lam9.mean() + MARGIN


def test_rl_bench_cli(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    parser = add_rl_bench_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["mountain-car", "--episodes", "2", "--seeds", "2", "--json"])
    assert rl_bench_main(args) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert result["seeds"] == [0, 1] and len(result["per_seed_mean_steps"]) == 2
    assert result["mean_steps"] == pytest.approx(np.mean(result["per_seed_mean_steps"]))
    assert "run 2/2" in err
    assert rl_bench_main(["mountain-car", "--episodes", "1", "--seeds", "1"]) == 0
    assert "steps/episode" in capsys.readouterr().out
    with pytest.raises(ValueError, match="seeds"):
        rl_bench_main(["mountain-car", "--seeds", "0"])
    with pytest.raises(ValueError, match="rl-bench"):
        rl_bench_main(["cart-pole"])
