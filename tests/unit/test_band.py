"""The band estimate: answers and verdicts are readings of one band; the posterior finds a
simulated person's band from binary answers, learns how far to trust the verdicts, and
sizes its moves by its confidence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.band import BandEstimate, BandSettings

LEVELS = (1, 7)
BINARY = ("harder", "easier")


def _person(L: float, level: float, rng: np.random.Generator, w: float = 0.67) -> str:
    """A binary answer from the estimate's own model (a person whose band is at L)."""
    est = BandEstimate(LEVELS)
    est.grid = np.array([L])
    est.post = np.array([1.0])
    p_h = float(est._answer_likelihood(level, "harder", BINARY).ravel()[0])
    return "harder" if rng.random() < p_h else "easier"


def test_posterior_is_a_distribution_and_answers_move_it_the_right_way() -> None:
    b = BandEstimate(LEVELS, start=4)
    assert math.isclose(float(b.post.sum()), 1.0)
    m0 = b.mean_
    b.observe_answer(4, "harder", BINARY)
    assert b.mean_ > m0 and math.isclose(float(b.post.sum()), 1.0)
    c = BandEstimate(LEVELS, start=4)
    c.observe_answer(4, "easier", BINARY)
    assert c.mean_ < m0
    sd = c.sd_
    c.next_period()
    assert c.sd_ > sd  # the band may have moved: less sure
    with pytest.raises(ValueError, match="answer"):
        b.observe_answer(4, "same", BINARY)


def test_a_staircase_on_binary_answers_finds_the_band() -> None:
    """Following best_level with only harder/easier answers from people whose band centre
    is anywhere in the range, periods 3-6 lie in the band more often than with the
    one-up-one-down staircase those answers allow (the study's protocol moved 1-2)."""
    bayes, naive = [], []
    for L in (1.6, 3.0, 3.5, 4.4, 5.5, 6.0):
        for seed in range(60):
            rng, rng2 = np.random.default_rng(seed), np.random.default_rng(seed)
            b, level, other = BandEstimate(LEVELS, start=4), 4, 4
            for k in range(1, 7):
                if k >= 3:
                    bayes.append(abs(level - L) <= 0.67)
                    naive.append(abs(other - L) <= 0.67)
                b.next_period()
                b.observe_answer(level, _person(L, level, rng), BINARY)
                level = b.best_level(level)
                step = 1 if _person(L, other, rng2) == "harder" else -1
                other = min(LEVELS[1], max(LEVELS[0], other + step))
    assert np.mean(bayes) >= 0.72 and np.mean(bayes) >= np.mean(naive) + 0.03


def test_unreliable_verdicts_stop_pulling_and_reliable_ones_help() -> None:
    """Verdicts that contradict the answers lose their weight; agreeing ones gain it."""
    bad, good = BandEstimate(LEVELS), BandEstimate(LEVELS)
    for _ in range(8):
        bad.agree(+0.8, "easier")
        good.agree(+0.8, "harder")
    assert bad.reliability_ < 0.5 < 0.7 < good.reliability_
    flat = BandEstimate(LEVELS)
    assert not flat.observe_verdict(4, 0.05)  # too close to call: no evidence
    assert not flat.observe_verdict(4, math.nan) and flat.verdicts_ == 0
    assert np.array_equal(flat.post, BandEstimate(LEVELS).post)
    g0 = BandEstimate(LEVELS)
    g0.agreements_, g0.compared_ = good.agreements_, good.compared_
    g0.observe_verdict(4, +0.9)  # too easy: the band is above 4
    b0 = BandEstimate(LEVELS)
    b0.agreements_, b0.compared_ = bad.agreements_, bad.compared_
    b0.observe_verdict(4, +0.9)
    assert g0.mean_ > b0.mean_  # the trusted verdict moved the estimate further up
    assert abs(b0.mean_ - BandEstimate(LEVELS).mean_) < abs(g0.mean_ - BandEstimate(LEVELS).mean_)


def test_moves_are_sized_by_confidence() -> None:
    """One answer moves at most one level; evidence that the band is far above moves two
    (and no further than the bridge's rule)."""
    one = BandEstimate(LEVELS, start=4)
    one.observe_answer(4, "harder", BINARY)
    assert one.best_level(4) - 4 in (0, 1)
    many = BandEstimate(LEVELS, start=4)
    for level in (4, 5, 6):
        many.observe_answer(level, "harder", BINARY)
    assert many.best_level(4) == 6 and many.best_level(4, max_step=1) == 5
    assert many.p_in_band(6) > many.p_in_band(4)


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="half_width"):
        BandSettings(half_width=0)
    with pytest.raises(ValueError, match="lapse"):
        BandSettings(lapse=1.0)
    with pytest.raises(ValueError, match="levels"):
        BandEstimate((4, 4))


def test_a_tie_follows_the_persons_answer() -> None:
    """Two levels about as likely in band: the person's "easier" picks the lower one
    (staying where they asked to leave would only bring the same answer again)."""
    b = BandEstimate(LEVELS, start=4)
    b.observe_answer(5, "harder", BINARY)  # the band is above ~4.8 ...
    b.observe_answer(6, "easier", BINARY)  # ... and below ~6.2
    assert abs(b.p_in_band(5) - b.p_in_band(6)) < 0.05
    assert b.best_level(6, prefer=-1, tie=0.05) == 5
    assert b.best_level(5, prefer=+1, tie=0.05) == 6
    assert b.best_level(6, prefer=0, tie=0.05) == 6  # no request: stay


def test_a_lean_in_the_answers_is_told_from_unreliable_verdicts() -> None:
    """A person who asks for harder half a level too eagerly, with verdicts that tell the
    truth: with answer_bias_sd the estimate learns the lean and stays on the verdicts'
    band; without, it is pulled up by the answers."""
    L, lean = 4.0, -0.5  # answers as if the level were 0.5 lower: "harder" too often
    rng = np.random.default_rng(3)
    est = {sd: BandEstimate(LEVELS, BandSettings(answer_bias_sd=sd)) for sd in (0.0, 0.6)}
    for _ in range(10):
        for level in (3, 4, 5):
            answer = _person(L - lean, level, rng)
            for b in est.values():
                b.observe_answer(level, answer, BINARY)
                b.agree(0.5, "harder")  # the verdicts have agreed so far: trusted
                # verdicts either side of the true centre
                b.observe_verdict(L - 0.5, +0.5)
                b.observe_verdict(L + 0.5, -0.5)
    assert abs(est[0.6].mean_ - L) < abs(est[0.0].mean_ - L)
    assert est[0.6].bias_ < -0.2  # it found the lean's sign
    plain = BandEstimate(LEVELS)
    same = BandEstimate(LEVELS, BandSettings(answer_bias_sd=0.0))
    for b in (plain, same):
        b.observe_answer(4, "harder", BINARY)
        b.next_period()
    np.testing.assert_array_equal(plain.post, same.post)
    assert plain.bias_ == 0.0 and same.joint.shape == (1, plain.grid.size)
    with pytest.raises(ValueError, match="answer_bias_sd"):
        BandSettings(answer_bias_sd=-0.1)
    with pytest.raises(ValueError, match="lean"):
        est[0.6].post = plain.post
