"""The heart-rate model (services/state_estimator/hr_model.py): its recursions against
scipy's continuous-time simulation, identification that recovers known parameters and
is deterministic, R² against scikit-learn, the real ride beside the peer model, the
online step against the batch, and ``mimics hr-model``'s refusals of bad input."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from scipy import signal

from services import cli
from services.state_estimator import hr_model as hm
from tests.bench.hr_model import (
    fit_peer,
    peer_simulate,
    peer_simulate_loop,
    read_ride,
)

FULL = hm.HrParams(hr_rest=72, k_speed=25, k_accel=15, k_power=0.2, k_fatigue_speed=8,
                   k_fatigue_power=0.05, t_speed=40, t_accel_rise=8, t_accel_fall=90,
                   t_power=25, t_fatigue=1200)  # fmt: skip


def _steps(rng: np.random.Generator, n: int, lo: float, hi: float, hold: tuple[int, int]
           ) -> np.ndarray:  # fmt: skip
    x = np.empty(n)
    i = 0
    while i < n:
        length = int(rng.integers(*hold))
        x[i : i + length] = rng.uniform(lo, hi)
        i += length
    return x


def _walk(seed: int, minutes: float = 40.0, sigma: float = 0.3) -> tuple[np.ndarray, ...]:
    """A simulated walk: speed steps held 150–400 s, power following speed plus steps of
    its own, heart rate from :data:`FULL` plus white noise: (t, speed, power, hr, clean)."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60)
    speed = _steps(rng, n, 0.3, 0.9, (150, 400))
    power = np.clip(30 * speed + _steps(rng, n, 0, 60, (60, 200)) + 5 * rng.standard_normal(n),
                    0, None)  # fmt: skip
    clean = hm.simulate(FULL, 1.0, speed=speed, power=power)
    return np.arange(1.0, n + 1), speed, power, clean + rng.normal(0, sigma, n), clean


# ---------------------------------------------------------------------------
# the recursions against the continuous transfer functions
# ---------------------------------------------------------------------------


def _lsim(num: list[float], den: list[float], u: np.ndarray, dt: float) -> np.ndarray:
    """``scipy.signal.lsim`` of ``num/den`` with ``u[k]`` held over ``(t_{k-1}, t_k]``,
    sampled at ``t_k`` (the model's convention: sample k is the state after input k)."""
    t = dt * np.arange(len(u) + 1)
    _, y, _ = signal.lsim(signal.lti(num, den), np.r_[u, u[-1]], t, interp=False)
    return np.asarray(y[1:])


@pytest.mark.parametrize("dt", [1.0, 0.25])
@pytest.mark.parametrize("shape", ["step", "ramp"])
def test_each_element_is_the_exact_discretisation_of_its_transfer_function(
    dt: float, shape: str
) -> None:
    """Every element's recursion equals lsim of its continuous transfer function (ZOH)."""
    n = int(1800 / dt)
    k = np.arange(n)
    if shape == "step":
        v = np.where(k * dt >= 60, 0.8, 0.2)
        p = np.where(k * dt >= 300, 120.0, 40.0)
    else:
        v = np.clip((k * dt - 60) / 600, 0, 1) * 0.7 + 0.1
        p = np.clip((k * dt - 100) / 900, 0, 1) * 150.0
    f = FULL
    out = hm.element_outputs(f, dt, speed=v, power=p)
    t1, t2 = f.t_accel_rise, f.t_accel_fall
    load = f.k_fatigue_speed * v + f.k_fatigue_power * p
    want = {
        "speed": _lsim([f.k_speed], [f.t_speed, 1], v, dt),
        "accel": _lsim([f.k_accel * (t1 + t2), 0], np.polymul([t1, 1], [t2, 1]).tolist(), v, dt),
        "power": _lsim([f.k_power], [f.t_power, 1], p, dt),
        "fatigue": _lsim([1.0], [f.t_fatigue, 1], load, dt),
    }
    for name, ref in want.items():
        assert np.max(np.abs(out[name] - ref)) < 1e-8 * max(1.0, np.max(np.abs(ref))), name
    total = hm.simulate(f, dt, speed=v, power=p)
    assert np.allclose(total, f.hr_rest + sum(want.values()), atol=1e-8)


