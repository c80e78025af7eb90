"""The band estimate's cost: one period of ada's fusion, and the blur between periods.

Run with ``.venv/bin/python tests/bench/band.py [--quick] [--out FILE]``.

ada (and rl's band task, in every period of ``mimics rl-train``'s sessions) keeps a
joint posterior over (verdict gain, answer lean, performance offset, band centre):
9 × 21 × 21 × 161 cells with the graded verdicts. Cases, timed interleaved in this
process (the order rotates every repetition) and reported as medians, so that each
ratio is measured under the same load:

- ``blur, shifted sums``: the blur between periods as it was written before, one
  numpy multiply-add per kernel tap over all rows (the baseline);
- ``blur, blur_rows``: :func:`common.band.blur_rows` (scipy's 1-D convolution);
- ``period, comparator``: one period of ada's band estimate with the verdicts read as
  comparators (``verdict_scale = 0``: no gain axis, 21 × 21 × 161 cells): the blur, an
  answer, a verdict, the balls, the best level and what the estimator publishes;
- ``period, graded``: the same with the shipped :data:`ADA_BAND` (the gain axis).

Nothing is asserted; the figures are printed and written as JSON.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common.band import BandEstimate, BandSettings, blur_rows  # noqa: E402
from services.state_estimator.ada import ADA_BAND  # noqa: E402
from tests.bench.benchlib import machine, median, table, write_json  # noqa: E402

LEVELS = (1, 7)
OPTIONS = ("harder", "easier")


def shifted_sums(rows: np.ndarray, sd: float) -> np.ndarray:
    """The blur as it was before ``blur_rows`` used scipy (the baseline)."""
    n = rows.shape[-1]
    half = min(math.ceil(4 * sd), n - 1)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sd) ** 2)
    k /= k.sum()
    padded = np.pad(rows, ((0, 0), (half, half)), mode="reflect")
    out = np.zeros_like(rows)
    for j, w in enumerate(k[::-1]):
        out += w * padded[:, j : j + n]
    return out


def session(settings: BandSettings, seed: int) -> Callable[[], None]:
    """Six periods of one person's band estimate (readings drawn once, replayed)."""
    rng = np.random.default_rng(seed)
    answers = rng.choice(OPTIONS, 6)
    verdicts = rng.uniform(-0.6, 0.6, 6)
    caught = rng.integers(10, 30, 6)

    def run() -> None:
        b = BandEstimate(LEVELS, settings, start=4)
        level = 4
        for k in range(6):
            if k:
                b.next_period()
            b.observe_answer(level, str(answers[k]), OPTIONS)
            b.agree(float(verdicts[k]), str(answers[k]))
            b.observe_verdict(level, float(verdicts[k]))
            b.observe_performance(level, 30, int(caught[k]), int(caught[k]) // 2)
            level = b.best_level(level, 2, prefer=1 if answers[k] == "harder" else -1)
            _ = (b.mean_, b.sd_, b.p_in_band(level), b.reliability_, b.verdict_gain_)

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repetitions instead of 15")
    ap.add_argument("--out", default="", help="write the figures as JSON here")
    args = ap.parse_args()
    reps = 3 if args.quick else 15
    joint = BandEstimate(LEVELS, ADA_BAND, start=4).joint
    rows = joint.reshape(-1, joint.shape[-1]).copy()
    sd = ADA_BAND.drift / ADA_BAND.resolution
    comparator = replace(ADA_BAND, verdict_scale=0.0)
    cases: dict[str, tuple[Callable[[], None], int]] = {
        "blur, shifted sums": (lambda: shifted_sums(rows, sd), 1),
        "blur, blur_rows": (lambda: blur_rows(rows, sd), 1),
        "period, comparator": (session(comparator, 1), 6),
        "period, graded": (session(ADA_BAND, 1), 6),
    }
    gap = float(np.abs(shifted_sums(rows, sd) - blur_rows(rows, sd)).max() / rows.max())
    times: dict[str, list[float]] = {name: [] for name in cases}
    names = list(cases)
    for r in range(reps):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            fn, per = cases[name]
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) / per * 1e3)
    ms = {name: median(v) for name, v in times.items()}
    base = {"blur": ms["blur, shifted sums"], "period": ms["period, comparator"]}
    rows_out = [
        [name, f"{ms[name]:.2f}", f"{ms[name] / base[name.split(',')[0]]:.2f}"] for name in names
    ]
    print(f"joint {joint.shape}, blur SD {sd:.2f} grid steps, {reps} repetitions")
    print(table(["case", "ms per call (blur) or period", "x its baseline"], rows_out))
    print(f"largest difference between the two blurs: {gap:.1e} of the largest cell")
    if args.out:
        doc = {"machine": machine(("numpy", "scipy")), "joint": list(joint.shape),
               "repetitions": reps, "ms": ms, "ratio": {r[0]: float(r[2]) for r in rows_out},
               "blur_max_difference": gap}  # fmt: skip
        write_json(args.out, doc)


if __name__ == "__main__":
    main()
