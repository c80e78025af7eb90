"""The heart-rate model on a real ride beside a peer, and what identifying and stepping cost.

Run with ``.venv/bin/python tests/bench/hr_model.py [--quick] [--out FILE]``.

1. **Fit and prediction on a real ride** (``tests/data/hr_power_ride/workout_1.csv``: one
   hour of cycling at 1 Hz, power and heart rate). Ours
   (:mod:`services.state_estimator.hr_model`, power input only, the speed terms off)
   beside the peer fitted in the same run to the same data the same way: the PT1 model
   with rise and fall time constants and a power-driven drift of De Smet et al. as
   sweatpy implements it (below). Three protocols: identify on the whole ride; on its
   first 13 minutes (the study's) and predict the rest with the parameters fixed; on its
   first half and predict the second. R² on the identified part, on the whole recording
   (the study's figure) and on the predicted part alone, and the prediction residual's RMS.
   Also the peer fitted as sweatpy fits it (Nelder–Mead from sweatpy's start values).
2. **Cost**: identifying the model on a 60-minute recording (the ride, power only; a
   simulated walk with speed and power, 5 time constants searched) against the peer's
   identification on the same recording, and one simulation of the whole recording.
3. **One online step** (µs): :meth:`HeartRateModel.step` against a bare numpy
   first-order filter step of the same five states (``x = a * x + b * u`` on arrays),
   interleaved, medians.

Nothing is asserted; figures are printed and written as JSON. The unit test
``tests/unit/test_hr_model.py`` uses :func:`fit_peer` and :func:`read_ride` and asserts
floors a bit below these figures.

The peer (test-only; reimplemented from its equations, not imported): sweatpy's
``sweat/hrm/heartrate_models.py`` (GoldenCheetah/sweatpy, MIT, ``heartrate_model``,
citing De Smet et al., "Heart rate modelling as a potential physical fitness assessment
for runners and cyclists", CEUR-WS Vol-1842, paper 13), per sample ``k`` at 1 Hz::

    P'[k]    = P[k] + hr_drift · Σ_{i ≤ k} P[i]            (power corrected for drift)
    HR_ss[k] = min(hr_max, hr_rest + dhr · P'[k])
    τ[k]     = tau_fall if P'[k] − P'[k−1] ≤ 0 else tau_rise   (τ[0] = tau_fall)
    HR[k]    = HR[k−1] + (HR_ss[k] − HR[k−1]) / τ[k],   HR[−1] = hr_rest

Six parameters; the time constants are in samples (seconds at 1 Hz). sweatpy fits them by
Nelder–Mead from (75, 200, 0.30, 24, 30, 3e-5); here they are also fitted like ours
(differential evolution, seeded, then ``least_squares``, within the bounds of
:data:`PEER_BOUNDS`, our choice), so the comparison is of the models, not of the searches.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from services.state_estimator import hr_model as hm  # noqa: E402

RIDE = REPO / "tests" / "data" / "hr_power_ride" / "workout_1.csv"
STUDY_IDENTIFY_S = 780.0  # the study's 13 minutes

#: the peer's parameters and their bounds (ours: sweatpy fits them unbounded)
PEER_NAMES = ("hr_rest", "hr_max", "dhr", "tau_rise", "tau_fall", "hr_drift")
PEER_BOUNDS: dict[str, tuple[float, float]] = {
    "hr_rest": (20.0, 220.0),
    "hr_max": (100.0, 250.0),
    "dhr": (0.0, 2.0),  # bpm/W
    "tau_rise": (2.0, 300.0),  # samples
    "tau_fall": (2.0, 300.0),
    "hr_drift": (0.0, 1e-3),  # per sample
}
#: sweatpy's start values (its ``heartrate_model`` defaults)
SWEATPY_START = (75.0, 200.0, 0.30, 24.0, 30.0, 3e-5)


def read_ride() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ride's time (s), power (W) and heart rate (bpm)."""
    d = np.loadtxt(RIDE, delimiter=",", skiprows=1)
    return d[:, 0], d[:, 1], d[:, 2]