def test_heart_rate_overshoots_a_speed_up_undershoots_a_slow_down_and_drifts() -> None:
    """Heart rate rises above its new steady state after a speed-up, falls below it after a
    slow-down, and the fatigue element keeps raising it over a long constant load."""
    v = np.r_[np.full(200, 0.3), np.full(1800, 0.8), np.full(2000, 0.3)]
    p = 40 * v
    hr = hm.simulate(FULL, 1.0, speed=v, power=p)
    no_accel = hm.simulate(hm.HrParams(**{**FULL.as_dict(), "k_accel": 0.0}), 1.0, speed=v,
                           power=p)  # fmt: skip
    up, down = slice(200, 500), slice(2000, 2300)
    assert np.max(hr[up] - no_accel[up]) > 0.3 * FULL.k_accel * 0.5  # the overshoot (Δv 0.5)
    assert np.min(hr[down] - no_accel[down]) < -0.3 * FULL.k_accel * 0.5
    assert abs(hr[1999] - no_accel[1999]) < 0.05  # gone at the new steady state
    # fatigue: still rising long after the PT1s (40 s, 25 s) have settled
    assert hr[1990] - hr[800] > 0.25 * (FULL.k_fatigue_speed * 0.5 + FULL.k_fatigue_power * 20)


def test_one_step_at_a_time_equals_the_batch_simulation() -> None:
    """HeartRateModel.step gives simulate()'s numbers; reset(hr_rest) moves them all."""
    rng = np.random.default_rng(3)
    v = rng.uniform(0.2, 1.0, 900)
    p = rng.uniform(0, 150, 900)
    for dt in (1.0, 0.5):
        batch = hm.simulate(FULL, dt, speed=v, power=p)
        model = hm.HeartRateModel(FULL)
        online = np.array([model.step(dt, a, b) for a, b in zip(v, p, strict=True)])
        assert np.max(np.abs(online - batch)) < 1e-9
        model.reset(80.0)
        again = np.array([model.step(dt, a, b) for a, b in zip(v, p, strict=True)])
        assert np.max(np.abs(again - (batch + 80.0 - FULL.hr_rest))) < 1e-9
    power_only = hm.HrParams(hr_rest=90, k_power=0.25, t_power=80, k_fatigue_power=0.1)
    model = hm.HeartRateModel(power_only)
    online = [model.step(1.0, power=x) for x in p]
    assert np.allclose(online, hm.simulate(power_only, 1.0, power=p), atol=1e-9)
    with pytest.raises(ValueError, match="not finite"):
        model.step(1.0, power=math.nan)


# ---------------------------------------------------------------------------
# identification
# ---------------------------------------------------------------------------


def test_identification_recovers_known_parameters_from_noisy_data() -> None:
    """A 40-min simulated walk (speed and power, heart-rate noise 0.3 bpm): all eleven
    parameters within 20 % (HR_rest within 0.5 bpm), the search at least as good as the
    truth, the noise-free heart rate recovered to 0.1 bpm."""
    t, v, p, hr, clean = _walk(seed=2)
    fit = hm.identify(t, hr, speed=v, power=p, seed=0)
    got, true = fit.params.as_dict(), FULL.as_dict()
    assert abs(got["hr_rest"] - true["hr_rest"]) < 0.5
    for name in (*hm.GAIN_NAMES, *hm.TIME_NAMES):
        assert got[name] == pytest.approx(true[name], rel=0.2), name
    for name in ("k_speed", "k_power", "t_power"):  # the well-excited ones, tighter
        assert got[name] == pytest.approx(true[name], rel=0.05), name
    truth_sse = float(np.sum((hr - clean) ** 2))
    assert fit.sse_refined <= truth_sse
    rms = np.sqrt(np.mean((hm.simulate(fit.params, 1.0, speed=v, power=p) - clean) ** 2))
    assert rms < 0.1
    assert fit.at_bounds == ()
    assert fit.r2_identify > 0.99 and math.isnan(fit.r2_predicted)


