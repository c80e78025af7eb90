"""The band estimate: answers and verdicts are readings of one band; the posterior finds a
simulated person's band from binary answers, learns how far to trust the verdicts, and
sizes its moves by its confidence."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from common.band import BandEstimate, BandSettings, blur_rows

LEVELS = (1, 7)
BINARY = ("harder", "easier")


def _person(L: float, level: float, rng: np.random.Generator, w: float = 0.67) -> str:
    """A binary answer from the estimate's own model (a person whose band is at L)."""
    est = BandEstimate(LEVELS)
    est.grid = np.array([L])
    est.post = np.array([1.0])
    p_h = float(est.answer_likelihood(level, "harder", BINARY).ravel()[0])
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
    assert plain.bias_ == 0.0 and same.joint.shape == (1, 1, 1, plain.grid.size)
    with pytest.raises(ValueError, match="answer_bias_sd"):
        BandSettings(answer_bias_sd=-0.1)
    with pytest.raises(ValueError, match="lean"):
        est[0.6].post = plain.post


# -- the performance reading ------------------------------------------------------------


def _balls(curve: Any, delta: float, n: int, rng: np.random.Generator) -> tuple[int, int, int]:
    from common.band import PerformanceCurve

    pc = float(PerformanceCurve.probability(curve.catch, np.array([delta]))[0])
    pp = float(PerformanceCurve.probability(curve.place, np.array([delta]))[0])
    caught = int(rng.binomial(n, pc))
    return n, caught, int(rng.binomial(caught, pp))


def test_performance_likelihood_is_the_binomial_of_catching_then_placing() -> None:
    """The reading's log-likelihood over the grid equals scipy's binomial pmfs: caught of
    the balls, placed of the caught (an outside reference for the per-ball model)."""
    from scipy.stats import binom

    from common.band import PerformanceCurve

    b = BandEstimate(LEVELS)
    prior = b.post.copy()
    assert b.observe_performance(4, 30, 21, 12)
    curve = b.settings.performance
    delta = 4 - b.grid
    pc = PerformanceCurve.probability(curve.catch, delta)
    pp = PerformanceCurve.probability(curve.place, delta)
    like = binom.pmf(21, 30, pc) * binom.pmf(12, 21, pp)
    want = prior * like / (prior * like).sum()
    np.testing.assert_allclose(b.post, want, rtol=1e-9, atol=1e-12)
    assert b.performances_ == 1


def test_performance_locates_the_centre_between_two_levels_where_answers_cannot() -> None:
    """Centres 4.2 and 4.8 give the same answers at 4 and 5; their balls at 5 differ, and
    the estimate's best level follows the centre (4 for 4.2, 5 for 4.8) in most draws."""
    right = {4.2: 0, 4.8: 0}
    for centre, want in ((4.2, 4), (4.8, 5)):
        for seed in range(40):
            rng = np.random.default_rng(seed)
            b = BandEstimate(LEVELS, start=4)
            for level in (4, 5):
                b.observe_answer(level, "harder" if level < centre else "easier", BINARY)
                counts = _balls(b.settings.performance, level - centre, 32, rng)
                b.observe_performance(level, *counts)
            right[centre] += int(b.best_level(5) == want)
    assert right[4.2] >= 32 and right[4.8] >= 32, right


def test_a_persons_performance_offset_is_learnt_from_their_answers() -> None:
    """A person who plays as if every level were 0.8 harder, and whose answers say where
    their band is: with an offset axis the estimate's centre follows the answers (and
    finds the offset's sign); taken at its word, the performance drags it away."""
    centre, shift = 4.5, 0.8
    with_off = BandEstimate(LEVELS, BandSettings(perf_offset_sd=0.4), start=4)
    plain = BandEstimate(LEVELS, start=4)
    rng = np.random.default_rng(3)
    for level in (4, 5, 4, 5, 4, 5, 4, 5):
        counts = _balls(plain.settings.performance, level - centre + shift, 32, rng)
        ans = "harder" if level < centre else "easier"
        for est in (with_off, plain):
            est.observe_answer(level, ans, BINARY)
            est.observe_performance(level, *counts)
    assert with_off.offset_ > 0.3
    assert abs(with_off.mean_ - centre) < abs(plain.mean_ - centre)
    assert abs(with_off.mean_ - centre) < 0.35


