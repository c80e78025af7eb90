"""A lab's performance curve from sessions where nobody knows the band: the marginal
likelihood is the band estimate's, an outside sum checks it, the fit finds a curve it
was not given, and the files and tables are read with clear errors."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import binom

from common.band import BandEstimate, BandSettings, PerformanceCurve
from common.performance_fit import PeriodReading, fit_curve, sessions_log_evidence

LEVELS = (1, 7)
BINARY = ("harder", "easier")
SHIPPED = PerformanceCurve()


def _answer(est: BandEstimate, L: float, level: int, options: tuple[str, ...],
            rng: np.random.Generator) -> str:  # fmt: skip
    """A forced choice from the band estimate's own answer model, for a band at ``L``."""
    i = int(np.argmin(np.abs(est.grid - L)))
    p_h = float(est._answer_likelihood(level, "harder", options).reshape(-1)[i])
    return "harder" if rng.random() < p_h else "easier"


def _sessions(curve: PerformanceCurve, n: int, seed: int) -> list[list[PeriodReading]]:
    """People with bands anywhere in the game, answering as the model says, their balls
    from ``curve``; the level moves at random as in the study's data collection."""
    rng = np.random.default_rng(seed)
    est = BandEstimate(LEVELS)
    out = []
    for _ in range(n):
        L, level, session = rng.uniform(1.5, 6.5), int(rng.integers(1, 8)), []
        for _t in range(6):
            d = np.array(level - L)
            c = int(rng.binomial(30, curve.probability(curve.catch, d)))
            p = int(rng.binomial(c, curve.probability(curve.place, d)))
            answer = _answer(est, L, level, BINARY, rng)
            session.append(PeriodReading(level, 30, c, p, answer, BINARY))
            level = int(np.clip(level + rng.integers(-2, 3), *LEVELS))
        out.append(session)
    return out


def _placed(c: PerformanceCurve, delta: np.ndarray) -> np.ndarray:
    return c.probability(c.catch, delta) * c.probability(c.place, delta)


def test_the_evidence_is_the_band_estimates_forward_filter() -> None:
    """The fit's vectorised marginal likelihood equals BandEstimate.log_evidence_ of the
    same readings taken one by one (sessions of different lengths, a missing answer, a
    period without balls, both kinds of question)."""
    s = _sessions(SHIPPED, 3, seed=1)
    s[1] = s[1][:4]
    s[1][2] = replace(s[1][2], answer=None)
    s[2][3] = PeriodReading(s[2][3].level, 0, 0, 0, "same", ("harder", "same", "easier"))
    settings = BandSettings()
    total = 0.0
    for session in s:
        est = BandEstimate(LEVELS, settings)
        for t, r in enumerate(session):
            if t:
                est.next_period()
            if r.answer is not None:
                est.observe_answer(r.level, r.answer, r.options)
            est.observe_performance(r.level, r.balls, r.caught, r.placed)
        total += est.log_evidence_
    assert math.isclose(sessions_log_evidence(s, SHIPPED, LEVELS, settings), total, rel_tol=1e-9)


def test_one_periods_evidence_is_the_sum_over_bands_of_binomials() -> None:
    """Outside reference: for one period, the evidence is Σ_L prior(L) P(answer | L)
    Binom(caught; balls, p_c) Binom(placed; caught, p_p), with scipy's binomial."""
    r = PeriodReading(4, 25, 17, 9, "easier", BINARY)
    est = BandEstimate(LEVELS)
    grid = est.grid
    delta = r.level - grid
    pc = SHIPPED.probability(SHIPPED.catch, delta)
    pp = SHIPPED.probability(SHIPPED.place, delta)
    p_answer = est._answer_likelihood(r.level, "easier", BINARY).reshape(-1)
    like = p_answer * binom.pmf(r.caught, r.balls, pc) * binom.pmf(r.placed, r.caught, pp)
    # the filter's likelihood leaves out the binomial coefficients: the same for every curve
    coef = math.comb(r.balls, r.caught) * math.comb(r.caught, r.placed)
    expected = math.log(float(np.mean(like)) / coef)
    assert math.isclose(sessions_log_evidence([[r]], SHIPPED), expected, rel_tol=1e-9)