def test_power_only_identification_on_the_rides_own_power() -> None:
    """Power input only (the speed terms off): known parameters back from the real ride's
    power with 2 bpm noise; the speed parameters stay at their defaults."""
    t, power, _ = read_ride()
    true = hm.HrParams(hr_rest=88, k_power=0.25, t_power=60, k_fatigue_power=0.1,
                       t_fatigue=1800)  # fmt: skip
    hr = hm.simulate(true, 1.0, power=power) + np.random.default_rng(0).normal(0, 2.0, len(t))
    fit = hm.identify(t, hr, power=power, seed=0)
    assert fit.inputs == ("power",)
    assert fit.params.hr_rest == pytest.approx(88, abs=1.0)
    assert fit.params.k_power == pytest.approx(0.25, rel=0.03)
    assert fit.params.t_power == pytest.approx(60, rel=0.05)
    assert fit.params.k_fatigue_power == pytest.approx(0.1, rel=0.1)
    assert fit.params.t_fatigue == pytest.approx(1800, rel=0.15)
    assert fit.params.k_speed == fit.params.k_accel == fit.params.k_fatigue_speed == 0.0
    assert fit.params.t_speed == hm.HrParams().t_speed


def test_the_same_seed_gives_the_same_parameters_and_other_seeds_the_same_optimum() -> None:
    """Deterministic: twice the same seed, the same floats; another seed, the same fit."""
    t, power, hr = read_ride()
    a = hm.identify(t, hr, power=power, identify_s=780, seed=7)
    b = hm.identify(t, hr, power=power, identify_s=780, seed=7)
    assert a.params == b.params and a.evaluations == b.evaluations
    c = hm.identify(t, hr, power=power, identify_s=780, seed=8)
    assert c.sse_refined == pytest.approx(a.sse_refined, rel=1e-4)
    assert c.r2_predicted == pytest.approx(a.r2_predicted, abs=0.01)


def test_r_squared_is_scikit_learns() -> None:
    from sklearn.metrics import r2_score  # test-only reference

    rng = np.random.default_rng(1)
    for _ in range(5):
        y = rng.normal(120, 15, 500)
        f = y + rng.normal(0, rng.uniform(1, 30), 500)
        assert hm.r_squared(y, f) == pytest.approx(r2_score(y, f), abs=1e-12)
    assert hm.r_squared([1.0, 2.0, 3.0], [2.0, 2.0, 2.0]) == pytest.approx(0.0)
    assert math.isnan(hm.r_squared([5.0, 5.0], [5.0, 4.0]))


# ---------------------------------------------------------------------------
# the real ride, beside the peer (sweatpy's PT1 + drift, De Smet et al.)
# ---------------------------------------------------------------------------


def test_the_peer_is_sweatpys_model_as_written() -> None:
    """The vectorised peer equals sweatpy's own loop (the reference equations)."""
    _, power, _ = read_ride()
    for theta in ((75.0, 200.0, 0.30, 24.0, 30.0, 3e-5), (90.0, 150.0, 0.5, 2.0, 300.0, 1e-3)):
        assert np.max(np.abs(peer_simulate(theta, power) - peer_simulate_loop(theta, power))) < 1e-9


def test_the_real_ride_whole_and_13_minutes_then_predicted_beside_the_peer() -> None:
    """Whole-ride R² ≥ 0.85 for ours and ≥ 0.84 for the peer fitted in the same run
    (measured 0.858 and 0.855); identified on the first 13 minutes (a warm-up), ours predicts the
    rest with R² ≥ 0.25 (measured 0.31) where the peer's prediction is worse than the
    mean (measured −0.83)."""
    t, power, hr = read_ride()
    ours = hm.identify(t, hr, power=power, seed=0)
    peer = fit_peer(t, hr, power, seed=0)
    assert ours.r2_whole >= 0.85
    assert peer["r2_whole"] >= 0.84
    assert ours.r2_whole >= peer["r2_whole"] - 0.01
    ours13 = hm.identify(t, hr, power=power, identify_s=780, seed=0)
    peer13 = fit_peer(t, hr, power, identify_s=780, seed=0)
    assert ours13.n_identify == 780
    assert ours13.r2_predicted >= 0.25
    assert peer13["r2_predicted"] < 0.0 < ours13.r2_predicted
    assert ours13.rms_predicted < peer13["rms_predicted"]