def test_performance_counts_are_checked() -> None:
    from common.band import performance_counts

    b = BandEstimate(LEVELS)
    assert not b.observe_performance(4, 0, 0, 0)  # no balls: no evidence
    for bad in ((10, 11, 0), (10, 5, 6), (-1, 0, 0), (10.0, 5, 2), (True, 0, 0)):
        with pytest.raises(ValueError):
            b.observe_performance(4, *bad)  # type: ignore[arg-type]
    assert performance_counts(32, 75.0, 50.0) == (32, 24, 16)
    assert performance_counts(math.nan, 75.0, 50.0) is None
    assert performance_counts(0, math.nan, math.nan) is None
    assert performance_counts(10, 50.0, 60.0) is None  # more placed than caught
    from common.band import counts_of

    named = {"balls": 32.0, "caught_pct": 75.0, "caught_placed_pct": 50.0, "level": 4.0}
    assert counts_of(named) == (32, 24, 16)
    assert counts_of({"caught_pct": 75.0, "caught_placed_pct": 50.0}) is None  # no balls


def test_the_performance_curve_is_recovered_from_simulated_balls() -> None:
    """PerformanceCurve.fit on balls drawn from a known curve gives that curve back."""
    from common.band import PerformanceCurve

    true = PerformanceCurve(catch=(0.9, 1.1, 0.5), place=(0.75, 0.6, 0.45))
    rng = np.random.default_rng(0)
    delta = rng.uniform(-2.5, 2.5, 600)
    counts = [_balls(true, d, 30, rng) for d in delta]
    fit = PerformanceCurve.fit(delta, *zip(*counts, strict=True))
    np.testing.assert_allclose(fit.catch, true.catch, atol=0.06)
    np.testing.assert_allclose(fit.place, true.place, atol=0.08)
    with pytest.raises(ValueError, match="placed <= caught"):
        PerformanceCurve.fit([0, 1, 2], [10, 10, 10], [5, 5, 5], [6, 1, 1])


def test_the_shipped_performance_curve_is_the_simulated_games() -> None:
    """PerformanceCurve's defaults are a fit to the family's training models in the
    simulated ball game: a fresh sample of them (other people, the protocol's random
    moves, 120 periods) fits a curve whose P(placed) at the band's edges and centre lies
    within 0.06 of the shipped one's (about 0.17 levels at the curve's slope; the
    sample's own noise is about half that)."""
    from common.band import PerformanceCurve
    from common.sim.family import TRAINING_MODELS
    from services.offline import evaluate_loop as el

    cfg = el.LoopConfig(populations=("subacute",), n_subjects=2, controllers=("protocol",),
                        seed=77, models=TRAINING_MODELS, start_levels=(2, 5))  # fmt: skip
    rows: list[tuple[float, int, int, int]] = []
    for model in TRAINING_MODELS:
        for start in (2, 5):
            for i in range(2):
                run = el._SessionRun("subacute_stroke", i, "protocol", cfg, model, start)
                task = run.station.task

                def measured(p: int, level: int, d: float, _task: Any = task) -> Any:
                    m = _task(p, level, d)
                    rows.append((m.challenge, m.balls, m.caught, m.placed))
                    return m

                run.station.task = measured  # type: ignore[method-assign]
                run.play()
    fit = PerformanceCurve.fit(*zip(*rows, strict=True))
    shipped = PerformanceCurve()
    delta = np.array([-0.67, 0.0, 0.67])

    def placed(c: PerformanceCurve) -> np.ndarray:
        return c.probability(c.catch, delta) * c.probability(c.place, delta)

    assert len(rows) == 120
    np.testing.assert_allclose(placed(fit), placed(shipped), atol=0.06)
    off = PerformanceCurve(catch=shipped.catch, place=(0.782, 0.642 + 0.5, 0.557))
    assert np.abs(placed(fit) - placed(off)).max() > 0.06  # half a level off is caught