# ---------------------------------------------------------------------------
# the peer: PT1 with rise/fall time constants and a power-driven drift
# ---------------------------------------------------------------------------


def _varying_lag(a: np.ndarray, b: np.ndarray, y0: float, block: int = 128) -> np.ndarray:
    """``y[k] = a[k] y[k−1] + b[k]`` from ``y[−1] = y0``, vectorised by blocks.

    Within a block, ``y[j] = A[j] (y_start + Σ_{i≤j} b[i] / A[i])`` with ``A`` the running
    product of ``a``; ``a`` ≥ 0.5 (τ ≥ 2) keeps ``A`` above 1e-39 over a block.
    """
    n = len(a)
    m = -(-n // block) * block
    ap = np.ones(m)
    bp = np.zeros(m)
    ap[:n], bp[:n] = a, b
    A = np.cumprod(ap.reshape(-1, block), axis=1)
    Z = A * np.cumsum(bp.reshape(-1, block) / A, axis=1)  # each block from 0
    out = np.empty_like(Z)
    y = y0
    for i in range(len(Z)):
        out[i] = A[i] * y + Z[i]
        y = out[i, -1]
    return out.reshape(-1)[:n]


def peer_simulate(theta: np.ndarray | tuple[float, ...], power: np.ndarray) -> np.ndarray:
    """The peer's heart rate for ``theta`` (:data:`PEER_NAMES` order) at 1 Hz."""
    hr_rest, hr_max, dhr, tau_rise, tau_fall, hr_drift = map(float, theta)
    p = power + np.cumsum(power) * hr_drift
    hr_ss = np.minimum(hr_max, hr_rest + dhr * p)
    change = np.diff(p, prepend=p[0])
    tau = np.where(change <= 0, tau_fall, tau_rise)
    return _varying_lag(1.0 - 1.0 / tau, hr_ss / tau, hr_rest)


def peer_simulate_loop(theta: tuple[float, ...], power: np.ndarray) -> np.ndarray:
    """sweatpy's loop, as it is written (the reference :func:`peer_simulate` must match)."""
    hr_rest, hr_max, dhr, tau_rise, tau_fall, hr_drift = theta
    p = power + power.cumsum() * hr_drift
    hr_ss = np.minimum(hr_max, p * dhr + hr_rest)
    d = np.insert(np.diff(p), 0, 0)
    tau = np.where(d <= 0, tau_fall, tau_rise)
    out, prev = [], hr_rest
    for h, t in zip(hr_ss, tau, strict=True):
        prev = prev + (h - prev) / t
        out.append(prev)
    return np.asarray(out)


def _protocol(t: np.ndarray, identify_s: float | None) -> int:
    if identify_s is None or identify_s <= 0:
        return len(t)
    return int(np.searchsorted(t - t[0], identify_s, side="left"))


def _figures(hr: np.ndarray, pred: np.ndarray, n_id: int) -> dict[str, float]:
    e = hr - pred
    rest = slice(n_id, len(hr))
    return dict(
        r2_identify=hm.r_squared(hr[:n_id], pred[:n_id]),
        r2_whole=hm.r_squared(hr, pred),
        r2_predicted=hm.r_squared(hr[rest], pred[rest]) if n_id < len(hr) else math.nan,
        rms_predicted=float(np.sqrt(np.mean(e[rest] ** 2))) if n_id < len(hr) else math.nan,
    )


def _fit_peer_de(y: np.ndarray, p: np.ndarray, seed: int) -> np.ndarray:
    """The peer fitted as ours is: differential evolution, then ``least_squares``.

    The search is over ``tau_rise``, ``tau_fall`` (log), ``hr_drift`` and ``hr_max``;
    ``hr_rest`` and ``dhr`` (≥ 0) enter the unclipped model linearly (``HR = hr_rest +
    dhr · L(P')``, ``L`` the varying lag from 0), so each candidate takes their least-
    squares values and is scored with its clipping; then all six together are refined.
    """
    from scipy.optimize import differential_evolution, least_squares

    lo = np.array([PEER_BOUNDS[n][0] for n in PEER_NAMES])
    hi = np.array([PEER_BOUNDS[n][1] for n in PEER_NAMES])

    def complete(x: np.ndarray) -> np.ndarray:
        tau_rise, tau_fall, drift, hr_max = math.exp(x[0]), math.exp(x[1]), x[2], x[3]
        q = p + np.cumsum(p) * drift
        tau = np.where(np.diff(q, prepend=q[0]) <= 0, tau_fall, tau_rise)
        lag = _varying_lag(1.0 - 1.0 / tau, q / tau, 0.0)
        c = lag - lag.mean()
        dhr = max(0.0, float(c @ (y - y.mean())) / float(c @ c)) if c @ c > 0 else 0.0
        hr_rest = float(y.mean()) - dhr * float(lag.mean())
        theta = np.array([hr_rest, hr_max, dhr, tau_rise, tau_fall, drift])
        return np.clip(theta, lo, hi)

    def sse(x: np.ndarray) -> float:
        e = peer_simulate(complete(x), p) - y
        return float(e @ e)

    bounds = [(math.log(lo[3]), math.log(hi[3])), (math.log(lo[4]), math.log(hi[4])),
              (lo[5], hi[5]), (lo[1], hi[1])]  # fmt: skip
    de = differential_evolution(sse, bounds, rng=seed, tol=1e-3, maxiter=200, polish=False,
                                workers=1)  # fmt: skip
    start = complete(de.x)

    def residual(theta: np.ndarray) -> np.ndarray:
        return peer_simulate(theta, p) - y

    ls = least_squares(residual, start, bounds=(lo, hi), method="trf", x_scale="jac",
                       max_nfev=600)  # fmt: skip
    return np.asarray(ls.x if float(ls.fun @ ls.fun) <= de.fun else start)


def fit_peer(
    t: np.ndarray,
    hr: np.ndarray,
    power: np.ndarray,
    *,
    identify_s: float | None = None,
    seed: int = 0,
    how: str = "de",
) -> dict[str, Any]:
    """The peer identified on the first ``identify_s`` s (default all), figures as ours.

    ``how="de"``: differential evolution (seeded, ``workers=1``) then ``least_squares``
    within :data:`PEER_BOUNDS`, as ours; ``how="sweatpy"``: Nelder–Mead from sweatpy's
    start values on the sum of squares, as sweatpy fits it (unbounded).
    """
    from scipy.optimize import minimize

    n_id = _protocol(t, identify_s)
    y, p = hr[:n_id], power[:n_id]
    t0 = time.perf_counter()
    if how == "sweatpy":

        def sse_loop(theta: np.ndarray) -> float:
            if theta[3] < 1 or theta[4] < 1:  # its loop divides by τ; below 1 it diverges
                return 1e12
            e = peer_simulate_loop(tuple(theta), p) - y
            return float(e @ e)

        res = minimize(sse_loop, np.array(SWEATPY_START), method="Nelder-Mead",
                       options={"maxiter": 2000, "xatol": 1e-8, "fatol": 1e-8})  # fmt: skip
        theta = res.x
        pred = peer_simulate_loop(tuple(theta), power)
    else:
        theta = _fit_peer_de(y, p, seed)
        pred = peer_simulate(theta, power)
    seconds = time.perf_counter() - t0
    return dict(params=dict(zip(PEER_NAMES, map(float, theta), strict=True)), seconds=seconds,
                **_figures(hr, pred, n_id))  # fmt: skip


def fit_ours(
    t: np.ndarray,
    hr: np.ndarray,
    power: np.ndarray,
    *,
    identify_s: float | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Ours, power only, with the figures :func:`fit_peer` gives."""
    t0 = time.perf_counter()
    fit = hm.identify(t, hr, power=power, identify_s=identify_s, seed=seed)
    seconds = time.perf_counter() - t0
    return dict(params=fit.params.as_dict(), seconds=seconds, r2_identify=fit.r2_identify,
                r2_whole=fit.r2_whole, r2_predicted=fit.r2_predicted,
                rms_predicted=fit.rms_predicted, generations=fit.generations,
                evaluations=fit.evaluations)  # fmt: skip


PROTOCOLS: dict[str, float | None] = {"whole": None, "13 min": STUDY_IDENTIFY_S, "half": -1.0}


def ride_protocols(seed: int = 0, *, sweatpy: bool = True) -> dict[str, dict[str, Any]]:
    """Every protocol, ours and the peer(s): ``{protocol: {model: figures}}``."""
    t, power, hr = read_ride()
    out: dict[str, dict[str, Any]] = {}
    for name, ident in PROTOCOLS.items():
        s = (t[-1] - t[0] + 1.0) / 2 if ident == -1.0 else ident
        row = {
            "ours": fit_ours(t, hr, power, identify_s=s, seed=seed),
            "peer": fit_peer(t, hr, power, identify_s=s, seed=seed),
        }
        if sweatpy:
            row["peer, as sweatpy fits it"] = fit_peer(t, hr, power, identify_s=s, how="sweatpy")
        out[name] = row
    return out


# ---------------------------------------------------------------------------
# cost
# ---------------------------------------------------------------------------


def walk(seed: int = 1, minutes: float = 60.0) -> tuple[Any, ...]:
    """A simulated walk at 1 Hz (the unit test's design, longer): speed steps held 150–400 s,
    power following speed plus steps of its own, heart rate from known parameters plus
    0.3 bpm noise: (t, speed, power, hr, true parameters)."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60)

    def steps(lo: float, hi: float, hold: tuple[int, int]) -> np.ndarray:
        x = np.empty(n)
        i = 0
        while i < n:
            length = int(rng.integers(*hold))
            x[i : i + length] = rng.uniform(lo, hi)
            i += length
        return x

    speed = steps(0.3, 0.9, (150, 400))  # m/s, Lokomat-like
    power = np.clip(30 * speed + steps(0, 60, (60, 200)) + 5 * rng.standard_normal(n), 0, None)
    true = hm.HrParams(hr_rest=72, k_speed=25, k_accel=15, k_power=0.2, k_fatigue_speed=8,
                       k_fatigue_power=0.05, t_speed=40, t_accel_rise=8, t_accel_fall=90,
                       t_power=25, t_fatigue=1200)  # fmt: skip
    hr = hm.simulate(true, 1.0, speed=speed, power=power) + rng.normal(0, 0.3, n)
    return np.arange(1.0, n + 1), speed, power, hr, true


def cost(reps: int) -> dict[str, Any]:
    """Identification and one-simulation times, medians of ``reps`` (ours, the peer's)."""
    t, power, hr = read_ride()
    tw, sw, pw, hw, _ = walk()
    cases = {
        "ours, ride (power only, 2 time constants)": lambda: hm.identify(t, hr, power=power),
        "ours, 60-min walk (speed + power, 5 time constants)": lambda: hm.identify(
            tw, hw, speed=sw, power=pw),
        "peer, ride (DE + least_squares, 6 parameters)": lambda: fit_peer(t, hr, power),
    }  # fmt: skip
    times: dict[str, list[float]] = {k: [] for k in cases}
    names = list(cases)
    for r in range(reps):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            t0 = time.perf_counter()
            cases[k]()
            times[k].append(time.perf_counter() - t0)
    fit = hm.identify(t, hr, power=power)
    theta = tuple(fit_peer(t, hr, power)["params"].values())
    sims = {
        "ours, one simulation of the ride (lfilter)": lambda: hm.simulate(fit.params, 1.0,
                                                                         power=power),
        "peer, one simulation (blocked scan)": lambda: peer_simulate(theta, power),
        "peer, one simulation (sweatpy's loop)": lambda: peer_simulate_loop(theta, power),
    }  # fmt: skip
    sim_us: dict[str, float] = {}
    for k, f in sims.items():
        f()
        runs = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(20):
                f()
            runs.append((time.perf_counter() - t0) / 20 * 1e6)
        sim_us[k] = float(np.median(runs))
    return dict(identify_s={k: float(np.median(v)) for k, v in times.items()}, runs=times,
                simulate_us=sim_us, evaluations=fit.evaluations)  # fmt: skip


def step_cost(passes: int, n: int = 20000) -> dict[str, float]:
    """µs per step: ``HeartRateModel.step`` against a bare numpy first-order step."""
    _, speed, power, _, true = walk(minutes=n / 60)
    model = hm.HeartRateModel(true)
    a = np.exp(-1.0 / np.array([40.0, 8.0, 90.0, 25.0, 2400.0]))
    b = 1.0 - a
    sp, pw = speed.tolist(), power.tolist()

    def ours() -> None:
        model.reset()
        step = model.step
        for v, p in zip(sp, pw, strict=True):
            step(1.0, v, p)

    def bare() -> None:
        x = np.zeros(5)
        u = np.zeros(5)
        for v, p in zip(sp, pw, strict=True):
            u[:3] = v
            u[3] = p
            u[4] = 0.05 * p
            x = a * x + b * u

    def loop() -> None:
        for _v, _p in zip(sp, pw, strict=True):
            pass

    cases = {"HeartRateModel.step": ours, "bare numpy first-order step (5 states)": bare,
             "the loop alone": loop}  # fmt: skip
    runs: dict[str, list[float]] = {k: [] for k in cases}
    names = list(cases)
    for r in range(passes):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            t0 = time.perf_counter()
            cases[k]()
            runs[k].append((time.perf_counter() - t0) / n * 1e6)
    return {k: float(np.median(v)) for k, v in runs.items()}


def _f(x: float, digits: int = 2) -> str:
    return "–" if x != x else f"{x:.{digits}f}"


def main() -> None:
    from tests.bench.benchlib import machine, table, write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 repetition, fewer step passes")
    ap.add_argument("--out", default="", help="write the figures as JSON here")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    reps, passes = (1, 3) if args.quick else (5, 9)
    t_start = time.monotonic()
    t, power, hr = read_ride()
    hm.identify(t[:300], hr[:300], power=power[:300])  # imports and first calls, not timed
    fit_peer(t[:300], hr[:300], power[:300])
    ride = ride_protocols(args.seed)
    rows = []
    for proto, models in ride.items():
        for name, f in models.items():
            rows.append([proto, name, _f(f["r2_identify"], 3), _f(f["r2_whole"], 3),
                         _f(f["r2_predicted"], 3), _f(f["rms_predicted"], 1),
                         f"{f['seconds']:.2f}"])  # fmt: skip
    print("The ride (tests/data/hr_power_ride/workout_1.csv, 3578 s at 1 Hz), power input only")
    print(table(["identified on", "model", "R² identified", "R² whole", "R² predicted",
                 "RMS predicted (bpm)", "fit s"], rows, left=2))  # fmt: skip
    print("(the study, Lokomat walking, mean of its Table 4: R² 0.77 whole-data, 0.69 predicted)")
    c = cost(reps)
    print(f"\nIdentification of a 60-min recording at 1 Hz (s, median of {reps})")
    print(table(["case", "s"], [[k, f"{v:.2f}"] for k, v in c["identify_s"].items()]))
    print(table(["one simulation", "µs"], [[k, f"{v:.0f}"] for k, v in
                                         c["simulate_us"].items()]))  # fmt: skip
    s = step_cost(passes)
    ref = s["bare numpy first-order step (5 states)"]
    print(f"\nOne online step (µs, median of {passes} passes of 20000 steps)")
    print(table(["case", "µs", "× bare numpy"],
                [[k, f"{v:.2f}", f"{v / ref:.2f}"] for k, v in s.items()]))  # fmt: skip
    wall = time.monotonic() - t_start
    print(f"\n{wall:.0f} s")
    if args.out:
        write_json(args.out, dict(machine=machine(("numpy", "scipy")), seed=args.seed,
                                  ride=ride, cost=c, step_us=s, wall_s=wall))  # fmt: skip


if __name__ == "__main__":
    main()
