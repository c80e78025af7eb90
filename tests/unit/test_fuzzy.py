"""Fuzzy arousal, valence and effort: equal to scikit-fuzzy, sane, honest about missing
inputs, and following the virtual subject's latents and the gdd table's levels."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from common import messages as m
from services.state_estimator.fuzzy import (
    AROUSAL,
    EFFORT,
    INPUT_NAMES,
    SYSTEMS,
    VALENCE,
    FuzzyEstimator,
    Mamdani,
    Rule,
    Term,
    Variable,
    fuzzy_inputs,
)
from tests.bench.fuzzy_validation import gdd_arousal, simulate_person, summary

# scikit-fuzzy (the outside reference) calls np.maximum with 3 positional arguments
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning:skfuzzy")

T0 = 1_700_000_000 * 10**9


def _skfuzzy(system: Mamdani):  # type: ignore[no-untyped-def]
    """The same variables, terms and rules in scikit-fuzzy (min AND, max, centroid)."""
    import skfuzzy.control as ctrl  # test-only (pyproject's test extras)

    def var(v: Variable, cls):  # type: ignore[no-untyped-def]
        x = cls(v.grid, v.name)
        for t in v.terms:
            x[t.name] = t(v.grid)
        return x

    ins = [var(v, ctrl.Antecedent) for v in system.inputs]
    out = var(system.output, ctrl.Consequent)
    out.defuzzify_method = "centroid"
    rules = []
    for r in system.rules:
        when = ins[0][r.when[0]]
        for a, t in zip(ins[1:], r.when[1:], strict=True):
            when = when & a[t]
        rules.append(ctrl.Rule(when, out[r.then]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules)), ins, out


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_each_system_equals_scikit_fuzzy_on_random_inputs(name: str) -> None:
    """Our Mamdani inference gives scikit-fuzzy's crisp output on the same universes,
    terms and rules, to 1e-9, on 400 random inputs, a tenth of them beyond the universes."""
    system = SYSTEMS[name]
    sim, ins, out = _skfuzzy(system)
    rng = np.random.default_rng(0)
    x = np.stack(
        [rng.uniform(v.lo - 0.05 * (v.hi - v.lo), v.hi + 0.05 * (v.hi - v.lo), 400)
         for v in system.inputs], axis=1,
    )  # fmt: skip
    x[:20] = np.round(x[:20], 0)  # some on grid points, where terms meet
    for a, col in zip(ins, x.T, strict=True):
        sim.input[a.label] = col
    sim.compute()  # scikit-fuzzy's array mode: all 400 at once
    ref = np.asarray(sim.output[out.label])
    ours = np.array([system(list(row)) for row in x])
    assert np.max(np.abs(ours - ref)) < 1e-9


def _largest_fall(z: np.ndarray, axis: int) -> float:
    """The largest drop along ``axis`` from any earlier value to a later one."""
    z = np.moveaxis(z, axis, -1)
    return float(np.max(np.maximum.accumulate(z, axis=-1) - z))


def test_outputs_stay_in_their_ranges_and_rise_with_their_inputs() -> None:
    """Outputs in [0, 1] (valence [-1, 1]). More skin conductance or faster breathing:
    more arousal; more force or speed: more effort; a warming skin: more valence, up to
    the small falls of min-max inference with a centroid (measured: 0.045 for arousal
    and effort, 0.108 for valence along the temperature; the README says where)."""
    box = {
        AROUSAL: ((-10.0, 70.0), (-3.0, 9.0)),
        EFFORT: ((-40.0, 40.0), (-40.0, 40.0)),
        VALENCE: ((-3.0, 9.0), (-0.6, 0.6)),
    }
    for system, lo in ((AROUSAL, 0.0), (EFFORT, 0.0), (VALENCE, -1.0)):
        a, b = (np.linspace(x0, x1, 81) for x0, x1 in box[system])
        z = np.array([[system([xa, xb]) for xb in b] for xa in a])
        u, v = system.inputs
        corners = [system([x, y]) for x in (u.lo, u.hi) for y in (v.lo, v.hi)]
        assert np.all((z >= lo) & (z <= 1.0)) and all(lo <= c <= 1.0 for c in corners)
        if system is VALENCE:  # rows: breathing (not monotone by design), columns: temperature
            assert _largest_fall(z, 1) < 0.11
            assert z[40, -1] > z[40, 0]  # at +3/min: a warming skin reads better than a cooling
        else:
            assert _largest_fall(z, 0) < 0.05 and _largest_fall(z, 1) < 0.05
            assert z[0, 0] < z[40, 40] < z[-1, -1]
            assert np.all(z[-1, :] >= z[0, :]) and np.all(z[:, -1] >= z[:, 0])
    # the extremes of the universe reach the extreme terms' centroids
    assert AROUSAL([-50, -10]) < 0.2 < 0.8 < AROUSAL([150, 15])
    assert EFFORT([-100, -100]) < 0.2 < 0.8 < EFFORT([200, 200])


def test_valence_is_positive_for_engagement_and_negative_for_strain() -> None:
    """At a steady skin temperature: breathing as at rest is neutral, a moderate rise
    (engaged) positive, a large rise (strained) negative; a cooling skin lowers it."""
    rest, engaged, strained = (VALENCE([r, 0.0]) for r in (0.0, 3.0, 9.0))
    assert abs(rest) < 0.05 and engaged > 0.3 and strained < -0.3
    assert VALENCE([3.0, -0.5]) < engaged


def _fv(family: str, values: dict[str, float], window: str = "period") -> m.FeatureVector:
    names = list(values)
    vals = [float(values[n]) for n in names]
    return m.FeatureVector(
        family=family, window=window, t_start_ns=T0, t_end_ns=T0 + 1, names=names,
        values=vals, valid=[math.isfinite(v) for v in vals],
    )  # fmt: skip


def test_inputs_are_relative_to_the_rest_and_to_the_reference_period() -> None:
    """SCL in % of its rest value, breathing and temperature as differences, force and
    speed in % of the reference period."""
    rest = _fv("physio", {"scl_mean_us": 4.0, "resp_rate_mean_bpm": 14.0, "temp_mean_c": 33.0})
    per = _fv("physio", {"scl_mean_us": 5.0, "resp_rate_mean_bpm": 17.0, "temp_mean_c": 32.8})
    ref = _fv("haptic", {"force_mean_n": 2.0, "velocity_mean_ms": 0.2})
    hap = _fv("haptic", {"force_mean_n": 3.0, "velocity_mean_ms": 0.1})
    x = fuzzy_inputs(per, rest, hap, ref)
    assert list(x) == list(INPUT_NAMES)
    assert x == pytest.approx({"scl_change_pct": 25.0, "resp_change_bpm": 3.0,
                               "temp_change_c": -0.2, "force_change_pct": 50.0,
                               "speed_change_pct": -50.0})  # fmt: skip


def test_a_missing_or_invalid_input_makes_its_outputs_nan_and_no_other() -> None:
    """No robot: effort NaN, arousal and valence valid. No rest: every physiological
    output NaN. An invalid skin conductance: arousal NaN, valence still valid. A rest SCL
    of 0: no relative change, NaN."""
    est = FuzzyEstimator()
    rest = _fv("physio", {"scl_mean_us": 4.0, "resp_rate_mean_bpm": 14.0, "temp_mean_c": 33.0})
    per = _fv("physio", {"scl_mean_us": 5.0, "resp_rate_mean_bpm": 17.0, "temp_mean_c": 32.8})
    e = est.estimate(fuzzy_inputs(per, rest, None, None))
    assert e.valid == (True, True, False) and math.isnan(e.effort)
    e = est.estimate(fuzzy_inputs(per, None, None, None))
    assert e.valid == (False, False, False)
    bad = _fv("physio", {"scl_mean_us": math.nan, "resp_rate_mean_bpm": 17.0,
                         "temp_mean_c": 32.8})  # fmt: skip
    e = est.estimate(fuzzy_inputs(bad, rest, None, None))
    assert e.valid == (False, True, False)
    zero = _fv("physio", {"scl_mean_us": 0.0, "resp_rate_mean_bpm": 14.0, "temp_mean_c": 33.0})
    assert math.isnan(fuzzy_inputs(per, zero, None, None)["scl_change_pct"])
    assert math.isnan(AROUSAL([math.nan, 1.0])) and math.isnan(EFFORT([1.0, math.inf]))


def test_the_message_refuses_a_guess_and_round_trips() -> None:
    """A FuzzyState whose invalid output holds a number, or whose valid output is out of
    its range, is refused; a valid one survives the wire."""
    with pytest.raises(ValueError, match="invalid but"):
        m.FuzzyState(period=1, effort=0.5)
    with pytest.raises(ValueError, match="outside"):
        m.FuzzyState(period=1, valence=-1.5, valence_valid=True)
    with pytest.raises(ValueError, match="outside"):
        m.FuzzyState(period=1, arousal=math.nan, arousal_valid=True)
    msg = m.FuzzyState(period=3, arousal=0.7, arousal_valid=True, names=["a"], values=[1.0],
                       valid=[True])  # fmt: skip
    back = m.decode(m.encode(msg), m.FuzzyState)
    assert msgspec.structs.asdict(back)["arousal"] == 0.7 and math.isnan(back.effort)


def test_a_system_must_cover_its_inputs_and_every_combination() -> None:
    """A term off the grid, a gap between terms or a missing rule is refused at build time."""
    terms = (Term("low", (0.0, 1.0), (1.0, 0.0)), Term("high", (0.0, 1.0), (0.0, 1.0)))
    v = Variable("x", "", 0.0, 1.0, 0.1, terms)
    with pytest.raises(ValueError, match="off the grid"):
        Variable("x", "", 0.0, 1.0, 0.1, (Term("a", (0.0, 0.55), (1.0, 0.0)),))
    with pytest.raises(ValueError, match="uncovered"):
        Variable("x", "", 0.0, 1.0, 0.1, (Term("a", (0.0, 0.5), (1.0, 0.0)),))
    with pytest.raises(ValueError, match="combinations"):
        Mamdani((v, v), v, (Rule(("low", "low"), "low"),))


# -- validation ---------------------------------------------------------------------------

# one person per population of a training model and of a held-out one (common.sim.family),
# fixed before anything was measured on them; seed 0
PHYSIO_PEOPLE = (
    ("reference", "healthy"), ("hr_nonresponder", "subacute_stroke"),
    ("eda_habituating", "chronic_stroke"), ("eda_nonresponder", "healthy"),
    ("inverted_temp", "subacute_stroke"), ("flat", "chronic_stroke"),
)  # fmt: skip


def test_arousal_and_valence_follow_the_virtual_subjects_latents() -> None:
    """Six simulated people (3 populations; training and held-out models), rest 60 s and
    five task periods of 60 s at shuffled levels, measured by the station's amplifier and
    feature cores (a 1 s step here for speed): per person, the arousal estimate correlates
    with the latent arousal (measured: median r 0.93, min 0.89) and valence with the
    latent valence (measured: median 0.49, min -0.78: a weak reading, see the README)."""
    people = [
        simulate_person(
            model, pop, 0, rest_s=60.0, period_s=60.0, n_periods=5, robot=False, step_s=1.0
        )
        for model, pop in PHYSIO_PEOPLE
    ]
    s = summary(people)
    assert s["arousal"]["n"] == 6
    assert s["arousal"]["median"] > 0.85 and s["arousal"]["min"] > 0.75
    assert s["valence"]["median"] > 0.3
    assert all(math.isnan(p.r()["effort"]) for p in people)  # no robot: no effort, no guess


def test_effort_follows_the_virtual_subjects_latent_effort() -> None:
    """The three held-out people with the robot (80 Hz and a 1 s step here for speed;
    200 Hz in the validation script), five periods of 20 s: per person, the effort
    estimate correlates with the latent effort (measured: median r 0.90, min 0.36, the
    `flat` person)."""
    people = [
        simulate_person(
            model,
            pop,
            0,
            rest_s=10.0,
            period_s=20.0,
            n_periods=5,
            robot=True,
            robot_rate=80.0,
            step_s=1.0,
        )
        for model, pop in PHYSIO_PEOPLE[3:]
    ]
    s = summary(people)["effort"]
    assert s["n"] == 3 and s["median"] > 0.8 and s["min"] > 0.25


def test_arousal_rises_with_the_level_for_most_real_people() -> None:
    """gdd_exergame (23 people x 4 levels): the arousal estimate from the tonic skin
    conductance and the breathing rate, relative to level 1, rank-correlates positively
    with the level for 22 of 23 people (any scale from 10 to 80 % of SCL per SD), and is
    non-decreasing for 10 of them."""
    res = gdd_arousal()
    rho = np.array([v[0] for v in res.values()])
    assert len(res) == 23
    assert int(np.sum(rho > 0)) >= 21
    assert sum(v[1] for v in res.values()) >= 9