# ---------------------------------------------------------------------------
# the model file and `mimics hr-model`
# ---------------------------------------------------------------------------


def test_the_model_document_round_trips_and_refuses_other_versions() -> None:
    doc = json.loads(json.dumps(hm.model_document(FULL, ("speed", "power"), note="x")))
    params, inputs = hm.read_model_document(doc)
    assert params == FULL and inputs == ("speed", "power")
    with pytest.raises(ValueError, match="version 2"):
        hm.read_model_document({**doc, "version": 2})
    with pytest.raises(ValueError, match="not a heart-rate model"):
        hm.read_model_document({"params": {}})
    with pytest.raises(ValueError, match="unknown parameter"):
        hm.read_model_document({**doc, "params": {**doc["params"], "k_wind": 1.0}})
    with pytest.raises(ValueError, match="shorter than"):
        hm.HrParams(t_accel_rise=50, t_accel_fall=40)


def _csv(path, rows: list[list[object]], header: str = "t,hr,p") -> str:  # type: ignore[no-untyped-def]
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return str(path)


def _rows(n: int = 1200) -> list[list[object]]:
    rng = np.random.default_rng(0)
    p = np.repeat(rng.uniform(50, 200, n // 100 + 1), 100)[:n]
    hr = hm.simulate(hm.HrParams(hr_rest=80, k_power=0.3, t_power=40), 1.0, power=p)
    return [[i + 1, round(h, 1), round(x, 1)] for i, (h, x) in enumerate(zip(hr, p, strict=True))]


def _fit_argv(data: str, *extra: str, power: str = "p") -> list[str]:
    return ["hr-model", "fit", data, "--time-column", "t", "--hr-column", "hr",
            "--power-column", power, "--no-progress", *extra]  # fmt: skip


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_fit_then_predict_through_the_cli(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """fit saves a versioned JSON model; predict writes its heart rate and the residual."""
    rows = _rows()
    data = _csv(tmp_path / "rec.csv", rows)
    model = tmp_path / "m.json"
    code, out, _ = _run(_fit_argv(data, "--identify-s", "600", "--out", str(model), "--json"),
                        capsys)  # fmt: skip
    assert code == 0
    figures = json.loads(out)
    assert figures["n_identify"] == 600 and figures["r2_predicted"] > 0.99
    doc = json.loads(model.read_text())
    assert doc["format"] == hm.FORMAT and doc["version"] == hm.VERSION
    assert doc["columns"] == {"time": "t", "hr": "hr", "power": "p"}
    pred = tmp_path / "pred.csv"
    code, out, _ = _run(["hr-model", "predict", str(model), data, "--out", str(pred)], capsys)
    assert code == 0 and re.search(r"R² (0\.99\d|1\.000), residual", out), out
    assert pred.read_text().splitlines()[0] == "time,hr_predicted,hr,residual"
    table = np.loadtxt(pred, delimiter=",", skiprows=1)
    assert np.allclose(table[:, 3], table[:, 2] - table[:, 1], atol=2e-3)
    params, _ = hm.read_model_document(doc)
    power = np.array([r[2] for r in rows], dtype=float)
    assert np.allclose(table[:, 1], hm.simulate(params, 1.0, power=power), atol=1e-3)


@pytest.mark.parametrize(
    ("edit", "power", "message"),
    [
        (lambda r: r, "watts", "no column 'watts'"),
        (lambda r: [*r[:10], r[12], r[11], *r[13:]], "p", "time is not increasing at row 12"),
        (lambda r: [*r[:500], *r[530:]], "p", "a gap of 31 s before row 501"),
        (lambda r: [*r[:40], [41, "", 100], *r[41:]], "p", r"heart rate is missing \(NaN\)"),
        (lambda r: [*r[:40], [41, 0, 100], *r[41:]], "p", "outside 25–250 bpm"),
        (lambda r: [*r[:40], [41, 90, "n/a"], *r[41:]], "p", "'n/a' is not a number"),
        (lambda r: r[:800], "p", "too short to identify on 780 s"),
        (lambda r: [[a, b, 100] for a, b, _ in r], "p", "power does not vary"),
    ],
)
def test_fit_refuses_bad_input_in_one_line(tmp_path, capsys, edit, power, message) -> None:  # type: ignore[no-untyped-def]
    """Each bad recording is one line on stderr and exit code 2, nothing fitted."""
    data = _csv(tmp_path / "rec.csv", edit(_rows()))
    model = tmp_path / "m.json"
    code, out, err = _run(_fit_argv(data, "--out", str(model), power=power), capsys)
    assert code == 2 and out == "" and not model.exists()
    assert err.startswith("mimics: hr-model fit: ") and len(err.strip().splitlines()) == 1
    assert re.search(message, err), err


def test_predict_refuses_bad_models_and_missing_inputs(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    data = _csv(tmp_path / "rec.csv", _rows(300))
    cases = {
        "not json": "{",
        "v9": json.dumps({**hm.model_document(FULL, ("power",)), "version": 9}),
        "speed": json.dumps(hm.model_document(FULL, ("speed", "power"),
                                              columns={"time": "t", "hr": "hr", "power": "p"})),
    }  # fmt: skip
    want = {"not json": "not JSON", "v9": "version 9", "speed": "give --speed-column"}
    for name, text in cases.items():
        model = tmp_path / f"{name}.json"
        model.write_text(text)
        code, _, err = _run(["hr-model", "predict", str(model), data], capsys)
        assert code == 2 and want[name] in err and err.startswith("mimics: hr-model predict: ")
    code, _, err = _run(["hr-model", "fit", str(tmp_path / "none.csv"), "--time-column", "t",
                         "--hr-column", "hr", "--power-column", "p"], capsys)  # fmt: skip
    assert code == 2 and "no such file" in err
    code, _, err = _run(["hr-model", "fit", data, "--time-column", "t", "--hr-column", "hr"],
                        capsys)  # fmt: skip
    assert code == 2 and "give --power-column, --speed-column or both" in err


def test_a_periods_held_means_give_the_batch_simulations_mean_and_the_state_carries_over() -> None:
    """The service's core: a period's mean speed and power held over its duration give
    the mean of :func:`simulate` over those steps; the next period starts from the state
    the first left (the fatigue element accumulates); the residual is recorded − predicted."""
    p = hm.HrParams(hr_rest=62.0, k_speed=4.0, k_accel=3.0, k_power=0.12, k_fatigue_speed=1.0,
                    k_fatigue_power=0.05, t_fatigue=900.0)  # fmt: skip
    model = hm.HeartRateModel(p)
    rest = hm.period_prediction(model, 120.0, speed=0.0, power=0.0)
    assert rest == pytest.approx(62.0)  # at rest the model stays at HR_rest
    task = hm.period_prediction(model, 300.0, speed=3.0, power=60.0)
    held = hm.simulate(p, 1.0, speed=np.r_[np.zeros(120), np.full(300, 3.0)],
                       power=np.r_[np.zeros(120), np.full(300, 60.0)])  # fmt: skip
    assert task == pytest.approx(float(held[120:].mean()), abs=1e-9)
    # a second task period carries the state over: higher than from rest (fatigue, lags)
    again = hm.period_prediction(model, 300.0, speed=3.0, power=60.0)
    assert again > task
    fresh = hm.HeartRateModel(p)
    assert hm.period_prediction(fresh, 300.0, speed=3.0, power=60.0) < again
    recorded = task + 5.0
    assert recorded - task == pytest.approx(5.0)  # residual > 0: above what the load explains
    # an uneven duration is cut into equal steps near 1 s
    odd = hm.HeartRateModel(p)
    got = hm.period_prediction(odd, 10.4, speed=2.0)
    want = hm.simulate(p, 10.4 / 10, speed=np.full(10, 2.0)).mean()
    assert got == pytest.approx(float(want), abs=1e-9)
    with pytest.raises(ValueError, match="window"):
        hm.period_prediction(odd, 0.0, speed=1.0)