def test_settings_for_another_game_scale_every_length() -> None:
    """BandSettings.for_levels: a 1..10 game's lengths are the 1..7 game's × 1.5 (band,
    edges, drift, grid, lean and offset priors, the curve's midpoints and slopes); the
    lapses, the verdicts' trust and the curve's ceilings are not lengths and stay; a curve
    given is taken as it is."""
    from common.band import PerformanceCurve

    base = BandSettings(answer_bias_sd=0.5, perf_offset_sd=0.4)
    ten = base.for_levels((1, 10))
    for name in ("half_width", "edge", "drift", "verdict_edge", "margin", "resolution",
                 "answer_bias_sd", "perf_offset_sd", "verdict_width"):  # fmt: skip
        assert getattr(ten, name) == pytest.approx(1.5 * getattr(base, name)), name
    for name in ("lapse", "verdict_prior", "verdict_prior_n", "hold", "verdict_scale",
                 "verdict_noise"):  # fmt: skip
        assert getattr(ten, name) == getattr(base, name), name
    c, t = base.performance, ten.performance
    assert t.catch == pytest.approx((c.catch[0], 1.5 * c.catch[1], 1.5 * c.catch[2]))
    assert t.place == pytest.approx((c.place[0], 1.5 * c.place[1], 1.5 * c.place[2]))
    assert base.for_levels((1, 7)) == base
    lab = PerformanceCurve(catch=(0.9, 3.0, 0.8), place=(0.8, 2.0, 0.9))
    assert base.for_levels((1, 10), lab).performance == lab
    with pytest.raises(ValueError, match="low < high"):
        base.for_levels((5, 5))


# -- graded verdicts ------------------------------------------------------------------

GRADED = BandSettings(
    answer_bias_sd=0.5, perf_offset_sd=0.4, verdict_scale=0.51, verdict_width=1.26,
    verdict_noise=0.15, resolution=0.1,  # a coarser grid than ada's: the tests' time
)  # fmt: skip


def _vote(L: float, level: float, rng: np.random.Generator, gain: float = 1.0) -> float:
    """A soft vote from the graded model (a person whose band is at L)."""
    s = GRADED
    return gain * s.verdict_scale * math.tanh((L - level) / s.verdict_width) + float(
        rng.normal(0.0, 0.05)
    )


def test_a_graded_verdict_is_a_gaussian_reading_of_the_gain_curve() -> None:
    """One graded verdict on a flat prior: the joint over (gain, centre) is the prior
    times scipy's normal pdf of the vote about g a tanh((L - level)/c) (an outside
    reference), and the uniform density on [-1, 1] at gain 0; the hold does not apply (a
    weak vote is evidence too); NaN is none."""
    from scipy.stats import norm

    from common.band import VERDICT_GAIN_MEAN, VERDICT_GAIN_SD

    s = BandSettings(verdict_scale=0.5, verdict_width=1.2, verdict_noise=0.2)
    b = BandEstimate(LEVELS, s)
    assert b.observe_verdict(4, 0.03)  # below the comparator's hold: still a reading
    g, L = b.gain[:, None], b.grid[None, :]
    want = norm.pdf(0.03, g * 0.5 * np.tanh((L - 4) / 1.2), 0.2)
    want[0] = 0.5  # gain 0: the verdicts say nothing, any vote in [-1, 1] as likely
    want *= norm.pdf(b.gain, VERDICT_GAIN_MEAN, VERDICT_GAIN_SD)[:, None]
    np.testing.assert_allclose(b.joint[:, 0, 0, :], want / want.sum(), rtol=1e-9)
    assert b.verdicts_ == 1 and not b.observe_verdict(4, math.nan) and b.verdicts_ == 1
    before = b.joint.copy()
    assert not b.observe_verdict(4, 3.0) and not b.observe_verdict(4, -1e9)  # not a vote
    np.testing.assert_array_equal(b.joint, before)
    assert BandEstimate(LEVELS).gain.size == 1  # the comparator has no gain axis
    with pytest.raises(ValueError, match="verdict_scale"):
        BandSettings(verdict_scale=-0.1)
    with pytest.raises(ValueError, match="verdict_noise"):
        BandSettings(verdict_noise=0.0)


