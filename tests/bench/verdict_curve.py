"""The graded verdict's curve: how the estimator's soft vote follows the challenge.

Run with ``.venv/bin/python tests/bench/verdict_curve.py [--seed 101] [--out FILE]``.

ada reads a verdict graded (:class:`common.band.BandSettings` ``verdict_scale`` > 0): the
soft vote per unit weight ``v`` is ``N(g a tanh((L - level)/c), sigma^2)``, with ``g``
the person's own gain. This measures ``a`` and ``c``: ada plays the family's *training*
models (all three populations, starts 2/4/6, binary answers, no robot), and a least-squares
fit of ``-a tanh(challenge / c)`` to each period's soft vote against its true challenge
(the simulation's, level minus capability) gives the curve; a per-session least-squares
gain gives the spread that :data:`common.band.VERDICT_GAIN_SD` stands for, and the
residuals within a session what ``verdict_noise`` is set above. About 2.5 min on 2 cores.

The packaged values (a 0.51, c 1.26, gains 10-90 % 0.41-1.46, residual SD 0.14 pooled and
0.06 within a session) came from seed 101 with ada's verdicts read as comparators, before
the graded reading; the levels ada visits change with the reading, the votes' curve should
not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common.sim.family import TRAINING_MODELS  # noqa: E402
from services.offline.evaluate_loop import evaluate_loop  # noqa: E402
from tests.bench.benchlib import write_json  # noqa: E402


def fit(sessions: list[dict]) -> dict[str, float]:
    """The curve's (a, c), the per-session gains' spread and the residuals' SDs."""
    from scipy.optimize import least_squares

    per = [
        [(p["challenge"], p["strength"]) for p in s["periods"] if np.isfinite(p["strength"])]
        for s in sessions
    ]
    ch = np.array([c for rows in per for c, _ in rows])
    v = np.array([x for rows in per for _, x in rows])
    res = least_squares(
        lambda th: -th[0] * np.tanh(ch / th[1]) - v, [0.5, 1.0], bounds=([0.01, 0.05], [2, 5])
    )
    a, c = (float(x) for x in res.x)
    gains, within = [], []
    for rows in per:
        x = np.array([r[0] for r in rows])
        y = np.array([r[1] for r in rows])
        u = -a * np.tanh(x / c)
        if len(rows) < 3 or not u @ u > 0:
            continue
        g = float(u @ y / (u @ u))
        gains.append(g)
        within.append(float(np.std(y - g * u)))
    q = np.percentile(gains, [10, 50, 90])
    return {
        "a": a, "c": c, "periods": int(v.size), "resid_sd": float(np.std(v + a * np.tanh(ch / c))),
        "gain_p10": float(q[0]), "gain_median": float(q[1]), "gain_p90": float(q[2]),
        "gain_sd": float(np.std(gains)), "within_sd_median": float(np.median(within)),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--subjects", type=int, default=2, help="per population (2)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default="", help="write the result as JSON here")
    args = ap.parse_args()
    result = evaluate_loop(
        ("healthy", "subacute", "chronic"), args.subjects, ("ada",), seed=args.seed,
        workers=args.workers, models=TRAINING_MODELS, start_levels=(2, 4, 6),
        answers="binary", haptics=False,
    )  # fmt: skip
    out = fit(result.sessions)
    for k, x in out.items():
        print(f"{k:18s} {x:.3f}" if isinstance(x, float) else f"{k:18s} {x}")
    if args.out:
        write_json(args.out, out)


if __name__ == "__main__":
    main()
