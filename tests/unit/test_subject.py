"""The virtual subject (common/sim): tendencies, determinism, populations, ranges, input."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from collections import Counter
from itertools import pairwise
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import SubjectLatent, decode, encode
from common.sim import (
    POPULATIONS,
    SubjectParams,
    VirtualSubject,
    get_population,
    sample_subject,
)
from common.sim.populations import PARAMETER_NAMES, Dist

SIM_DIR = Path(__file__).resolve().parents[2] / "common" / "sim"


def person(**changes: float) -> SubjectParams:
    """A fixed healthy individual with the given parameters changed."""
    base = SubjectParams.sample("healthy", seed=11)
    fixed = {
        "skill": 6.0,
        "impairment": 0.0,
        "arousal_reactivity": 1.0,
        "fatigue_rate_per_min": 0.03,
        "learning_rate_per_min": 0.04,
        "answer_noise": 0.1,
    }
    return msgspec.structs.replace(base, **{**fixed, **changes})


def run(subject: VirtualSubject, seconds: float) -> list[SubjectLatent]:
    """Step ``subject`` for ``seconds`` and return every state."""
    return [subject.step() for _ in range(round(seconds / subject.dt))]


def steady(params: SubjectParams, level: float, seconds: float = 180.0) -> SubjectLatent:
    """The state of a fresh, noiseless subject after ``seconds`` at ``level``."""
    s = VirtualSubject(params, dt=0.5, noise=0.0)
    s.reset(difficulty=level)
    return run(s, seconds)[-1]


def answers(subject: VirtualSubject, n: int = 200, seed: int = 0) -> Counter[str]:
    rng = np.random.default_rng(seed)
    return Counter(subject.answer(rng) for _ in range(n))


# --- tendencies -------------------------------------------------------------------


@pytest.mark.parametrize("population", sorted(POPULATIONS))
def test_harder_means_worse_performance_and_more_arousal_in_physiology(population: str) -> None:
    """Across the challenge range −4..+3 levels, each harder level lowers p_catch/p_place
    and raises arousal, heart rate, SCL, SCR rate and LF/HF."""
    checked = 0
    for seed in range(4):
        params = SubjectParams.sample(population, seed=seed)
        cap = VirtualSubject(params).capability
        levels = [d for d in range(1, 11) if -4.0 <= d - cap <= 3.0]
        states = [steady(params, d) for d in levels]
        for easy, hard in pairwise(states):
            assert hard.p_catch < easy.p_catch
            assert hard.p_place < easy.p_place
            assert hard.arousal > easy.arousal
            assert hard.heart_rate_bpm > easy.heart_rate_bpm
            assert hard.scl_us > easy.scl_us
            assert hard.scr_rate_per_min > easy.scr_rate_per_min
            assert hard.lf_hf_ratio > easy.lf_hf_ratio
            assert hard.hrv_scale < easy.hrv_scale
            checked += 1
    assert checked >= 8


def test_physiology_spans_plausible_ranges_from_rest_to_stress() -> None:
    """At rest the physiology equals the resting values; overloaded it shows +20–35 bpm,
    LF/HF 3–8, SCR 8–20 /min, faster breathing and cooler skin."""
    p = person(skill=4.0, arousal_reactivity=1.2)
    rest = VirtualSubject(p, noise=0.0).latent()
    assert rest.heart_rate_bpm == pytest.approx(p.rest_hr_bpm)
    assert rest.scl_us == pytest.approx(p.rest_scl_us)
    assert rest.scr_rate_per_min == pytest.approx(2.0)
    assert rest.resp_rate_bpm == pytest.approx(p.rest_resp_bpm)
    assert rest.skin_temp_c == pytest.approx(p.rest_skin_temp_c)
    hard = steady(p, 7, seconds=300)
    assert 20 <= hard.heart_rate_bpm - p.rest_hr_bpm <= 35
    # LF/HF relative to a typical resting 1.5, whatever this subject's own baseline.
    assert 3 <= hard.lf_hf_ratio / p.rest_lf_hf * 1.5 <= 8
    assert 8 <= hard.scr_rate_per_min <= 20
    assert hard.resp_rate_bpm > p.rest_resp_bpm + 5
    assert hard.resp_depth > 1.2
    assert -1.5 <= hard.skin_temp_c - p.rest_skin_temp_c <= -0.3


def test_effort_rises_above_the_band_then_collapses_far_above() -> None:
    """Effort is low when bored, higher in the band, highest just above it, low far above."""
    p = person(skill=5.0, fatigue_rate_per_min=0.0)
    effort = {c: steady(p, 5.0 + c, seconds=120).effort for c in (-4.0, 0.0, 1.5)}
    p_far = person(skill=1.0, fatigue_rate_per_min=0.0)
    far = steady(p_far, 10.0, seconds=120).effort
    assert effort[-4.0] < 0.2 < 0.6 < effort[0.0] < effort[1.5]
    assert far < 0.2


def test_skin_temperature_falls_slowly_under_stress() -> None:
    """Skin temperature drops by hundredths in 10 s but by tenths over minutes of overload."""
    p = person(skill=3.0)
    s = VirtualSubject(p, noise=0.0)
    s.set_difficulty(8)
    t0 = s.latent().skin_temp_c
    after_10s = run(s, 10)[-1].skin_temp_c
    after_4min = run(s, 230)[-1].skin_temp_c
    assert 0 < t0 - after_10s < 0.05
    assert 0.3 < t0 - after_4min < 1.5


def test_valence_is_positive_in_flow_negative_in_frustration_and_drifts_down_in_boredom() -> None:
    """Valence: positive in the band, negative when overloaded, and sinking over minutes
    of boredom."""
    p = person(skill=6.0)
    assert steady(p, 6, seconds=120).valence > 0.3
    assert steady(p, 10, seconds=120).valence < -0.5
    s = VirtualSubject(p, noise=0.0)
    s.set_difficulty(1)
    early = run(s, 60)[-1].valence
    late = run(s, 300)[-1].valence
    assert late < early - 0.2
    assert late < -0.5


def test_sustained_boredom_answers_mostly_harder() -> None:
    """After five minutes far below skill, over 70 % of 200 answers are "harder"."""
    s = VirtualSubject(person(skill=8.0, answer_noise=0.2))
    s.set_difficulty(1)
    run(s, 300)
    counts = answers(s)
    assert counts["harder"] > 140


def test_sustained_frustration_answers_mostly_easier() -> None:
    """After five minutes far above skill, over 70 % of 200 answers are "easier"."""
    s = VirtualSubject(person(skill=3.0, answer_noise=0.2))
    s.set_difficulty(10)
    run(s, 300)
    counts = answers(s)
    assert counts["easier"] > 140


def test_in_band_answers_mostly_same() -> None:
    """Played at its capability for five minutes, the subject answers "same" most often."""
    s = VirtualSubject(person(skill=6.0, answer_noise=0.2))
    s.set_difficulty(round(s.capability))
    run(s, 300)
    counts = answers(s)
    assert counts.most_common(1)[0][0] == "same"
    assert counts["same"] > 100


def test_answers_follow_recent_not_instantaneous_challenge() -> None:
    """Just after a jump from boredom to overload the answer still leans "harder"; a few
    minutes later it is "easier"."""
    s = VirtualSubject(person(skill=6.0, answer_noise=0.0), noise=0.0)
    s.set_difficulty(1)
    run(s, 300)
    s.set_difficulty(10)
    run(s, 2)
    assert s.answer_probabilities()["harder"] > 0.5
    run(s, 240)
    assert s.answer_probabilities()["easier"] > 0.9


def test_answer_probabilities_sum_to_one_and_noise_flattens_them() -> None:
    """Answer probabilities form a distribution; more answer noise moves them towards 1/3."""
    bored = []
    for noise in (0.0, 0.3, 1.0):
        s = VirtualSubject(person(skill=8.0, answer_noise=noise), noise=0.0)
        s.set_difficulty(1)
        run(s, 120)
        probs = s.answer_probabilities()
        assert sum(probs.values()) == pytest.approx(1.0)
        assert all(0 <= v <= 1 for v in probs.values())
        bored.append(probs["harder"])
    assert bored[0] > bored[1] > bored[2] == pytest.approx(1 / 3)


def test_fatigue_builds_over_a_long_effortful_session_and_recovers_at_rest() -> None:
    """Twenty minutes in the band raise fatigue steadily; ten minutes of rest undo most of it."""
    p = person(skill=6.0, fatigue_rate_per_min=0.06, learning_rate_per_min=0.0)
    s = VirtualSubject(p, dt=0.5, noise=0.0)
    s.set_difficulty(6)
    session = run(s, 20 * 60)
    fatigue = [x.fatigue for x in session[:: len(session) // 10]]
    assert all(b > a for a, b in pairwise(fatigue))
    assert session[-1].fatigue > 0.3
    assert session[-1].effort > 0.5
    s.set_resting(True)
    rested = run(s, 10 * 60)
    assert rested[-1].fatigue < 0.5 * session[-1].fatigue
    assert rested[-1].effort < 0.05
    assert rested[-1].heart_rate_bpm < session[-1].heart_rate_bpm - 5


def test_fatigue_lowers_capability_and_performance() -> None:
    """A tired subject is more challenged and catches and places less at the same level."""
    p = person(skill=6.0, fatigue_rate_per_min=0.1, learning_rate_per_min=0.0)
    s = VirtualSubject(p, noise=0.0)
    s.set_difficulty(6)
    fresh = run(s, 60)[-1]
    tired = run(s, 20 * 60)[-1]
    assert tired.fatigue > fresh.fatigue + 0.3
    assert tired.challenge > fresh.challenge + 0.5
    assert tired.p_catch < fresh.p_catch
    assert tired.p_place < fresh.p_place


def test_impairment_lowers_capability_and_performance() -> None:
    """At the same skill and level, an impaired subject is more challenged and performs worse."""
    healthy = steady(person(skill=6.0, impairment=0.0), 6, seconds=10)
    impaired = steady(person(skill=6.0, impairment=0.6), 6, seconds=10)
    assert impaired.challenge == pytest.approx(healthy.challenge + 2.5 * 0.6, abs=0.05)
    assert impaired.p_catch < healthy.p_catch
    assert impaired.p_place < healthy.p_place


def test_skill_grows_slowly_with_practice_near_the_band_only() -> None:
    """Thirty minutes in the band add a fraction of a level; boredom and rest add (almost) none."""
    p = person(skill=6.0, learning_rate_per_min=0.04, fatigue_rate_per_min=0.0)
    gains = {}
    for label, level, resting in (("band", 6, False), ("bored", 1, False), ("rest", 6, True)):
        s = VirtualSubject(p, dt=0.5, noise=0.0)
        s.set_difficulty(level)
        s.set_resting(resting)
        gains[label] = run(s, 30 * 60)[-1].skill - p.skill
    assert 0.3 < gains["band"] < 1.5
    assert gains["bored"] < 0.1 * gains["band"]
    assert gains["rest"] == 0.0


def test_rest_brings_arousal_and_physiology_back_to_baseline() -> None:
    """After overload, a rest period brings arousal and heart rate back near resting values."""
    p = person(skill=3.0)
    s = VirtualSubject(p, noise=0.0)
    s.set_difficulty(9)
    run(s, 180)
    s.set_resting(True)
    back = run(s, 180)[-1]
    assert back.arousal == pytest.approx(0.2, abs=0.02)
    assert back.heart_rate_bpm == pytest.approx(p.rest_hr_bpm, abs=2.0)


def test_levels_rescale_skill_and_challenge() -> None:
    """On a 1..19 game the same person plays level 2k−1 as it plays level k on 1..10."""
    p = person(skill=6.0)
    ten = VirtualSubject(p, noise=0.0)
    nineteen = VirtualSubject(p, levels=(1, 19), noise=0.0)
    assert nineteen.capability == pytest.approx(2 * ten.capability - 1)
    ten.set_difficulty(7)
    nineteen.set_difficulty(13)
    a, b = run(ten, 60)[-1], run(nineteen, 60)[-1]
    assert b.challenge == pytest.approx(2 * a.challenge)
    assert b.p_catch == pytest.approx(a.p_catch)
    assert b.heart_rate_bpm == pytest.approx(a.heart_rate_bpm)


# --- determinism ------------------------------------------------------------------


def _trajectory(params: SubjectParams, seed: int | None = None) -> list[object]:
    s = VirtualSubject(params)
    s.reset(seed=seed)
    out: list[object] = []
    for level in (3, 8, 5):
        s.set_difficulty(level)
        out.extend(encode(s.step()) for _ in range(200))
        out.append(s.answer())
    return out


def test_same_seed_gives_identical_trajectories() -> None:
    """Same seed → identical individual, latent trajectory and answers, byte for byte."""
    a = SubjectParams.sample("chronic_stroke", seed=42)
    b = sample_subject("chronic_stroke", np.random.default_rng(42))
    assert a == b
    assert _trajectory(a) == _trajectory(b)
    assert _trajectory(a, seed=7) == _trajectory(a, seed=7)


def test_different_seeds_give_different_individuals_and_trajectories() -> None:
    """Different seeds → different individuals, and reseeding changes the fluctuations."""
    people = [SubjectParams.sample("healthy", seed=s) for s in range(20)]
    assert len({p.skill for p in people}) == 20
    assert len({p.rest_hr_bpm for p in people}) == 20
    assert len({p.subject for p in people}) == 20
    assert _trajectory(people[0]) != _trajectory(people[1])
    assert _trajectory(people[0], seed=1) != _trajectory(people[0], seed=2)


def test_reset_restores_the_start() -> None:
    """reset() returns to the rested start state at the lowest level."""
    s = VirtualSubject(person())
    start = s.latent()
    s.set_difficulty(9)
    run(s, 60)
    again = s.reset()
    assert encode(again) == encode(start)
    assert s.sim_time_s == 0.0


def test_noise_free_subject_is_an_ode() -> None:
    """With noise=0 two subjects seeded differently follow the same latent trajectory."""
    a = VirtualSubject(person(), noise=0.0)
    b = VirtualSubject(person(), noise=0.0)
    b.reset(seed=99)
    for s in (a, b):
        s.set_difficulty(8)
    assert [encode(x) for x in run(a, 30)] == [encode(x) for x in run(b, 30)]


# --- populations ------------------------------------------------------------------


def test_stroke_populations_differ_from_healthy_as_expected() -> None:
    """Over 500 draws, stroke presets have lower skill, more impairment, higher resting HR,
    lower HRV and faster fatigue than healthy subjects."""
    rng = np.random.default_rng(0)
    draws = {
        name: [sample_subject(name, rng) for _ in range(500)]
        for name in ("healthy", "subacute_stroke", "chronic_stroke")
    }

    def mean(name: str, field: str) -> float:
        return float(np.mean([getattr(p, field) for p in draws[name]]))

    for stroke in ("subacute_stroke", "chronic_stroke"):
        assert mean(stroke, "skill") < mean("healthy", "skill") - 0.5
        assert mean(stroke, "impairment") > mean("healthy", "impairment") + 0.2
        assert mean(stroke, "rest_hr_bpm") > mean("healthy", "rest_hr_bpm") + 2
        assert mean(stroke, "rest_hrv_scale") < mean("healthy", "rest_hrv_scale")
        assert mean(stroke, "fatigue_rate_per_min") > mean("healthy", "fatigue_rate_per_min")
    assert mean("healthy", "rest_hr_bpm") == pytest.approx(70, abs=1.5)
    assert mean("subacute_stroke", "impairment") > mean("chronic_stroke", "impairment")


def test_samples_stay_within_each_presets_clip_range() -> None:
    """Every drawn parameter lies within its preset's clip range; skill maps onto the levels."""
    rng = np.random.default_rng(1)
    for name, pop in POPULATIONS.items():
        for _ in range(200):
            p = sample_subject(name, rng, levels=(0, 20))
            for field in PARAMETER_NAMES:
                d = pop.dists[field]
                value = (p.skill / 20) if field == "skill_fraction" else getattr(p, field)
                assert d.lo <= value <= d.hi, (name, field, value)


