"""The fuzzy arousal, valence and effort against the truth: the virtual subject and the gdd table.

Run with ``.venv/bin/python tests/bench/fuzzy_validation.py [--quick] [--out FILE]``
(outside ``make bench``: a validation, not a speed figure; ~6 min on the 2-core VM).

1. **Virtual subjects** (:func:`simulate_person`): each person of the family
   (``common.sim.family``: the training models and the held-out ones, each in the three
   populations) rests ``rest_s``, then plays ``n_periods`` task periods of ``period_s``
   at game levels drawn without replacement from 1..7 in a random order (so that time,
   fatigue and the slow skin temperature do not line up with the level), in a
   :class:`~services.offline.station.SimStation` (the simulated amplifier and robot, the
   real feature cores, as the service receives them). Per period: the fuzzy estimate
   from the period's features (:func:`services.state_estimator.fuzzy.fuzzy_inputs`, the
   haptic reference being the person's first task period, as online) and the person's
   latent arousal, valence and effort averaged over the period. Per person: Pearson's r
   of each estimate with its latent over the periods.
2. **gdd_exergame** (:func:`gdd_arousal`): 23 real people × 4 levels. No rest rows, no
   skin temperature, no robot: only arousal, from the tonic skin conductance
   (``CvxT_Mean``, standardised per person by the table's authors) and the breathing
   rate (``breathingrate``, Hz), each relative to the person's level 1. The table has no
   µS, so a standard deviation of the person's tonic level is taken as
   ``scale_pct_per_sd`` % of SCL (20 % by default; the count is given for 10–80 %).
   Per person: Spearman's ρ of the arousal estimate with the level, and whether it is
   non-decreasing.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from services.state_estimator.fuzzy import (  # noqa: E402
    AROUSAL,
    OUTPUT_NAMES,
    FuzzyEstimator,
    fuzzy_inputs,
)

GDD = REPO / "tests" / "data" / "gdd_exergame" / "features_all.csv"
POPULATIONS = ("healthy", "subacute_stroke", "chronic_stroke")


@dataclass(frozen=True)
class Person:
    """One simulated person's periods: estimates and latents, ``(n_periods, 3)`` each
    (arousal, valence, effort), and the levels played."""

    subject: str
    model: str
    population: str
    levels: tuple[int, ...]
    estimate: np.ndarray
    latent: np.ndarray

    def r(self) -> dict[str, float]:
        """Pearson's r of each estimate with its latent over the periods (NaN: constant)."""
        out = {}
        for i, name in enumerate(OUTPUT_NAMES):
            e, t = self.estimate[:, i], self.latent[:, i]
            ok = np.isfinite(e) & np.isfinite(t)
            if ok.sum() < 3 or np.std(e[ok]) == 0 or np.std(t[ok]) == 0:
                out[name] = math.nan
            else:
                out[name] = float(np.corrcoef(e[ok], t[ok])[0, 1])
        return out


def simulate_person(
    model: str,
    population: str,
    seed: int,
    *,
    rest_s: float = 60.0,
    period_s: float = 60.0,
    n_periods: int = 6,
    robot: bool = True,
    robot_rate: float = 200.0,
    step_s: float = 0.125,
) -> Person:
    """One person of ``model`` and ``population`` through shuffled levels (module docstring)."""
    from common.ball_game import GAME_LEVELS
    from common.sim.family import sample_person
    from services.offline.station import SimStation, StationSettings
    from services.sim_game.game import SimGame

    class Recorded(SimGame):
        """The game, keeping its player's latent arousal, valence and effort each step."""

        latents: list[tuple[float, float, float]]

        def step(self, t_s: float) -> list[Any]:
            frames = super().step(t_s)
            s = self.subject.state
            self.latents.append((s.arousal, s.valence, s.effort))
            return frames

    ss_person, ss_game, ss_devices, ss_levels = np.random.SeedSequence(
        int(seed), spawn_key=(POPULATIONS.index(population), zlib.crc32(model.encode()))
    ).spawn(4)
    name = f"{population}-{model}-{seed}"
    params = sample_person(model, population, ss_person, levels=GAME_LEVELS, subject=name)
    game = Recorded(GAME_LEVELS, seed=int(ss_game.generate_state(1)[0]), params=params,
                    answer_delay_s=0.0)  # fmt: skip
    game.latents = []
    amp_seed, robot_seed = (int(v) for v in ss_devices.generate_state(2))
    station = SimStation(
        game,
        horizon_s=rest_s + n_periods * period_s,
        seeds=(amp_seed, robot_seed),
        settings=StationSettings(robot=robot, robot_rate=robot_rate, step_s=step_s),
    )
    lo, hi = GAME_LEVELS
    levels = tuple(int(v) for v in np.random.default_rng(ss_levels).permutation(
        np.arange(lo, hi + 1))[:n_periods])  # fmt: skip
    station.rest(0, rest_s)
    est = FuzzyEstimator()
    estimates, latents = [], []
    ref = None
    for k, level in enumerate(levels):
        game.latents.clear()
        m = station.task(k + 1, level, period_s)
        if ref is None and m.haptic is not None:
            ref = m.haptic  # the person's haptic reference: the first task period, as online
        e = est.estimate(fuzzy_inputs(m.physio, station.rest_features, m.haptic, ref))
        estimates.append((e.arousal, e.valence, e.effort))
        latents.append(np.mean(game.latents, axis=0))
    return Person(name, model, population, levels, np.asarray(estimates), np.asarray(latents))


