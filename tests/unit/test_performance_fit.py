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
    p_h = float(est.answer_likelihood(level, "harder", options).reshape(-1)[i])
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
    p_answer = est.answer_likelihood(r.level, "easier", BINARY).reshape(-1)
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

                def answered(period: int, level: int, row: Any, answer: Any, *a: Any,
                             _p: Any = propose, _b: Any = box, _s: Any = session,
                             **k: Any) -> Any:  # fmt: skip
                    mm = _b["m"]
                    _s.append(PeriodReading(level, mm.balls, mm.caught, mm.placed, answer, BINARY))
                    return _p(period, level, row, answer, *a, **k)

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


def test_readings_refuse_what_the_answer_model_cannot_read() -> None:
    """Only the two questions exist (all three answers, or harder/easier); a level is a
    number; levels outside the game are refused with the session and period."""
    for options in (("harder",), ("harder", "same"), ("easier", "same"), ("harder", "sooner")):
        with pytest.raises(ValueError, match="options"):
            PeriodReading(3, 10, 4, 2, None, options)
    with pytest.raises(ValueError, match="level"):
        PeriodReading("3", 10, 4, 2)  # type: ignore[arg-type]
    ok = PeriodReading(9, 10, 4, 2, "harder", BINARY)
    with pytest.raises(ValueError, match=r"session 1, period 2: level 9 outside the game's 1\.\.7"):
        fit_curve([[PeriodReading(3, 10, 4, 2, "harder", BINARY), ok]], LEVELS)
    assert fit_curve([[ok, ok]], (1, 10)).sessions == 1  # a 1..10 game has a level 9


def test_the_labs_spread_of_bands_is_fitted() -> None:
    """The EM prior over band centres puts its mass where this lab's bands are (all
    within 3-5 here; a flat prior over the grid has 31 % there) and makes the sessions
    more likely than the flat prior does."""
    from common.performance_fit import _fit_settings, _Sessions

    rng = np.random.default_rng(6)
    est = BandEstimate(LEVELS)
    sessions = []
    for _ in range(30):
        L, level, s = rng.uniform(3.0, 5.0), int(rng.integers(2, 7)), []
        for _t in range(6):
            d = np.array(level - L)
            c = int(rng.binomial(30, SHIPPED.probability(SHIPPED.catch, d)))
            p = int(rng.binomial(c, SHIPPED.probability(SHIPPED.place, d)))
            s.append(PeriodReading(level, 30, c, p, _answer(est, L, level, BINARY, rng), BINARY))
            level = int(np.clip(level + rng.integers(-1, 2), *LEVELS))
        sessions.append(s)
    data = _Sessions(sessions, LEVELS, _fit_settings(None, LEVELS))
    log_balls = data.log_balls(SHIPPED)
    prior = data.band_prior(log_balls)
    inside = (data.grid >= 2.8) & (data.grid <= 5.2)
    assert math.isclose(float(prior.sum()), 1.0) and prior.min() > 0
    assert float(prior[inside].sum()) > 0.8 > 0.31 > float(inside.mean()) - 0.01
    assert data.log_evidence(log_balls, prior) > data.log_evidence(log_balls) + 5


def test_a_curve_for_another_game_or_an_unwritable_file_is_refused(tmp_path: Path) -> None:
    curve = PerformanceCurve.packaged((1, 10))
    assert curve.catch[1] == pytest.approx(SHIPPED.catch[1] * 1.5)
    assert curve.shifted(0.5).place[1] == pytest.approx(curve.place[1] + 0.5)
    curve.save(tmp_path / "ten.json", levels=[1, 10], catch="not this")
    assert PerformanceCurve.load(tmp_path / "ten.json", (1, 10)) == curve  # meta cannot override
    with pytest.raises(ValueError, match=r"ten\.json.*levels 1\.\.10, not 1\.\.7"):
        PerformanceCurve.load(tmp_path / "ten.json", (1, 7))
    with pytest.raises(ValueError, match=r"nodir.*No such file"):
        curve.save(tmp_path / "nodir" / "c.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON object"):
        PerformanceCurve.load(tmp_path / "list.json")
    (tmp_path / "bool.json").write_text('{"catch": [true, 0, 1], "place": [0.8, 0, 1]}')
    with pytest.raises(ValueError, match="numbers"):
        PerformanceCurve.load(tmp_path / "bool.json")


def test_sessions_are_read_from_a_recording(tmp_path: Path) -> None:
    """Per task period of an MCAP recording: the PeriodStart's level, the game's balls of
    the period window and the answer with its options; a period number that starts again
    is another session; rest periods and other keys are not periods. An answer outside its
    options names the file and period; a file that is not a recording, or a session
    announcing other levels, is refused."""
    from common import messages as m
    from services.offline.fit_performance import sessions_from_mcap
    from services.recorder.mcap_writer import McapRecorder

    names = ["level", "balls", "caught_pct", "placed_of_caught_pct", "caught_placed_pct"]

    def perf(period: int, balls: int, caught: int, placed: int) -> m.FeatureVector:
        values = [4.0, balls, 100 * caught / balls, 100 * placed / max(caught, 1),
                  100 * placed / balls]  # fmt: skip
        return m.FeatureVector(family="performance", window="period", t_start_ns=0,
                               t_end_ns=1, names=names, values=values, valid=[True] * 5,
                               period=period)  # fmt: skip

    def record(path: Path, msgs: list[tuple[str, m.Message]]) -> Path:
        rec = McapRecorder(path, metadata={"station": "s1", "prefix": "mimics"})
        for t, (key, msg) in enumerate(msgs):
            rec.write(f"mimics/s1/{key}", m.encode(msg), 1_000 + t)
        rec.finish()
        return path

    ev = "game/events"
    msgs: list[tuple[str, m.Message]] = [
        (ev, m.PeriodStart(period=0, kind="rest", difficulty=4, duration_s=60.0)),
        (ev, m.PeriodStart(
            period=1, kind="task", difficulty=4, duration_s=60.0, level_min=1, level_max=7
        )),
        ("features/performance", perf(1, 30, 21, 12)),
        ("features/physio", perf(1, 10, 1, 1)),  # another key: not the game's balls
        (ev, m.PreferenceAnswer(period=1, answer="harder", options=["harder", "easier"])),
        (ev, m.PeriodStart(period=2, kind="task", difficulty=6, duration_s=60.0)),
        ("features/performance", perf(2, 34, 9, 2)),
        (ev, m.PeriodStart(period=1, kind="task", difficulty=3, duration_s=60.0)),  # again
        (ev, m.PreferenceAnswer(period=1, answer="same")),
    ]
    got = sessions_from_mcap(record(tmp_path / "a.mcap", msgs), (1, 7))
    assert got == [
        [PeriodReading(4.0, 30, 21, 12, "harder", BINARY), PeriodReading(6.0, 34, 9, 2)],
        [PeriodReading(3.0, 0, 0, 0, "same")],
    ]
    with pytest.raises(ValueError, match=r"levels 1\.\.7, not 1\.\.10"):
        sessions_from_mcap(tmp_path / "a.mcap", (1, 10))
    lapse = m.PreferenceAnswer(period=1, answer="same", options=["harder", "easier"])
    bad = [*msgs[:2], (ev, lapse)]
    with pytest.raises(ValueError, match=r"b\.mcap, period 1: answer 'same' is not one of"):
        sessions_from_mcap(record(tmp_path / "b.mcap", bad))
    (tmp_path / "c.mcap").write_bytes(b"not a recording at all")
    with pytest.raises(ValueError, match=r"c\.mcap: no readable record"):
        sessions_from_mcap(tmp_path / "c.mcap")