def test_presets_are_physiologically_plausible() -> None:
    """Preset means sit in the textbook resting ranges (HR 60–90, SCL 2–20 µS,
    breathing 12–20 /min, finger 31–34 °C)."""
    for pop in POPULATIONS.values():
        d = pop.dists
        assert 60 <= d["rest_hr_bpm"].mean <= 90
        assert d["rest_scl_us"].lo >= 2 and d["rest_scl_us"].hi <= 20
        assert 12 <= d["rest_resp_bpm"].mean <= 20
        assert 31 <= d["rest_skin_temp_c"].mean <= 34


# --- ranges -----------------------------------------------------------------------


def _check_ranges(x: SubjectLatent, levels: tuple[int, int]) -> None:
    values = msgspec.structs.asdict(x)
    for name, v in values.items():
        if isinstance(v, float):
            assert math.isfinite(v), name
    assert levels[0] <= x.difficulty <= levels[1]
    assert 0 <= x.arousal <= 1
    assert 0 <= x.effort <= 1
    assert 0 <= x.fatigue <= 1
    assert -1 <= x.valence <= 1
    assert 0 <= x.p_catch <= 1
    assert 0 <= x.p_place <= 1
    assert 0 <= x.impairment <= 1
    assert x.skill <= levels[1] + (levels[1] - levels[0]) / 9 + 1e-9
    assert 30 <= x.heart_rate_bpm <= 220
    assert 0 < x.hrv_scale <= 2
    assert 0.1 < x.lf_hf_ratio < 15
    assert 0.5 < x.scl_us < 50
    assert 0 < x.scr_rate_per_min <= 25
    assert 0 < x.scr_amplitude_us < 2
    assert 4 < x.resp_rate_bpm < 45
    assert 0.3 < x.resp_depth < 2
    assert 25 < x.skin_temp_c < 38


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    population=st.sampled_from(sorted(POPULATIONS)),
    levels=st.sampled_from([(1, 10), (0, 5), (1, 20)]),
)
def test_values_stay_in_range_under_random_schedules(
    seed: int, population: str, levels: tuple[int, int]
) -> None:
    """Under random difficulty/rest schedules every latent value stays in its range."""
    rng = np.random.default_rng(seed)
    s = VirtualSubject(sample_subject(population, rng, levels=levels), dt=1.0, noise=3.0)
    for _ in range(12):
        s.set_difficulty(float(rng.uniform(*levels)))
        s.set_resting(bool(rng.random() < 0.2))
        for _ in range(int(rng.integers(1, 120))):
            _check_ranges(s.step(dt=float(rng.uniform(0.05, 2.0))), levels)
        assert s.answer(rng) in ("harder", "easier", "same")