def summary(people: Sequence[Person]) -> dict[str, dict[str, float]]:
    """Median, min and max over people of each output's r (NaN people left out)."""
    out = {}
    for name in OUTPUT_NAMES:
        r = np.asarray([p.r()[name] for p in people])
        r = r[np.isfinite(r)]
        out[name] = {
            "median": float(np.median(r)) if r.size else math.nan,
            "min": float(r.min()) if r.size else math.nan,
            "max": float(r.max()) if r.size else math.nan,
            "n": int(r.size),
        }
    return out


# -- gdd_exergame ---------------------------------------------------------------------


def gdd_arousal(
    path: str | Path = GDD, *, scale_pct_per_sd: float = 20.0
) -> dict[str, tuple[float, bool]]:
    """Per person of the table: (Spearman ρ of the arousal estimate with the level,
    whether the estimate is non-decreasing over the levels). See the module docstring."""
    from scipy.stats import spearmanr

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, tuple[float, bool]] = {}
    for person in sorted({r["SubjectID"] for r in rows}):
        mine = sorted((r for r in rows if r["SubjectID"] == person), key=lambda r: int(r["LABEL"]))
        level = [int(r["LABEL"]) for r in mine]
        tonic = np.asarray([float(r["CvxT_Mean"]) for r in mine])
        breaths = 60.0 * np.asarray([float(r["breathingrate"]) for r in mine])  # Hz -> 1/min
        arousal = [
            AROUSAL([scale_pct_per_sd * (z - tonic[0]), b - breaths[0]])
            for z, b in zip(tonic, breaths, strict=True)
        ]
        constant = max(arousal) == min(arousal)  # no rank correlation (scipy would warn)
        rho = math.nan if constant else float(spearmanr(level, arousal).statistic)
        out[person] = (rho, bool(np.all(np.diff(arousal) >= 0)))
    return out


# -- the report -------------------------------------------------------------------------


def cohort(models: Sequence[str], seeds: Sequence[int], **kwargs: Any) -> list[Person]:
    return [
        simulate_person(model, pop, seed, **kwargs)
        for model in models
        for pop in POPULATIONS
        for seed in seeds
    ]


def main(argv: list[str] | None = None) -> int:
    from common.sim.family import HELD_OUT_MODELS, TRAINING_MODELS
    from tests.bench.benchlib import machine, table, write_json

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one seed, 4 periods of 40 s")
    ap.add_argument("--seed", type=int, default=3, help="the held-out cohort's seed")
    ap.add_argument("--out", default="", help="write the figures as JSON here")
    args = ap.parse_args(argv)
    kw: dict[str, Any] = {"rest_s": 40.0, "period_s": 40.0, "n_periods": 4} if args.quick else {}
    t0 = time.perf_counter()
    groups = {
        "training models (seeds 1, 2)": cohort(
            TRAINING_MODELS, (1,) if args.quick else (1, 2), **kw
        ),
        f"held-out models (seed {args.seed})": cohort(HELD_OUT_MODELS, (args.seed,), **kw),
    }
    doc: dict[str, Any] = {"machine": machine(), "virtual": {}, "gdd": {}}
    for title, people in groups.items():
        print(f"\n{title}: Pearson r per person of the estimate with the latent\n")
        rows = [[p.subject, *(f"{p.r()[n]:+.2f}" for n in OUTPUT_NAMES)] for p in people]
        print(table(["person", *OUTPUT_NAMES], rows))
        s = summary(people)
        print()
        print(table(["", "median", "min", "max", "people"], [
            [n, f"{s[n]['median']:+.2f}", f"{s[n]['min']:+.2f}", f"{s[n]['max']:+.2f}",
             str(s[n]["n"])] for n in OUTPUT_NAMES]))  # fmt: skip
        doc["virtual"][title] = {"summary": s, "people": {p.subject: p.r() for p in people}}
    print("\ngdd_exergame: arousal against the level, 23 people\n")
    rows = []
    for scale in (10.0, 20.0, 40.0, 80.0):
        res = gdd_arousal(scale_pct_per_sd=scale)
        rhos = np.asarray([v[0] for v in res.values()])
        pos = int(np.sum(rhos > 0))
        mono = sum(v[1] for v in res.values())
        rows.append([f"{scale:g} %", str(pos), str(mono), f"{np.nanmedian(rhos):+.2f}"])
        doc["gdd"][f"{scale:g}"] = {"positive": pos, "monotone": mono, "rho": res}
    print(table(["1 SD of tonic SC =", "ρ > 0", "non-decreasing", "median ρ"], rows))
    print(f"\n{time.perf_counter() - t0:.0f} s")
    if args.out:
        write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
