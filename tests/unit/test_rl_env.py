"""The difficulty environment (services/rl_agent/env.py) and its agent (policies.py).

API: spaces, seeded determinism, bounded reward, truncation, the actions' effect on
the level, the observation mapping shared with the online service.

Control, in-process and seeded (plain loops, a few seconds):

(a) performance in the band: for a low-, a mid- and a high-skill subject the
    recommended agent, after ``N_TRAIN`` decisions of learning (30 sessions of 20
    decisions with the same subject, each starting at level 5), holds the
    *expected* performance (mean ``p_catch * p_place`` over the interval's balls)
    in ``target ± band`` (0.65 ± 0.2) for at least ``MIN_SHARE`` of the next
    ``M_EVAL`` decisions (greedy, not learning); a fixed level (5, the start)
    suits only the mid-skill subject.
(b) SCL reference: the reference for the skin conductance above rest steps
    1.0 → 2.5 → 0.5 µS every 10 min of a 30-min session; reward on the SCL only.
    Difficulty moves the mid-skill subject's SCL from about -0.5 µS (bored) to
    +4.6 µS (overloaded), about 1-1.3 µS per level around its band, so a reference
    can be followed to about half a level's SCL step (~0.5 µS); the steps lie in
    the reachable range (checked below). After ``N_TRAIN_SCL`` decisions the mean
    |SCL - reference| over the last half of every step is <= ``SCL_TOL_US``, well
    below holding the start level.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.sim import SubjectParams
from services.rl_agent.env import (
    OBSERVATION_NAMES,
    DifficultyEnv,
    EnvSettings,
    ball_period_s,
    observation_from_band,
    observation_from_compact,
    reference_at,
    reward_from,
)
from services.rl_agent.policies import make_difficulty_agent


def _subject(name: str, skill: float, impairment: float, seed: int) -> SubjectParams:
    return SubjectParams(
        subject=name,
        population="test",
        seed=seed,
        levels=(1, 10),
        skill=skill,
        impairment=impairment,
        rest_hr_bpm=70.0,
        rest_hrv_scale=1.0,
        rest_lf_hf=1.5,
        rest_scl_us=6.0,
        rest_resp_bpm=15.0,
        rest_skin_temp_c=33.0,
        arousal_reactivity=1.0,
        fatigue_rate_per_min=0.03,
        learning_rate_per_min=0.04,
        answer_noise=0.08,
    )


#: capability (skill - 2.5 impairment) 2.5 (stroke-like), 5.25 and 8.5 levels
LOW = _subject("low", 3.5, 0.4, 1)
MID = _subject("mid", 5.5, 0.1, 2)
HIGH = _subject("high", 8.5, 0.0, 3)

N_SESSIONS = 30  # training sessions of 20 decisions: N_TRAIN = 600 decisions
N_TRAIN = N_SESSIONS * EnvSettings().n_decisions
M_EVAL = 3 * EnvSettings().n_decisions  # 60 decisions
MIN_SHARE = 0.7  # per subject
MIN_MEAN_SHARE = 0.8  # over the three subjects

SCL_SCHEDULE = ((0.0, 1.0), (600.0, 2.5), (1200.0, 0.5))
SCL_STEP_S = 600.0
N_SESSIONS_SCL = 20  # of 45 decisions: N_TRAIN_SCL = 900 decisions
SCL_TOL_US = 0.6  # per step
SCL_TOL_MEAN_US = 0.4


def _scl_settings(**kw: object) -> EnvSettings:
    base: dict[str, object] = {
        "n_decisions": 45,
        "reference": SCL_SCHEDULE,
        "perf_weight": 0.0,
        "scl_weight": 1.0,
        "scl_scale_us": 0.5,
    }
    return EnvSettings(**{**base, **kw})  # type: ignore[arg-type]


def _train(env: DifficultyEnv, agent, n_sessions: int, seed: int) -> None:
    env.reset(seed=seed)
    for _ in range(n_sessions):
        obs, _ = env.reset()
        action = agent.start(obs)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            action = agent.step(reward, obs, done)


def _play(env: DifficultyEnv, policy, n_sessions: int, seed: int) -> list[dict]:
    env.reset(seed=seed)
    infos = []
    for _ in range(n_sessions):
        obs, _ = env.reset()
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            done = terminated or truncated
            infos.append(info)
    return infos


def _stay(_obs: np.ndarray) -> int:
    return 1


# --- API ------------------------------------------------------------------------


def test_spaces_and_names() -> None:
    env = DifficultyEnv(MID)
    assert env.action_space.n == 3
    assert env.observation_space.shape == (5,)
    assert env.observation_names == OBSERVATION_NAMES == (
        "perf", "scl_err_us", "difficulty", "time", "answer",
    )  # fmt: skip
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert info["baseline_us"] == pytest.approx(MID.rest_scl_us, abs=0.5)  # rest + noise
    assert obs[2] == pytest.approx(4 / 9)  # level 5 of 1..10
    assert obs[3] == 0.0 and obs[4] == 0.5  # not asked: as "same"
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample(rng))
        assert env.observation_space.contains(obs)


def test_reset_seed_is_deterministic() -> None:
    def run(seed: int) -> list[tuple]:
        env = DifficultyEnv(MID)
        obs, _ = env.reset(seed=seed)
        out = [tuple(obs)]
        for a in [2, 2, 1, 0, 2, 1, 1, 0] * 2:
            obs, r, *_, info = env.step(a)
            out.append((*obs, r, info["placed"]))
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)
    # reset(seed) restarts the same session on the same env
    env = DifficultyEnv(MID)
    first = [env.reset(seed=3)[0].tolist()] + [env.step(2)[0].tolist() for _ in range(5)]
    again = [env.reset(seed=3)[0].tolist()] + [env.step(2)[0].tolist() for _ in range(5)]
    assert first == again


def test_reward_bounds_and_truncation() -> None:
    s = EnvSettings(n_decisions=12, scl_weight=0.5, reference=1.0)
    env = DifficultyEnv(HIGH, s)
    lo, hi = env.reward_range
    assert (lo, hi) == (-(1.0 + 0.5) * s.clip, 0.0)
    rng = np.random.default_rng(4)
    for episode in range(3):
        env.reset(seed=episode)
        for k in range(s.n_decisions):
            _, r, terminated, truncated, info = env.step(int(rng.integers(3)))
            assert lo <= r <= hi
            assert not terminated
            assert truncated == (k == s.n_decisions - 1)
            assert r == pytest.approx(reward_from(info["perf"], info["scl_rel"], 1.0, s))
        with pytest.raises(RuntimeError):
            env.step(1)
    assert reward_from(s.target, 1.0, 1.0, s) == 0.0
    # the SCL term is clipped at `clip` scales; the performance term is bounded by itself
    assert reward_from(0.0, 100.0, 0.0, s) == pytest.approx(-(s.target / s.band) - 0.5 * s.clip)


def test_actions_move_the_level_within_the_levels() -> None:
    env = DifficultyEnv(MID, EnvSettings(levels=(1, 10)))
    env.reset(seed=0, options={"start_level": 9})
    levels = [env.step(a)[4]["difficulty"] for a in (2, 2, 1, 0, 0, 1)]
    assert levels == [10, 10, 10, 9, 8, 8]
    env.reset(seed=0, options={"start_level": 2})
    levels = [env.step(a)[4]["difficulty"] for a in (0, 0, 2, 1)]
    assert levels == [1, 1, 2, 2]
    for bad in (-1, 3, 1.0, True):
        with pytest.raises(ValueError):
            env.step(bad)
    with pytest.raises(RuntimeError):
        DifficultyEnv(MID).step(1)


def test_balls_and_performance_follow_the_level() -> None:
    # one ball per roll + handling + inter-trial interval; faster balls at higher levels
    assert ball_period_s(1) > ball_period_s(10) > 0
    env = DifficultyEnv(MID, EnvSettings(n_decisions=20))
    env.reset(seed=2, options={"start_level": 1})
    easy = [env.step(1)[4] for _ in range(10)]
    env.reset(seed=2, options={"start_level": 9})
    hard = [env.step(1)[4] for _ in range(10)]
    n_easy = np.mean([i["balls"] for i in easy])
    assert n_easy == pytest.approx(40.0 / ball_period_s(1), abs=0.5)
    assert np.mean([i["perf"] for i in easy]) > 0.8 > 0.2 > np.mean([i["perf"] for i in hard])
    assert (
        np.mean([i["scl_rel_true"] for i in hard])
        > np.mean([i["scl_rel_true"] for i in easy]) + 3.0
    )


def test_observation_from_compact_is_what_the_service_builds() -> None:
    from services.state_estimator.service import COMPACT_NAMES

    s = EnvSettings()
    # decision, state, difficulty, caught, caught-placed, d_hr, d_scl, the band estimate,
    # balls, the verdict's strength
    values = [0.7, 1.0, 6.0, 80.0, 60.0, 5.0, 1.8, 5.5, 0.8, 0.6, 32.0, 0.3]
    obs = observation_from_compact(COMPACT_NAMES, values, reference=1.0, t_session_s=200.0,
                                   settings=s)  # fmt: skip
    assert obs is not None
    np.testing.assert_allclose(obs, [0.6, 0.8, 5 / 9, 200.0 / s.session_s, 0.5], rtol=1e-6)
    for answer, code in (("easier", 0.0), ("same", 0.5), ("harder", 1.0)):
        coded = observation_from_compact(COMPACT_NAMES, values, reference=1.0, t_session_s=200.0,
                                         settings=s, answer=answer)  # fmt: skip
        assert coded is not None and coded[4] == code
    assert observation_from_compact(COMPACT_NAMES, values, reference=1.0, t_session_s=0.0,
                                    settings=s, answer="maybe") is None  # fmt: skip
    kw = {"reference": 1.0, "t_session_s": 0.0, "settings": s}
    assert (
        observation_from_compact(COMPACT_NAMES, [*values[:4], math.nan, *values[5:]], **kw) is None
    )
    no_scl = [*values[:6], math.nan, *values[7:]]
    assert observation_from_compact(COMPACT_NAMES, no_scl, **kw) is None
    assert observation_from_compact(COMPACT_NAMES, [*values[:4], 120.0, *values[5:]], **kw) is None
    assert observation_from_compact(COMPACT_NAMES, [0, 0, 11.0, *values[3:]], **kw) is None
    without_scl = [n for n in COMPACT_NAMES if n != "d_scl_mean_us"]
    assert observation_from_compact(without_scl, values[:6] + values[7:], **kw) is None
    assert observation_from_compact(COMPACT_NAMES, values[:-1], **kw) is None  # misaligned
    assert observation_from_compact(COMPACT_NAMES, values, reference=math.nan,
                                    t_session_s=0.0, settings=s) is None  # fmt: skip
    # the SCL error and the time are clipped into the box
    big = observation_from_compact(COMPACT_NAMES, [*values[:6], 50.0, *values[7:]],
                                   reference=0.0, t_session_s=1e6, settings=s)  # fmt: skip
    assert big is not None and big[1] == s.scl_clip_us and big[3] == 1.0
    assert DifficultyEnv(MID).observation_space.contains(big)


def test_env_observation_matches_the_mapping() -> None:
    s = EnvSettings(reference=((0.0, 0.5), (120.0, 2.0)))
    env = DifficultyEnv(MID, s)
    env.reset(seed=5)
    for _ in range(5):
        obs, _, _, _, info = env.step(2)
        t = env.t_session_s
        names = ["difficulty", "caught_placed_pct", "d_scl_mean_us"]
        values = [info["difficulty"], 100.0 * info["perf"], info["scl_rel"]]
        again = observation_from_compact(names, values, reference=env.reference(t),
                                         t_session_s=t, settings=s)  # fmt: skip
        np.testing.assert_array_equal(obs, again)


def test_asked_env_observes_rewards_and_calibrates_with_the_answer() -> None:
    """With answer_weight and calibrate the subject answers after every interval: the
    answer is observed, costs answer_weight unless "same", and calibrates the target
    the observed performance is rescaled with (this interval's answer first)."""
    from services.rl_agent.calibration import TargetCalibration

    s = EnvSettings(answer_weight=1.0, calibrate=True, perf_weight=0.5)
    env = DifficultyEnv(MID, s)
    env.reset(seed=2)
    cal = TargetCalibration(s.target)
    answers = set()
    for k in range(12):
        obs, reward, _, _, info = env.step(2 if k < 6 else 0)
        answers.add(info["answer"])
        cal.update(info["perf"], info["answer"])
        assert info["target_subject"] == pytest.approx(cal.target_)
        assert info["perf_seen"] == pytest.approx(cal.normalise(info["perf"]))
        assert obs[0] == pytest.approx(info["perf_seen"], abs=1e-6)
        assert obs[4] == {"easier": 0.0, "same": 0.5, "harder": 1.0}[info["answer"]]
        want = reward_from(info["perf_seen"], info["scl_rel"], info["reference"], s,
                           info["answer"])  # fmt: skip
        assert reward == pytest.approx(want)
    assert {"easier", "harder"} & answers  # from level 5 up to 10 and back down
    assert s.reward_range == (-(0.5 + 0.0) * s.clip - 1.0, 0.0)


def test_reference_schedules() -> None:
    steps = ((0.0, 1.0), (600.0, 2.5), (1200.0, 0.5))
    assert [reference_at(steps, t) for t in (0, 599, 600, 1199, 1200, 1e9)] == [
        1.0, 1.0, 2.5, 2.5, 0.5, 0.5,
    ]  # fmt: skip
    assert reference_at(((100.0, 3.0),), 0.0) == 3.0  # before the first step: its value
    assert reference_at(1.5, 42.0) == 1.5
    assert reference_at(lambda t: t / 100.0, 50.0) == 0.5
    s = EnvSettings(reference=[(600, 2.0), (0, 1.0)])  # a list, sorted and frozen
    assert s.reference == ((0.0, 1.0), (600.0, 2.0))


@pytest.mark.parametrize(
    "kw",
    [
        {"interval_s": 0.0},
        {"interval_s": 2.0},  # shorter than a ball
        {"n_decisions": 0},
        {"band": 0.0},
        {"target": 1.5},
        {"scl_weight": -1.0},
        {"start_level": 11},
        {"levels": (5, 5)},
        {"reference": []},
        {"reference": [(0.0, math.nan)]},
    ],
)
def test_bad_settings(kw: dict) -> None:
    with pytest.raises(ValueError):
        EnvSettings(**kw)


# --- (a) performance in the band ---------------------------------------------------


def test_agent_holds_performance_in_band_for_three_skills() -> None:
    shares, baseline = {}, {}
    for k, params in enumerate((LOW, MID, HIGH)):
        env = DifficultyEnv(params)
        agent = make_difficulty_agent(seed=k)
        _train(env, agent, N_SESSIONS, seed=100 + k)
        agent.learning = False
        infos = _play(env, lambda obs, a=agent: a.act(obs, greedy=True), 3, seed=200 + k)
        assert len(infos) == M_EVAL
        shares[params.subject] = float(np.mean([i["in_band"] for i in infos]))
        fixed = _play(DifficultyEnv(params), _stay, 3, seed=200 + k)
        baseline[params.subject] = float(np.mean([i["in_band"] for i in fixed]))
    # measured (seeded): agent low 0.90, mid 1.00, high 0.90; fixed level 5: 0, 1, 0
    # (10 agent seeds: means 0.89, 1.00, 0.86, minima 0.85, 0.98, 0.82)
    assert all(v >= MIN_SHARE for v in shares.values()), shares
    mean, base = np.mean(list(shares.values())), np.mean(list(baseline.values()))
    assert mean >= MIN_MEAN_SHARE, shares
    assert mean >= base + 0.4, (shares, baseline)
    assert baseline["low"] < 0.2 and baseline["high"] < 0.2  # level 5 is far from both


# --- (b) SCL follows a stepped reference --------------------------------------------


def _step_errors(infos: list[dict], settings: EnvSettings) -> list[float]:
    """Mean |SCL - reference| (latent SCL) over the last half of every reference step."""
    errs: dict[int, list[float]] = {}
    for i in infos:
        t_mid = (i["decision"] + 0.5) * settings.interval_s
        step = int(t_mid // SCL_STEP_S)
        if t_mid - step * SCL_STEP_S >= SCL_STEP_S / 2:
            errs.setdefault(step, []).append(abs(i["scl_rel_true"] - i["reference"]))
    return [float(np.mean(errs[k])) for k in sorted(errs)]


def test_reference_steps_are_reachable() -> None:
    # steady SCL above rest at a fixed level, mid-skill subject (minutes 2-10)
    steady = {}
    for level in (3, 4, 7, 8):
        env = DifficultyEnv(MID, EnvSettings(n_decisions=15))
        env.reset(seed=0, options={"start_level": level})
        steady[level] = np.mean([env.step(1)[4]["scl_rel_true"] for _ in range(15)][3:])
    values = [v for _, v in SCL_SCHEDULE]
    assert steady[3] < min(values) - 0.5 and steady[7] > max(values) + 0.5, steady
    assert steady[4] < steady[7] < steady[8]


def test_scl_follows_a_stepped_reference() -> None:
    s = _scl_settings()
    env = DifficultyEnv(MID, s)
    agent = make_difficulty_agent(seed=0, task="scl")
    _train(env, agent, N_SESSIONS_SCL, seed=100)
    agent.learning = False
    infos = _play(env, lambda obs: agent.act(obs, greedy=True), 2, seed=300)
    errs = _step_errors(infos, s)
    fixed = _step_errors(_play(DifficultyEnv(MID, s), _stay, 2, seed=300), s)
    assert len(errs) == len(fixed) == len(SCL_SCHEDULE)
    # measured (seeded): agent [0.14, 0.22, 0.25] µS; holding level 5 [0.12, 1.46, 0.32]
    # (10 agent seeds: worst step 0.37 µS, worst mean 0.27 µS)
    assert max(errs) <= SCL_TOL_US, errs
    assert np.mean(errs) <= SCL_TOL_MEAN_US, errs
    assert np.mean(errs) <= 0.6 * np.mean(fixed), (errs, fixed)
    # and it does move: up for the high step, down again after it
    levels = np.array([i["difficulty"] for i in infos[: s.n_decisions]])
    t = (np.arange(s.n_decisions) + 0.5) * s.interval_s
    assert levels[(t > 900) & (t < 1200)].mean() > levels[(t > 300) & (t < 600)].mean()
    assert levels[t > 1500].mean() < levels[(t > 900) & (t < 1200)].mean()


# --- the band task: the agent's own band estimate from the answers -----------------

BINARY = ("harder", "easier")
#: the band task as the service runs it: the game's 1..7, six 120 s periods, binary answers
BAND = EnvSettings(
    levels=(1, 7), interval_s=120.0, n_decisions=6, feedback="band", max_step=2,
    answer_options=BINARY,
)  # fmt: skip


def test_band_observation_and_reward_follow_the_estimate() -> None:
    """band_level, band_sd, p_in_band, time and answer are the documented functions of
    the estimate after the period's answer; the reward is 2 P(in band) - 1 there."""
    from services.rl_agent.env import BAND_OBSERVATION_NAMES, BandFeedback, band_settings

    fb = BandFeedback(BAND)
    assert BAND.observation_names == BAND_OBSERVATION_NAMES
    assert band_settings((1, 7)) == fb.band and fb.band.half_width == pytest.approx(0.67)
    assert band_settings((1, 10)).half_width == pytest.approx(0.67 * 1.5)  # scales with the span
    fresh = observation_from_band(["difficulty"], [4.0], feedback=fb, t_session_s=0.0)
    assert fresh is not None
    # a new person: flat, centred on the middle level, the SD at its scale
    np.testing.assert_allclose(fresh[:2], [0.5, 1.0], atol=1e-6)
    for level, answer in ((2, "harder"), (5, "easier"), (4, "harder"), (4, "easier")):
        fb.observe(level, answer, BINARY)
    e = fb.estimate
    # between the "harder" at 2 and the "easier" at 5, near the 4 answered both ways
    assert fb.periods == 4 and e.answers_ == 4 and 3.0 < e.mean_ < 4.5 and e.sd_ < fb.sd0
    names = ("decision", "difficulty", "caught_placed_pct")
    obs = observation_from_band(names, [0.3, 6.0, math.nan], feedback=fb, t_session_s=360.0,
                                answer="easier", options=BINARY)  # fmt: skip
    assert obs is not None and obs.dtype == np.float32  # NaN performance: not read
    want = [0.5 + (6 - e.mean_) / 6, e.sd_ / fb.sd0, e.p_in_band(6), 360 / 720, 0.0]
    np.testing.assert_allclose(obs, want, rtol=1e-5, atol=1e-6)
    assert DifficultyEnv(MID, BAND).observation_space.contains(obs)
    assert fb.reward(4) == pytest.approx(2 * e.p_in_band(4) - 1)
    assert fb.reward(4) > fb.reward(6) and -1.0 <= fb.reward(1) < fb.reward(4) <= 1.0
    # far from the estimate the level is clipped into the box; the time too
    high = BandFeedback(BAND)
    for _ in range(3):
        high.observe(6, "harder", BINARY)
    assert high.estimate.mean_ > 6.5
    low = observation_from_band(["difficulty"], [1.0], feedback=high, t_session_s=1e6)
    assert low is not None and low[0] == 0.0 and low[3] == 1.0
    kw = {"feedback": fb, "t_session_s": 0.0}
    assert observation_from_band(["difficulty"], [8.0], **kw) is None  # outside the levels
    assert observation_from_band(["difficulty"], [math.nan], **kw) is None
    assert observation_from_band(["caught_placed_pct"], [50.0], **kw) is None  # no level
    assert observation_from_band(["difficulty"], [4.0, 1.0], **kw) is None  # misaligned
    assert observation_from_band(["difficulty"], [4.0], feedback=fb, t_session_s=-1.0) is None
    # an answer the question did not offer
    assert observation_from_band(["difficulty"], [4.0], answer="same", options=BINARY, **kw) is None
    fb.reset()
    assert fb.periods == 0 and fb.estimate.sd_ == pytest.approx(fb.sd0)


def test_band_moves_are_sized_by_the_estimate() -> None:
    """An action gives the direction; two levels only when the mean lies two away."""
    from services.rl_agent.env import BandFeedback

    fb = BandFeedback(BAND)  # a flat estimate: mean 4
    assert [fb.next_level(2, a) for a in (0, 1, 2)] == [1, 2, 4]  # 2 below the mean: +2
    assert [fb.next_level(4, a) for a in (0, 1, 2)] == [3, 4, 5]  # at the mean: one level
    assert [fb.next_level(7, a) for a in (0, 1, 2)] == [5, 7, 7]  # clipped to the levels
    compact = EnvSettings(levels=(1, 7), feedback="band")  # max_step 1: one level only
    assert BandFeedback(compact).next_level(2, 2) == 3


def test_forced_choice_is_harder_with_p_h_over_p_h_plus_p_e() -> None:
    from services.rl_agent.env import forced_choice

    rng = np.random.default_rng(0)
    probs = {"harder": 0.3, "same": 0.6, "easier": 0.1}
    draws = [forced_choice(probs, rng) for _ in range(20_000)]
    assert set(draws) == {"harder", "easier"}
    assert np.mean([d == "harder" for d in draws]) == pytest.approx(0.75, abs=0.01)
    only_same = [
        forced_choice({"harder": 0.0, "same": 1.0, "easier": 0.0}, rng) for _ in range(400)
    ]
    assert 0.4 < np.mean([d == "harder" for d in only_same]) < 0.6


def test_band_env_asks_binary_questions_and_observes_its_estimate() -> None:
    """With binary options the subject answers harder/easier only, in the direction of
    its band; the observation and reward are those of a band estimate fed the same
    answers (the online mapping), and the episode is seeded."""
    from services.rl_agent.env import BandFeedback

    env = DifficultyEnv(HIGH, replace(BAND, levels=(1, 10)))  # capability 8.5 of 1..10
    obs, _ = env.reset(seed=3, options={"start_level": 2})
    assert env.observation_space.contains(obs) and env.reward_range == (-1.0, 1.0)
    replay = BandFeedback(env.settings)
    answers = []
    for k in range(6):
        obs, reward, terminated, truncated, info = env.step(2)
        answers.append(info["answer"])
        counts = (info["balls"], info["caught"], info["placed"])
        replay.observe(info["difficulty"], info["answer"], BINARY, counts)
        again = observation_from_band(["difficulty"], [info["difficulty"]], feedback=replay,
                                      t_session_s=env.t_session_s, answer=info["answer"],
                                      options=BINARY)  # fmt: skip
        np.testing.assert_array_equal(obs, again)
        assert reward == pytest.approx(replay.reward(info["difficulty"]))
        assert info["band_mean"] == pytest.approx(replay.estimate.mean_)
        assert truncated == (k == 5) and not terminated
    assert set(answers) <= set(BINARY) and answers[0] == "harder"  # from level 4, far below
    # "harder" every time, sized by the estimate: 2 -> 4 -> 6 -> ... -> 10
    assert info["difficulty"] == 10

    def episode(seed: int) -> list[tuple[object, ...]]:
        e = DifficultyEnv(LOW, BAND)
        o, _ = e.reset(seed=seed, options={"start_level": 6})
        out: list[tuple[object, ...]] = [o.tobytes()]
        for a in (0, 0, 1, 2, 1, 0):
            o, r, _, _, i = e.step(a)
            out.append((o.tobytes(), r, i["answer"], i["difficulty"], i["placed"]))
        return out

    assert episode(5) == episode(5) and episode(5) != episode(6)
    # the ternary question still offers "same" (the subject's own three-way answer)
    ternary = DifficultyEnv(MID, replace(BAND, answer_options=("harder", "same", "easier")))
    ternary.reset(seed=1, options={"start_level": 4})
    said = {ternary.step(1)[4]["answer"] for _ in range(6)}
    assert "same" in said


@pytest.mark.parametrize(
    "kw",
    [
        {"feedback": "answers"},
        {"answer_options": ("harder", "same")},
        {"answer_options": ("harder", "easier", "easier")},
        {"answer_options": ("harder", "easier", "maybe")},
        {"max_step": 0},
        {"max_step": 10},
    ],
)
def test_bad_band_settings(kw: dict) -> None:
    with pytest.raises(ValueError):
        EnvSettings(**kw)


def test_the_band_task_reads_a_labs_performance_curve(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``[service.rl_agent] performance_curve`` (a `mimics fit-performance` file) is the
    curve the agent's band estimate reads the balls on, taken in the game's own levels;
    without it the packaged curve scaled to the levels; a missing file is a one-line
    error naming it (the service turns it into a configuration error at start)."""
    from common.band import PerformanceCurve
    from services.rl_agent.env import BandFeedback
    from services.rl_agent.settings import RlSettings

    lab = PerformanceCurve(catch=(0.9, 2.0, 0.5), place=(0.8, 1.5, 0.6))
    lab.save(tmp_path / "lab.json")
    env = RlSettings(performance_curve=str(tmp_path / "lab.json")).env()
    assert env.performance == lab
    assert BandFeedback(env).band.performance == lab
    packaged = BandFeedback(RlSettings().env())
    assert packaged.band.performance == PerformanceCurve()  # the 1..7 game: unscaled
    ten = BandFeedback(replace(RlSettings().env(), levels=(1, 10)))
    assert ten.band.performance.catch[1] == pytest.approx(PerformanceCurve().catch[1] * 1.5)
    # the same period read on the two curves: a later fall puts the band lower
    means = []
    for fb in (packaged, BandFeedback(env)):
        fb.observe(5, "easier", ("harder", "easier"), performance=(30, 15, 6))
        means.append(fb.estimate.mean_)
    assert means[0] - means[1] > 0.6
    with pytest.raises(ValueError, match=r"missing\.json.*no such file"):
        RlSettings(performance_curve=str(tmp_path / "missing.json")).env()


def test_the_band_task_reads_the_estimators_verdicts_graded() -> None:
    """With ``verdicts`` (the band task's own setting) a verdict is graded evidence in the
    agent's estimate, read as ada reads it; without, or NaN, it is ignored. The
    environment simulates it from the period's challenge: negative when the level was
    too hard, positive when too easy, with a gain per session from the prior."""
    from dataclasses import replace

    from common.band import VERDICT_CURVE, VERDICT_GAIN_MEAN, VERDICT_GAIN_SD
    from services.rl_agent.env import BandFeedback, band_settings
    from services.rl_agent.settings import RlSettings

    assert RlSettings().env().verdicts  # the band task's default
    graded = replace(BAND, verdicts=True)
    assert band_settings((1, 7), verdicts=True).verdict_scale == VERDICT_CURVE[0]
    with_v, without = BandFeedback(graded), BandFeedback(BAND)
    for fb in (with_v, without):
        fb.observe(4, "harder", BINARY, None, 0.4)  # a strong "too easy" at 4
    assert with_v.estimate.verdicts_ == 1 and without.estimate.verdicts_ == 0
    assert with_v.estimate.mean_ > without.estimate.mean_ + 0.3
    nan = BandFeedback(graded)
    nan.observe(4, "harder", BINARY, None, math.nan)
    assert nan.estimate.verdicts_ == 0
    np.testing.assert_allclose(nan.estimate.post, without.estimate.post)

    env = DifficultyEnv(MID, graded)
    env.reset(seed=4, options={"start_level": 1})
    seen = []
    for action in (1, 2, 2, 2, 2, 2):
        _, _, _, _, info = env.step(action)
        seen.append((info["challenge"], info["verdict"]))
    ch, v = np.array(seen).T
    assert np.corrcoef(ch, v)[0, 1] < -0.8  # too hard: "too hard"
    # on the curve ada reads, scaled by this person's gain: a least-squares gain from each
    # session's verdicts follows the drawn one; the gains' spread is the prior's
    a, c = VERDICT_CURVE
    drawn, fitted = [], []
    for seed in range(20):
        env.reset(seed=seed, options={"start_level": 1})
        rows = [env.step(2)[4] for _ in range(6)]
        u = a * np.tanh(-np.array([r["challenge"] for r in rows]) / c)
        v = np.array([r["verdict"] for r in rows])
        drawn.append(env.verdict_gain)
        fitted.append(float(u @ v / (u @ u)))
    assert np.corrcoef(drawn, fitted)[0, 1] > 0.8, (drawn, fitted)
    gains = []
    for seed in range(200):
        env.reset(seed=seed)
        gains.append(env.verdict_gain)
    assert abs(np.mean(gains) - VERDICT_GAIN_MEAN) < 0.1
    assert 0.8 * VERDICT_GAIN_SD < np.std(gains) < 1.1 * VERDICT_GAIN_SD
    plain = DifficultyEnv(MID, BAND)
    plain.reset(seed=4, options={"start_level": 1})
    assert plain.step(1)[4]["verdict"] is None
