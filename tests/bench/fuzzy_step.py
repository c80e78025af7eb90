"""One online step of the fuzzy arousal, valence and effort: ours against scikit-fuzzy's.

Run with ``.venv/bin/python tests/bench/fuzzy_step.py [--quick] [--out FILE]``.

The step is what the state estimator does once per task period
(:mod:`services.state_estimator.fuzzy`): the five inputs from the period's features
(``fuzzy_inputs``) and the three Mamdani systems (``FuzzyEstimator.estimate``). Cases,
timed interleaved in this process (the order rotates every repetition), each over the
same 200 periods drawn once (inputs across the universes), reported as medians of the
per-step time, so that the ratio is measured under the same load:

- ``scikit-fuzzy``: the same variables, terms and rules in scikit-fuzzy's
  ``ControlSystemSimulation`` (one per system, built once, ``cache=False`` since no two
  periods have the same inputs), inputs set and ``compute()`` per period: the baseline;
- ``ours, estimate``: ``FuzzyEstimator().estimate`` on the same inputs;
- ``ours, step``: ``fuzzy_inputs`` from the period's ``FeatureVector`` s, then
  ``estimate``: the whole online step.

The largest difference between the two crisp outputs is printed too. Nothing is
asserted; the figures are printed and written as JSON.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common.messages import FeatureVector  # noqa: E402
from services.state_estimator.fuzzy import (  # noqa: E402
    SYSTEMS,
    FuzzyEstimator,
    Mamdani,
    fuzzy_inputs,
)
from tests.bench.benchlib import machine, median, table, write_json  # noqa: E402

N = 200


def skfuzzy_system(system: Mamdani) -> tuple[Any, list[Any], Any]:
    """``system`` in scikit-fuzzy: antecedents, consequent, rules (min AND, max, centroid)."""
    import skfuzzy.control as ctrl

    def var(v: Any, cls: Any) -> Any:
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
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False), ins, out


def _fv(family: str, values: dict[str, float]) -> FeatureVector:
    names = list(values)
    return FeatureVector(family=family, window="period", t_start_ns=0, t_end_ns=1, names=names,
                         values=[values[n] for n in names], valid=[True] * len(names))  # fmt: skip


def periods(seed: int = 0) -> list[tuple[FeatureVector, ...]]:
    """``N`` periods' (physio, rest, haptic, haptic reference), inputs across the universes."""
    rng = np.random.default_rng(seed)
    rest = _fv("physio", {"scl_mean_us": 5.0, "resp_rate_mean_bpm": 15.0, "temp_mean_c": 33.0})
    ref = _fv("haptic", {"force_mean_n": 3.0, "velocity_mean_ms": 0.2})
    out = []
    for _ in range(N):
        per = _fv("physio", {
            "scl_mean_us": 5.0 * (1 + rng.uniform(-0.4, 1.2)),
            "resp_rate_mean_bpm": 15.0 + rng.uniform(-5, 12),
            "temp_mean_c": 33.0 + rng.uniform(-1.5, 1.5),
        })  # fmt: skip
        hap = _fv("haptic", {"force_mean_n": 3.0 * rng.uniform(0.3, 2.5),
                             "velocity_mean_ms": 0.2 * rng.uniform(0.3, 2.5)})  # fmt: skip
        out.append((per, rest, hap, ref))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repetitions instead of 15")
    ap.add_argument("--out", default="", help="write the figures as JSON here")
    args = ap.parse_args()
    reps = 3 if args.quick else 15
    data = periods()
    inputs = [fuzzy_inputs(*p) for p in data]
    est = FuzzyEstimator()
    sk = {name: skfuzzy_system(s) for name, s in SYSTEMS.items()}

    def skfuzzy_step(x: dict[str, float]) -> dict[str, float]:
        res = {}
        for name, (sim, ins, out) in sk.items():
            for a in ins:
                sim.input[a.label] = x[a.label]
            sim.compute()
            res[name] = float(sim.output[out.label])
        return res

    gap = 0.0
    for x in inputs:
        ref, ours = skfuzzy_step(x), est.estimate(x)
        gap = max(gap, *(abs(ref[n] - getattr(ours, n)) for n in SYSTEMS))

    cases: dict[str, Callable[[], None]] = {
        "scikit-fuzzy": lambda: [skfuzzy_step(x) for x in inputs] and None,
        "ours, estimate": lambda: [est.estimate(x) for x in inputs] and None,
        "ours, step": lambda: [est.estimate(fuzzy_inputs(*p)) for p in data] and None,
    }
    times: dict[str, list[float]] = {name: [] for name in cases}
    names = list(cases)
    for r in range(reps):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            t0 = time.perf_counter()
            cases[name]()
            times[name].append((time.perf_counter() - t0) / N * 1e6)
    us = {name: median(v) for name, v in times.items()}
    base = us["scikit-fuzzy"]
    rows = [[n, f"{us[n]:.1f}", f"{base / us[n]:.0f}" if us[n] > 0 else "-"] for n in names]
    print(f"{N} periods, 3 systems each, {reps} repetitions; largest difference {gap:.1e}")
    print(table(["case", "µs per period", "scikit-fuzzy ÷ case"], rows))
    if args.out:
        doc = {
            "machine": machine(("numpy", "scikit-fuzzy")),
            "periods": N,
            "repetitions": reps,
            "us_per_period": us,
            "max_difference": gap if math.isfinite(gap) else None,
        }
        write_json(args.out, doc)


if __name__ == "__main__":
    main()