def test_latent_round_trips_on_the_wire() -> None:
    """latent() is a valid SubjectLatent that encodes and decodes unchanged."""
    s = VirtualSubject(person())
    run(s, 5)
    msg = s.latent(seq=3, t_ns=123)
    assert (msg.seq, msg.t_ns) == (3, 123)
    assert msg.sim_time_s == pytest.approx(5.0)
    assert decode(encode(msg), SubjectLatent) == msg


# --- bad input --------------------------------------------------------------------


@pytest.mark.parametrize(
    "call",
    [
        lambda: get_population("elderly"),
        lambda: sample_subject("elderly", 0),
        lambda: SubjectParams.sample("Healthy", seed=0),
        lambda: SubjectParams.sample("healthy", seed=0, levels=(10, 1)),
        lambda: SubjectParams.sample("healthy", seed=0, levels=(5, 5)),
        lambda: SubjectParams.sample("healthy", seed=0, levels=(1.5, 10)),
        lambda: SubjectParams.sample("healthy", seed=0, levels=(1,)),
        lambda: VirtualSubject(person(), levels=(3, 2)),
        lambda: VirtualSubject(person(), dt=-0.1),
        lambda: VirtualSubject(person(), dt=0.0),
        lambda: VirtualSubject(person(), dt=math.nan),
        lambda: VirtualSubject(person(), noise=-1.0),
        lambda: VirtualSubject(person()).step(dt=-1.0),
        lambda: VirtualSubject(person()).step(dt=0.0),
        lambda: VirtualSubject(person()).set_difficulty(0),
        lambda: VirtualSubject(person()).set_difficulty(10.5),
        lambda: VirtualSubject(person()).set_difficulty(math.nan),
        lambda: VirtualSubject(person()).reset(difficulty=11),
        lambda: msgspec.structs.replace(person(), impairment=1.5),
        lambda: msgspec.structs.replace(person(), answer_noise=-0.1),
        lambda: msgspec.structs.replace(person(), skill=math.inf),
        lambda: Dist(mean=5.0, sd=1.0, lo=6.0, hi=10.0),
        lambda: Dist(mean=5.0, sd=-1.0, lo=0.0, hi=10.0),
    ],
)
def test_bad_input_raises_value_error(call) -> None:  # type: ignore[no-untyped-def]
    """Unknown populations, bad levels, dt, difficulty, parameters and rates raise ValueError."""
    with pytest.raises(ValueError):
        call()


def test_params_must_be_subject_params() -> None:
    """A VirtualSubject refuses anything but SubjectParams."""
    with pytest.raises(TypeError):
        VirtualSubject({"skill": 5})  # type: ignore[arg-type]


# --- purity -----------------------------------------------------------------------


def test_common_sim_imports_neither_zenoh_nor_asyncio() -> None:
    """No module in common/sim imports zenoh or asyncio, directly or on import."""
    banned = {"zenoh", "asyncio"}
    files = sorted(SIM_DIR.glob("*.py"))
    assert len(files) >= 3  # __init__, populations, subject
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in banned, f"{path.name} imports {name}"
    code = "import sys, common.sim; print(sorted({'zenoh', 'asyncio'} & set(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=SIM_DIR.parents[1],
    )
    assert out.stdout.strip() == "[]"
