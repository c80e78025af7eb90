"""The family of simulated people: each model changes the structure it says it does, in
the signals and answers the devices and the game express, and the reference is the
presets exactly."""

from __future__ import annotations

import pytest

from common.sim.family import HELD_OUT_MODELS, MODELS, TRAINING_MODELS, sample_person
from common.sim.subject import VirtualSubject, sample_subject

LEVELS = (1, 7)


def _run(params, level: float, minutes: float = 6.0) -> VirtualSubject:  # type: ignore[no-untyped-def]
    s = VirtualSubject(params, noise=0.0)
    s.set_difficulty(level)
    for _ in range(int(minutes * 600)):
        s.advance()
    return s


def _response(params, field: str) -> float:  # type: ignore[no-untyped-def]
    """A latent signal under a too-hard level minus at a too-easy one, after 6 min."""
    lo = max(LEVELS[0], VirtualSubject(params).capability - 2.0)
    hi = min(LEVELS[1], VirtualSubject(params).capability + 2.0)
    high, low = _run(params, hi).latent(), _run(params, lo).latent()
    return float(getattr(high, field) - getattr(low, field))


def test_reference_is_the_preset_draw_and_models_are_seeded() -> None:
    a = sample_person("reference", "healthy", 7, levels=LEVELS)
    b = sample_subject("healthy", 7, levels=LEVELS)
    assert a == b
    for name in MODELS:
        one = sample_person(name, "chronic_stroke", 11, levels=LEVELS)
        assert one == sample_person(name, "chronic_stroke", 11, levels=LEVELS)
        assert one.model == name
    assert set(TRAINING_MODELS) | set(HELD_OUT_MODELS) == set(MODELS)
    assert not set(TRAINING_MODELS) & set(HELD_OUT_MODELS)
    with pytest.raises(ValueError, match="unknown model"):
        sample_person("martian", "healthy", 1)


@pytest.mark.parametrize(
    ("model", "field", "factor"),
    [("hr_nonresponder", "heart_rate_bpm", 0.3), ("eda_nonresponder", "scl_us", 0.25),
     ("flat", "scr_rate_per_min", 0.25), ("flat", "resp_rate_bpm", 0.25)],
)  # fmt: skip
def test_non_responders_barely_respond(model: str, field: str, factor: float) -> None:
    """The same person drawn as a non-responder responds at most `factor` as much."""
    ref = sample_person("reference", "healthy", 3, levels=LEVELS)
    non = sample_person(model, "healthy", 3, levels=LEVELS)
    assert _response(ref, field) > 0
    assert abs(_response(non, field)) <= factor * _response(ref, field)


def test_inverted_temperature_warms_when_aroused() -> None:
    ref = sample_person("reference", "healthy", 4, levels=LEVELS)
    inv = sample_person("inverted_temp", "healthy", 4, levels=LEVELS)
    assert _response(ref, "skin_temp_c") < 0 < _response(inv, "skin_temp_c")


def test_skin_conductance_habituates_over_play() -> None:
    """After 10 minutes of play the SCL rise above rest is a fraction of the first minute's."""
    p = sample_person("eda_habituating", "healthy", 5, levels=LEVELS)
    s = VirtualSubject(p, noise=0.0)
    s.set_difficulty(min(LEVELS[1], s.capability + 1.5))
    rises = []
    for minute in range(10):
        for _ in range(600):
            s.advance()
        if minute in (0, 9):
            rises.append(s.latent().scl_us - p.rest_scl_us)
    assert rises[1] < 0.5 * rises[0]


def test_biased_answers_and_mismatched_performance_shift() -> None:
    """The same person drawn biased says "easier" more often when the bias is > 0 (less
    when < 0) at the same felt challenge; drawn mismatched, catches less when the shift
    is > 0 (more when < 0). The latent dynamics are the same person's."""
    for seed in range(8):
        ref = _run(sample_person("reference", "healthy", seed, levels=LEVELS), 4, 2.0)
        biased = sample_person("biased_answers", "healthy", seed, levels=LEVELS)
        b = _run(biased, 4, 2.0)
        assert b.recent_challenge == ref.recent_challenge
        d_easier = b.answer_probabilities()["easier"] - ref.answer_probabilities()["easier"]
        assert d_easier * biased.answer_bias > 0
        mismatched = sample_person("perf_mismatch", "healthy", seed, levels=LEVELS)
        m = _run(mismatched, 4, 2.0)
        assert m.challenge == ref.challenge
        assert (m.p_catch - ref.p_catch) * mismatched.perf_shift < 0


def test_band_width_decides_in_band() -> None:
    narrow = sample_person("narrow_band", "healthy", 2, levels=LEVELS)
    wide = sample_person("wide_band", "healthy", 2, levels=LEVELS)
    s_n, s_w = VirtualSubject(narrow), VirtualSubject(wide)
    c = 0.9 * s_n.unit  # inside the reference band of one reference level
    assert not s_n.in_band(c) and s_w.in_band(c) and s_w.in_band(-c)
    assert s_n.band_levels < s_n.unit < s_w.band_levels


def test_the_models_option_takes_names_and_groups() -> None:
    """One parser for rl-train's and evaluate-loop's --models and --start-levels."""
    import argparse

    from common.argparsing import family_models, level_list
    from common.sim.family import HELD_OUT_MODELS, TRAINING_MODELS

    assert family_models("training") == TRAINING_MODELS
    rest = tuple(m for m in HELD_OUT_MODELS if m != "flat")
    assert family_models("flat, held-out") == ("flat", *rest)  # in order, no repeat
    assert family_models("reference,wide_band,reference") == ("reference", "wide_band")
    for bad in ("nobody", " , "):
        with pytest.raises(argparse.ArgumentTypeError):
            family_models(bad)
    assert level_list("2, 4,6") == (2, 4, 6)
    for bad in ("2,x", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            level_list(bad)