def test_the_fit_finds_a_curve_it_was_not_given() -> None:
    """Sessions from a game 0.6 levels harder than the packaged curve (and other ceilings
    and slopes), nobody's band known: the six-parameter fit, started from the packaged
    curve, recovers the true P(placed) at the band's edges and centre within 0.05, where
    the packaged curve is off by more than 0.1; the packaged curve is rejected."""
    true = PerformanceCurve(
        catch=(0.92, SHIPPED.catch[1] - 0.6, 0.45), place=(0.85, SHIPPED.place[1] - 0.6, 0.6)
    )
    coarse = replace(BandSettings(), resolution=0.1)  # half the grid: twice as fast
    fit = fit_curve(_sessions(true, 80, seed=2), LEVELS, coarse, free="all")
    delta = np.array([-0.67, 0.0, 0.67])
    assert np.abs(_placed(SHIPPED, delta) - _placed(true, delta)).max() > 0.1
    np.testing.assert_allclose(_placed(fit.curve, delta), _placed(true, delta), atol=0.05)
    assert fit.log_likelihood > fit.start_log_likelihood and fit.p_value < 1e-6
    assert fit.sessions == 80 and fit.periods == 480 and fit.answered == 480
    assert fit.shift("catch") < -0.3 and fit.shift("place") < -0.3 and fit.parameters == 6


def test_a_shift_is_found_from_few_sessions_and_none_is_not_invented() -> None:
    """The default fit moves the packaged curve by one number: 15 sessions of a game 0.5
    levels easier give the shift within 3 standard errors (about a quarter of a level
    each, from the profile's curvature) and reject the packaged curve; 40 sessions of the
    packaged game give no shift beyond its error and do not reject it (the likelihood-ratio
    test, one degree of freedom, checked against scipy's χ²)."""
    from scipy.stats import chi2

    easier = PerformanceCurve(
        catch=(SHIPPED.catch[0], SHIPPED.catch[1] + 0.5, SHIPPED.catch[2]),
        place=(SHIPPED.place[0], SHIPPED.place[1] + 0.5, SHIPPED.place[2]),
    )
    fit = fit_curve(_sessions(easier, 15, seed=3), LEVELS)
    assert fit.free == "shift" and fit.parameters == 1
    assert fit.shift("catch") == pytest.approx(fit.shift("place"))
    assert fit.curve.catch[0] == SHIPPED.catch[0] and fit.curve.place[2] == SHIPPED.place[2]
    assert 0.1 < fit.shift_se < 0.4 and abs(fit.shift("catch") - 0.5) < 3 * fit.shift_se
    assert fit.p_value < 0.01
    stat = 2 * (fit.log_likelihood - fit.start_log_likelihood)
    assert math.isclose(fit.p_value, float(chi2.sf(stat, 1)), rel_tol=1e-9)
    null = fit_curve(_sessions(SHIPPED, 40, seed=4), LEVELS)
    assert abs(null.shift("catch")) < 3 * null.shift_se < 0.5 and null.p_value > 0.05
    with pytest.raises(ValueError, match="free"):
        fit_curve(_sessions(SHIPPED, 1, seed=4), LEVELS, free="some")


