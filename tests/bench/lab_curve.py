"""A lab whose game is not the simulated one: what a wrong performance curve costs ada and
rl, and what `mimics fit-performance` on the lab's own sessions gives back.

Run with ``.venv/bin/python tests/bench/lab_curve.py [--quick] [--out FILE]``.

For each ``--shift`` (reference levels; every person of the "lab" plays as if each level
were that much harder than the simulated game makes it: ``evaluate-loop --perf-shift``):

1. **Calibration.** The lab records ``--calibration`` people per model and start level
   under the study's data-collection protocol (the ``protocol`` controller: random moves
   of 1 or 2 in the answered direction), binary answers, no robot. Their periods (level,
   balls, caught, placed, answer) go to :func:`common.performance_fit.fit_curve`, which
   knows nobody's band.
2. **Evaluation.** Other people of the same lab (another seed) play ``fixed``, ``ada``
   and ``rl`` twice: with the packaged curve and with the lab's fitted one
   (``--performance-curve``).

People are drawn from the family's training models (subacute). The packaged curve is a
fit to those models in the simulated game, so shift 0 is the control: fitting there
should cost nothing. Reported: the share of periods 3-6 in band and the worst decile.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common.performance_fit import PeriodReading, fit_curve  # noqa: E402
from common.sim.family import TRAINING_MODELS  # noqa: E402
from services.offline.evaluate_loop import evaluate_loop  # noqa: E402
from tests.bench.benchlib import write_json  # noqa: E402

BINARY = ("harder", "easier")
STARTS = (2, 4, 6)


def _loop(controllers: tuple[str, ...], n: int, seed: int, shift: float, curve: str,
          workers: int) -> Any:  # fmt: skip
    return evaluate_loop(
        ("subacute",), n, controllers, seed=seed, workers=workers, models=TRAINING_MODELS,
        start_levels=STARTS, answers="binary", haptics=False, perf_shift=shift,
        performance_curve=curve,
    )  # fmt: skip


def _readings(result: Any) -> list[list[PeriodReading]]:
    return [
        [
            PeriodReading(p["level"], p["balls"], p["caught"], p["placed"], p["answer"], BINARY)
            for p in s["periods"]
        ]
        for s in result.sessions
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shift", type=float, nargs="+", default=[-1.0, 0.0, 1.0])
    ap.add_argument("--calibration", type=int, default=1, help="people per model and start")
    ap.add_argument("--subjects", type=int, default=3, help="evaluated, per model and start")
    ap.add_argument("--controllers", default="fixed,ada,rl")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--free", choices=("shift", "all"), default="shift", help="what is fitted")
    ap.add_argument("--curves", default="packaged,fitted", help="the curves evaluated")
    ap.add_argument("--quick", action="store_true", help="one evaluated person per cell")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    controllers = tuple(args.controllers.split(","))
    n_eval = 1 if args.quick else args.subjects
    rows: list[dict[str, Any]] = []
    tmp = Path(tempfile.mkdtemp(prefix="lab_curve_"))
    t0 = time.perf_counter()
    for shift in args.shift:
        calib = _loop(("protocol",), args.calibration, 11, shift, "", args.workers)
        fit = fit_curve(_readings(calib), free=args.free)
        path = tmp / f"curve_{shift:+g}.json"
        fit.curve.save(path)
        print(f"shift {shift:+g}: fitted from {fit.sessions} sessions, {fit.periods} periods: "
              f"catch {fit.shift('catch'):+.2f}, place {fit.shift('place'):+.2f} levels, "
              f"p = {fit.p_value:.2g} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
        wanted = args.curves.split(",")
        for name, curve in (("packaged", ""), ("fitted", str(path))):
            if name not in wanted:
                continue
            res = _loop(controllers, n_eval, 5, shift, curve, args.workers)
            for c in controllers:
                if c == "fixed" and name == "fitted":
                    continue  # fixed reads no curve
                s = res.summary[c]["all"]
                rows.append({
                    "shift": shift, "curve": name, "controller": c,
                    "in_band_from_3": s["in_band_from_3"],
                    "worst_decile_from_3": s["worst_decile_from_3"], "sessions": s["sessions"],
                    "catch_shift": fit.shift("catch"), "place_shift": fit.shift("place"),
                    "calibration_sessions": fit.sessions, "free": fit.free,
                    "p_value": fit.p_value,
                })  # fmt: skip
                print(f"shift {shift:+g} {name:8s} {c:5s} {100 * s['in_band_from_3']:5.1f} % "
                      f"(worst {100 * s['worst_decile_from_3']:3.0f}) "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    if args.out:
        write_json(args.out, {"rows": rows, "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
