"""The ada controller's period: it learns this person from the first answer (a vote from
each valid variable), fuses verdict and answer into one band estimate, trusts verdicts as
far as they agreed with the person, and moves within the bridge's rule."""

from __future__ import annotations

import math

import numpy as np

from services.state_estimator.ada import AdaController, signed_strength
from services.state_estimator.methods import make

LEVELS = (1, 7)


def _fitted(method: str = "kalda", vote: bool = True):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 4))
    y = np.where(X[:, 0] + 0.5 * X[:, 1] > 0, "harder", "easier")
    return make(method, vote=vote).fit(X, y)


def test_a_vote_learns_from_the_valid_variables_of_a_partial_row() -> None:
    ctl = AdaController(_fitted(), LEVELS, start=4)
    x = np.array([1.5, 0.2, np.nan, np.nan])
    assert ctl.learn(x, "harder") and ctl.updates == 1 and ctl.voter_updates == 2
    assert list(ctl.model.voter_updates_) == [1, 1, 0, 0]
    assert not ctl.learn(x, "same") and not ctl.learn(np.full(4, np.nan), "easier")
    multi = AdaController(_fitted(vote=False), LEVELS)
    assert not multi.learn(x, "harder")  # a multivariate model: complete rows only
    assert multi.learn(np.array([1.5, 0.2, 0.1, 0.0]), "harder") and multi.updates == 1


def test_learning_changes_this_persons_copy_only() -> None:
    base = _fitted()
    before = [e.weights_.copy() for e in base.estimators_]
    ctl = AdaController(base, LEVELS)
    for _ in range(5):
        ctl.learn(np.array([-2.0, -1.0, 0.0, 0.0]), "harder")  # against the training rule
    assert all(np.array_equal(b, e.weights_) for b, e in zip(before, base.estimators_, strict=True))
    changed = [not np.array_equal(b, e.weights_)
               for b, e in zip(before, ctl.model.estimators_, strict=True)]  # fmt: skip
    assert changed[0] and changed[1]


def test_verdicts_that_contradict_the_person_lose_their_pull() -> None:
    """A person whose answers always contradict the physiology: agreement 0, the
    verdicts' reliability falls below a coin's, and the person's "easier" takes the
    level down, never more than max_step at a time."""
    ctl = AdaController(_fitted(), LEVELS, start=4)
    level = 4
    too_easy = np.array([2.0, 1.0, 0.0, 0.0])  # the model says "too easy"
    for _ in range(7):
        v = ctl.classify(too_easy)
        assert v is not None and signed_strength(v) > 0
        move = ctl.period(level, v, "easier", too_easy, options=("harder", "easier"))
        assert abs(move.level - level) <= 2 and LEVELS[0] <= move.level <= LEVELS[1]
        level = move.level
    assert ctl.agreement == 0.0 and ctl.band.reliability_ < 0.5 and level <= 2


def test_no_verdict_still_uses_the_answer_and_a_vote_classifies_what_it_has() -> None:
    ctl = AdaController(_fitted(), LEVELS, start=4)
    assert ctl.classify(np.full(4, np.nan)) is None
    v = ctl.classify(np.array([2.0, np.nan, np.nan, np.nan]))
    assert v is not None and v.decision > 0
    move = ctl.period(4, None, "harder")
    assert move.level >= 4 and math.isnan(move.strength)
    multi = AdaController(_fitted(vote=False), LEVELS)
    assert multi.classify(np.array([1.0, np.nan, 0, 0])) is None


def test_a_weak_verdict_says_the_band_is_near_and_a_comparator_ignores_it() -> None:
    """Read graded (ada's default), a weak verdict (|soft| 0.02) at 4 is evidence that the
    band is near 4: P(4 in band) rises and the level stays. Read as a comparator it is
    too close to call: no evidence, and three "harder" at 4 with it take the level up."""
    from dataclasses import replace

    from services.state_estimator.ada import ADA_BAND
    from services.state_estimator.verdict import Verdict

    weak = Verdict(decision=1.0, votes=np.zeros(0), soft=0.02, confidence=0.02, delta=0)
    ctl = AdaController(_fitted(), LEVELS, start=4)
    before = ctl.band.p_in_band(4)
    assert ctl.period(4, weak, None).level == 4 and ctl.band.verdicts_ == 1
    assert ctl.band.p_in_band(4) > before + 0.05
    comparator = replace(ADA_BAND, verdict_scale=0.0, verdict_edge=0.25)
    ctl = AdaController(_fitted(), LEVELS, start=4, band=comparator)
    assert ctl.period(4, weak, None).level == 4  # no evidence either way: stay
    assert ctl.band.verdicts_ == 0
    ctl = AdaController(_fitted(), LEVELS, start=4, band=comparator)
    for _ in range(3):
        move = ctl.period(4, weak, "harder", options=("harder", "easier"))
    assert move.level > 4  # three "harder" at 4 and no strong verdict: up


def test_the_balls_locate_the_band_between_two_levels() -> None:
    """With no verdict and the same answers ("harder" at 4, "easier" at 5), a person who
    placed most balls at 5 is kept at 5 and one who placed few is taken back to 4: the
    performance reading decides what the answers cannot."""
    options = ("harder", "easier")
    kept = {}
    for name, at5 in (("strong", (32, 24, 16)), ("weak", (32, 14, 4))):
        ctl = AdaController(_fitted(), LEVELS, start=4)
        ctl.period(4, None, "harder", options=options, performance=(32, 30, 24))
        kept[name] = ctl.period(5, None, "easier", options=options, performance=at5).level
    assert kept == {"strong": 5, "weak": 4}


def test_the_service_hands_ada_the_games_counts() -> None:
    """features/performance (the bridge's balls and percentages) → (balls, caught, placed);
    none without a game performance or with an inconsistent one."""
    from common import messages as m
    from services.state_estimator.service import COMPACT_NAMES, _counts, _Period

    names = ["level", "balls", "caught_pct", "placed_of_caught_pct", "caught_placed_pct"]

    def period(values: list[float], valid: list[bool] | None = None) -> _Period:
        fv = m.FeatureVector(
            family="performance", window="period", period=1, t_start_ns=0, t_end_ns=1,
            names=names, values=values, valid=valid or [True] * 5,
        )  # fmt: skip
        return _Period(period=1, difficulty=4, game=fv)

    p = period([4.0, 32.0, 75.0, 66.6667, 50.0])
    assert _counts(p) == (32, 24, 16)
    assert _counts(_Period(period=1, difficulty=4)) is None
    assert _counts(period([4.0, 32.0, 75.0, 0.0, 80.0])) is None  # placed > caught
    assert _counts(period([4.0, 32.0, 75.0, 66.0, 50.0], [True, False, True, True, True])) is None
    assert "balls" in COMPACT_NAMES