def test_a_lab_game_harder_for_everyone_fitted_from_its_sessions() -> None:
    """The simulated game with every person playing a reference level worse than the
    packaged curve says (training models, the protocol's random moves, binary answers):
    the packaged curve shifted by the fit from answers and balls alone comes within 0.1 of
    the six-parameter fit that knows each period's challenge (PerformanceCurve.fit, which
    only a simulation can do), less than half the packaged curve's distance from it;
    both lie well below the packaged curve, which the sessions reject."""
    import msgspec

    from common.sim.family import TRAINING_MODELS
    from services.offline import evaluate_loop as el

    cfg = el.LoopConfig(populations=("subacute",), n_subjects=1, controllers=("protocol",),
                        seed=78, models=TRAINING_MODELS, start_levels=(2, 4, 6),
                        answers="binary")  # fmt: skip
    known: list[tuple[float, int, int, int]] = []
    sessions: list[list[PeriodReading]] = []
    real = el._subject_params

    def harder(*a: Any, **k: Any) -> Any:
        p = real(*a, **k)
        return msgspec.structs.replace(p, perf_shift=p.perf_shift + 1.0)

    el_params = pytest.MonkeyPatch()
    el_params.setattr(el, "_subject_params", harder)
    try:
        for model in TRAINING_MODELS:
            for start in (2, 4, 6):
                run = el._SessionRun("subacute_stroke", 0, "protocol", cfg, model, start)
                task, propose, session = run.station.task, run._propose, []
                box: dict[str, Any] = {}

                def measured(p: int, level: int, d: float, _t: Any = task, _b: Any = box) -> Any:
                    _b["m"] = mm = _t(p, level, d)
                    known.append((mm.challenge, mm.balls, mm.caught, mm.placed))
                    return mm

                def answered(level: int, row: Any, answer: Any, *a: Any, _p: Any = propose,
                             _b: Any = box, _s: Any = session, **k: Any) -> Any:  # fmt: skip
                    mm = _b["m"]
                    _s.append(PeriodReading(level, mm.balls, mm.caught, mm.placed, answer, BINARY))
                    return _p(level, row, answer, *a, **k)

                run.station.task = measured  # type: ignore[method-assign]
                run._propose = answered  # type: ignore[method-assign]
                run.play()
                sessions.append(session)
    finally:
        el_params.undo()
    fit = fit_curve(sessions, LEVELS)  # one shift of the packaged curve
    reference = PerformanceCurve.fit(*zip(*known, strict=True))
    delta = np.array([-0.67, 0.0, 0.67])
    assert len(sessions) == 15 and all(len(s) == 6 for s in sessions)
    off = np.abs(_placed(fit.curve, delta) - _placed(reference, delta)).max()
    packaged_off = np.abs(_placed(SHIPPED, delta) - _placed(reference, delta)).max()
    assert off < 0.1 and off < packaged_off / 2, (off, packaged_off)
    assert (_placed(SHIPPED, delta) - _placed(fit.curve, delta)).min() > 0.1
    assert fit.p_value < 1e-3


def test_sessions_without_answers_or_balls_are_refused_clearly() -> None:
    r = PeriodReading(3, 20, 10, 5)
    with pytest.raises(ValueError, match="no session has an answered period"):
        fit_curve([[r, r]])
    with pytest.raises(ValueError, match="no period has balls"):
        fit_curve([[PeriodReading(3, 0, 0, 0, "harder", BINARY)]])
    with pytest.raises(ValueError, match="placed"):
        PeriodReading(3, 10, 4, 5)
    with pytest.raises(ValueError, match="not one of"):
        PeriodReading(3, 10, 4, 2, "same", BINARY)
    with pytest.raises(ValueError, match="level"):
        PeriodReading(math.nan, 10, 4, 2)


def test_a_curve_file_round_trips_and_bad_files_name_themselves(tmp_path: Path) -> None:
    path = tmp_path / "curve.json"
    curve = PerformanceCurve(catch=(0.9, 0.5, 0.5), place=(0.8, 0.2, 0.6))
    curve.save(path, sessions=3)
    assert PerformanceCurve.load(path) == curve
    assert json.loads(path.read_text())["sessions"] == 3
    with pytest.raises(ValueError, match=r"nope\.json.*no such file"):
        PerformanceCurve.load(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    for text, why in (("{", "bad.json"), ('{"catch": [1, 2, 3]}', "missing 'place'"),
                      ('{"catch": [0.9, 0, -1], "place": [0.8, 0, 1]}', "s > 0"),
                      ('{"catch": [0.9, 0], "place": [0.8, 0, 1]}', r"\[a, m, s\]")):  # fmt: skip
        bad.write_text(text)
        with pytest.raises(ValueError, match=why):
            PerformanceCurve.load(bad)