def test_graded_verdicts_tell_a_lean_in_the_answers_from_an_offset_in_the_balls() -> None:
    """Two people whose answers and balls disagree the same way: one whose answers lean
    (asks for easier 0.6 levels early), one whose balls are offset (plays as if every
    level were 0.6 harder). Answers and balls alone cannot tell them apart; graded
    verdicts that locate the band can. Over 12 draws of each: the centre's error is
    under 0.6 of the comparator reading's, and the wrong axis takes less of the
    disagreement (the offset person gets less of a lean, the lean person no offset)."""
    L, amount = 4.4, 0.6
    comparator = BandSettings(answer_bias_sd=0.5, perf_offset_sd=0.4, resolution=0.1)
    res: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    for seed in range(12):
        for who in ("lean", "offset"):
            lean, offset = (amount, 0.0) if who == "lean" else (0.0, amount)
            ests = {"graded": BandEstimate(LEVELS, GRADED, start=4),
                    "comparator": BandEstimate(LEVELS, comparator, start=4)}  # fmt: skip
            rng = np.random.default_rng(seed)
            for level in (3, 4, 5, 4, 5, 4, 3, 4, 5, 4):
                ans = _person(L - lean, level, rng)
                balls = _balls(GRADED.performance, level - L + offset, 32, rng)
                vote = _vote(L, level, rng)
                for b in ests.values():
                    b.next_period()
                    b.observe_answer(level, ans, BINARY)
                    b.agree(vote, ans)
                    b.observe_verdict(level, vote)
                    b.observe_performance(level, *balls)
            for name, b in ests.items():
                res.setdefault((name, who), []).append((abs(b.mean_ - L), b.bias_, b.offset_))
    m = {k: np.mean(v, axis=0) for k, v in res.items()}  # (|error|, lean, offset)
    for who in ("lean", "offset"):
        assert m["graded", who][0] < 0.6 * m["comparator", who][0], m
    assert m["graded", "lean"][1] > 0.3 and m["graded", "offset"][2] > 0.45, m
    assert abs(m["graded", "lean"][2]) < min(0.1, abs(m["comparator", "lean"][2])), m
    assert abs(m["graded", "offset"][1]) < min(0.2, abs(m["comparator", "offset"][1])), m


def test_verdicts_that_do_not_follow_the_challenge_lose_their_gain() -> None:
    """A person whose signals do not respond (votes about 0 wherever they play): the
    answers and balls locate the band, the gain goes to about 0, and the weak votes
    far from the band do not drag the centre to where they were cast."""
    L = 5.0
    b = BandEstimate(LEVELS, GRADED, start=4)
    rng = np.random.default_rng(5)
    for level in (2, 3, 2, 7, 6, 7, 5, 4, 6, 5):
        b.next_period()
        b.observe_answer(level, _person(L, level, rng), BINARY)
        b.observe_verdict(level, _vote(L, level, rng, gain=0.0))
        b.observe_performance(level, *_balls(GRADED.performance, level - L, 32, rng))
    assert b.verdict_gain_ < 0.35
    assert abs(b.mean_ - L) < 0.3


@pytest.mark.parametrize("sd", [0.3, 2.4, 6.0, 400.0])
def test_blur_rows_is_a_reflected_gaussian_convolution(sd):
    """Against numpy: each row reflect-padded (``d c b | a b c d``) and convolved with the
    normalised Gaussian (4 SD wide, at most the row's length)."""
    rows = np.random.default_rng(3).random((5, 23))
    n = rows.shape[1]
    half = min(int(np.ceil(4 * sd)), n - 1)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sd) ** 2)
    k /= k.sum()
    want = np.array([np.convolve(np.pad(r, half, mode="reflect"), k, mode="valid") for r in rows])
    got = blur_rows(rows, sd)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
